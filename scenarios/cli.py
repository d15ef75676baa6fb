"""The ``pedmpc`` command line: parses arguments and calls the library.

Each sub-command lives in ``scenarios/commands/<name>.py`` and exposes
``register(subparsers) -> None`` (adds its parser, sets ``func=run``) and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from prediction.errors import PedmpcError

COMMANDS = ("demo", "predict", "map", "compare", "evaluate", "scenario")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available sub-command."""
    parser = argparse.ArgumentParser(
        prog="pedmpc", description="Pedestrian-aware motion planning: prediction and MPC."
    )
    parser.add_argument("--version", action="version", version=f"pedmpc {_version()}")
    parser.add_argument(
        "--debug", action="store_true", help="show the full traceback of an error instead of one line"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"scenarios.commands.{name}").register(sub)
    return parser


USAGE_ERRORS: tuple[type[BaseException], ...] = (PedmpcError, ValueError, OSError)
"""Errors caused by what the user gave (a value, a file, a folder): one line and exit code 2."""

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pedmpc`` console script.

    Exit codes: 0 success; 1 the command ran but its check failed (e.g. unmet scenario
    expectations, failed sweep episodes) or an internal error; 2 a user mistake (bad option
    value, unusable file or folder: one line naming it); 130 interrupted (Ctrl-C).
    ``--debug`` shows the full traceback of any error instead.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    _headless_plots()
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"pedmpc {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except USAGE_ERRORS as exc:
        if args.debug:
            raise
        print(f"pedmpc {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a bug: say so, keep the traceback one flag away
        if args.debug:
            raise
        print(
            f"pedmpc {args.command}: internal error ({type(exc).__name__}: {_one_line(exc)}); "
            "rerun with --debug for the traceback and please report it",
            file=sys.stderr,
        )
        return 1


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pedmpc")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def _headless_plots() -> None:
    """The command line draws to files only: matplotlib's file backend, chosen once here (the
    library never chooses a backend)."""
    import matplotlib

    matplotlib.use("Agg")


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and not isinstance(exc, PedmpcError) and exc.filename:
        text = f"{exc.strerror or text}: '{exc.filename}'"
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
