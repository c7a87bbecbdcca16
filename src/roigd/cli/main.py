"""The ``roigd`` command: subcommands, and the one place errors become exit codes."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from roigd import __version__
from roigd.errors import RoigdError

#: Subcommand modules under ``roigd.cli``; each defines ``register(subparsers)``,
#: which adds its parser and sets ``func`` to a callable taking the parsed args
#: and returning an exit code (0 on success).
SUBCOMMANDS = ("score", "compare", "show", "synth", "synth_verify", "synth_relabel", "train", "eval", "bench",
               "predict", "demo", "sim_grasp", "export", "combine", "average", "ensemble", "calibrate")

EXIT_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every subcommand whose module is present."""
    parser = argparse.ArgumentParser(
        prog="roigd",
        description="Detect objects and, for each object, its own grasps (ROI-GD).",
    )
    parser.add_argument("--version", action="version", version=f"roigd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show a traceback on errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"roigd.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"roigd.cli.{name}":
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``roigd`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_ERROR
    try:
        return int(args.func(args) or 0)
    except RoigdError as exc:
        if args.debug:
            raise
        print(f"roigd: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("roigd: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
