"""Errors that the command line turns into one clear line and a non-zero exit."""


class TadpolError(ValueError):
    """Bad input or an unusable setting: the message is a complete, one-line explanation.

    It subclasses ValueError so that library callers can catch the usual exception type.
    """


class MissingModelError(TadpolError):
    """Model weights that are not present on this machine (no hub access here)."""


def choices_error(kind: str, value, choices) -> TadpolError:
    """`unknown camera 'x'; choose one of: a, b, c` -- the shape every enum-like option uses."""
    listed = ", ".join(str(c) for c in choices)
    return TadpolError(f"unknown {kind} {value!r}; choose one of: {listed}")


# What a command line reports in one line rather than a traceback: bad input, and a file that
# is missing or that an output would overwrite.
USER_ERRORS = (TadpolError, FileNotFoundError, FileExistsError)


def exit_status(body, prog, interrupted: str = "interrupted") -> int:
    """Run a command line's `body()` and return its exit status: a user error becomes
    `PROG: error: MESSAGE` on stderr and status 2, Ctrl-C `PROG: INTERRUPTED` and 130.

    `prog` is the name to print, or a function giving it once the error is known (the subcommand
    parsed by then, if any)."""
    import sys

    name = prog if callable(prog) else (lambda: prog)
    try:
        return int(body() or 0)
    except USER_ERRORS as error:
        print(f"{name()}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{name()}: {interrupted}", file=sys.stderr)
        return 130
