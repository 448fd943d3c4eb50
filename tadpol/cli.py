"""`tadpol` command line: one entry point, one module per group of subcommands.

Each module listed in COMMAND_MODULES defines `register(subparsers)`, adding its subcommands with
`set_defaults(run=function)`. Bad input raises TadpolError (a ValueError); here it becomes one line
on stderr and exit status 2, never a traceback.

Building the parser imports no torch (tests/test_cli_imports.py): importing it costs a command
about 1.5 s of a 2-core machine, which `--help`, every usage error and the commands that build no
model would pay for nothing. Modules on that path import torch in the functions that use it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tadpol.errors import TadpolError, exit_status

COMMAND_MODULES = (
    "tadpol.envs.commands",
    "tadpol.rewards.commands",
    "tadpol.agents.commands",
)


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (the usage block is what `--help` is for)."""

    def error(self, message):
        raise TadpolError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="tadpol", description="Reinforcement learning from text prompts.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def _quiet_library_warnings() -> None:
    """Warnings libraries print about their own internals (not about the user's input) would
    break the one-line-error promise; they stay visible to library users and tests."""
    import warnings

    warnings.filterwarnings("ignore", module="huggingface_hub")
    warnings.filterwarnings("ignore", category=FutureWarning, module="diffusers")


def main(argv=None) -> int:
    _quiet_library_warnings()
    parser = build_parser()
    args = None

    def body():
        nonlocal args
        args = parser.parse_args(argv)
        if getattr(args, "run", None) is None:
            parser.print_help()
            return 2
        return args.run(args)

    # An error names the subcommand once it has been parsed: `tadpol train: error: ...`.
    return exit_status(body, lambda: " ".join(["tadpol", getattr(args, "command", None) or ""]).strip())


if __name__ == "__main__":
    sys.exit(main())
