"""The ``knotlab`` command: one entry point, one module per subcommand group.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its subcommands and
sets ``func`` on their parsers; ``func(args)`` returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMAND_MODULES = [
    "cli.serve", "cli.export", "cli.label", "cli.train", "cli.evaluate", "cli.report", "cli.study", "cli.library",
    "cli.state_sets",
]


class CliError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="knotlab", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    args.argv = argv  # for outputs that record the command that made them
    try:
        return int(args.func(args) or 0)
    except CliError as error:
        print(f"knotlab {args.command}: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error when stdout flushes at exit
        return 0


if __name__ == "__main__":
    sys.exit(main())
