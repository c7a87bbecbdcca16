"""``roigd synth-relabel``: label a synthetic data set's scenes again, densely, into a new folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.output import emit_json
from roigd.cli.synth import DENSE_LABELS, add_label_arguments, labels_of
from roigd.errors import UsageError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "synth-relabel", help="label a synthetic data set's scenes again (more grasps per object)",
        description="Rebuild every scene of a `roigd synth` data set (or of one split) from Scenes/, check that "
                    "it renders as written, and label its grasps again with more candidates per object, into "
                    "a new folder: same images, objects, boxes, depth and masks, denser Grasps/. The rectangle "
                    "metric calls a predicted grasp right only near a label, so sparse labels call good grasps "
                    "wrong; score a model on both to see how much.")
    parser.add_argument("src", type=Path, metavar="SRC", help="a folder written by `roigd synth`")
    parser.add_argument("out", type=Path, metavar="OUT", help="output folder (new or empty)")
    parser.add_argument("--split", metavar="S", help="relabel only this split (e.g. test; default: all)")
    add_label_arguments(parser, DENSE_LABELS)
    parser.add_argument("--draw", type=int, default=0, metavar="N",
                        help="label from another random draw of candidates (N >= 1; default 0): the same scenes "
                             "and settings, other grasps, to see how much a score owes to the labeller's luck "
                             "(e.g. with --label-tries 100 --label-max 14, the sparse labels of `roigd synth`)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.synth.relabel import relabel, source_labels

    if not args.src.is_dir():
        raise UsageError(f"{args.src} is not a folder")
    _, base = source_labels(args.src)
    summary = relabel(args.src, args.out, labels_of(args, base), split=args.split, workers=args.workers,
                      draw=args.draw)
    if args.json:
        emit_json(summary.to_dict())
    else:
        print(f"relabelled {summary.scenes} scenes of {args.src} into {args.out} in {summary.seconds:.1f} s: "
              f"{summary.grasps_before} grasps before, {summary.grasps_after} now")
    return 0
