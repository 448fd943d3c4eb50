"""`tadpol` command line: one entry point, one module per group of subcommands.

Each module listed in COMMAND_MODULES defines `register(subparsers)`, adding its subcommands with
`set_defaults(run=function)`. Bad input raises TadpolError (a ValueError); here it becomes one line
on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tadpol.errors import TadpolError

COMMAND_MODULES = (
    "tadpol.envs.commands",
    "tadpol.rewards.commands",
)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (the usage block is what `--help` is for)."""

    def error(self, message):
        raise TadpolError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tadpol", description="Reinforcement learning from text prompts.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as missing:
            if missing.name == module_name:
                continue  # that command group is not part of this build yet
            raise
        module.register(subparsers)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        if getattr(args, "run", None) is None:
            parser.print_help()
            return 2
        result = args.run(args)
        return int(result or 0)
    except (TadpolError, FileNotFoundError, FileExistsError) as error:
        print(f"tadpol {getattr(args, 'command', '') or ''}: error: {error}".replace("  ", " "),
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tadpol: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
