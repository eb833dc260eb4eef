"""The ``tas-sb3`` command line.

Each subcommand lives in its own module, which defines ``add_parser(subparsers)``; the module is
listed in ``_COMMANDS`` and imported only when the CLI starts, so ``import tas_sb3`` stays light.
"""

from __future__ import annotations

import argparse
import importlib
import sys

_COMMANDS: tuple[str, ...] = (
    "tas_sb3.commands.bc",
    "tas_sb3.commands.collect",
    "tas_sb3.commands.eval",
    "tas_sb3.commands.analyze",
    "tas_sb3.commands.replay",
    "tas_sb3.commands.report",
    "tas_sb3.commands.train",
)


def build_parser() -> argparse.ArgumentParser:
    from tas_sb3 import __version__

    parser = argparse.ArgumentParser(
        prog="tas-sb3",
        description="Temporal Action Selection (TAS) for action-chunking policies, on SB3.",
    )
    parser.add_argument("--version", action="version", version=f"tas-sb3 {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
