"""The ``pedmpc`` command line: parses arguments and calls the library.

Each sub-command lives in ``scenarios/commands/<name>.py`` and exposes
``register(subparsers) -> None`` (adds its parser, sets ``func=run``) and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ("demo", "predict", "maps", "compare", "evaluate", "scenario")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available sub-command."""
    parser = argparse.ArgumentParser(
        prog="pedmpc", description="Pedestrian-aware motion planning: prediction and MPC."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"scenarios.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"scenarios.commands.{name}":
                continue  # command not available in this build
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pedmpc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:  # library errors carry clear messages
        print(f"pedmpc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
