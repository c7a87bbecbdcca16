"""``roigd export``: a checkpoint without optimiser state, for shipping a model."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export", help="strip a checkpoint to what inference needs",
        description="Write CHECKPOINT without its optimiser, scheduler and RNG states (same weights, "
                    "config and label map): the form in which the default model ships.")
    parser.add_argument("checkpoint", type=Path, help="checkpoint written by roigd train")
    parser.add_argument("out", type=Path, help="file to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.train.checkpoint import export_checkpoint

    slim = export_checkpoint(args.checkpoint, args.out)
    size_mb = args.out.stat().st_size / 1e6
    print(f"{args.out}: {slim.model_kind} after {slim.step} steps, {size_mb:.1f} MB")
    return 0
