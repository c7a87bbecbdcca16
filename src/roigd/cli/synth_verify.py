"""``roigd synth-verify``: execute sampled grasp labels of a synthetic set in simulation."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.output import emit_json, format_table
from roigd.errors import UsageError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "synth-verify", help="check synthetic grasp labels with a simulated gripper",
        description="Rebuild scenes of a `roigd synth` data set, execute K sampled labelled grasps (and K random "
                    "rectangles on the same objects as a control) with a simulated parallel-jaw gripper, and "
                    "report the share that lifts its owner at least 10 cm without lifting another object.")
    parser.add_argument("out", type=Path, metavar="OUT", help="a folder written by `roigd synth`")
    parser.add_argument("--sample", type=int, required=True, metavar="K", help="labelled grasps to execute")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.synth.verify import verify

    if not args.out.is_dir():
        raise UsageError(f"{args.out} is not a folder")
    result = verify(args.out, args.sample, seed=args.seed).to_dict()
    if args.json:
        emit_json(result)
        return 0
    print(format_table(["grasps", "executed", "lift their owner"], [
        ("labelled", result["labels"], f"{100 * result['label_success']:.1f}%"),
        ("random on the object", result["random"], f"{100 * result['random_success']:.1f}%"),
    ]))
    print()
    rows = [(name, row["label"], f"{100 * row['label_lifted'] / max(row['label'], 1):.0f}%",
             f"{100 * row['random_lifted'] / max(row['random'], 1):.0f}%")
            for name, row in result["by_category"].items()]
    print(format_table(["category", "labels", "labelled ok", "random ok"], rows))
    return 0
