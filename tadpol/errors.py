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
