"""``roigd average``: a checkpoint whose weights lie between two of the same network."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.train.average import AVERAGE_PARTS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "average", help="average the weights of two checkpoints of the same network",
        description="Write a checkpoint whose weights are (1 - W) x A's + W x B's on the chosen parts and A's "
                    "elsewhere (a 'model soup'): for two fine-tunes of one checkpoint, such as a grasp head "
                    "trained again with --train-only grasp-head and the checkpoint it started from. A and B must "
                    "be the same network (kind, classes, settings, parameter shapes). The result keeps A's "
                    "settings and grasp-score calibration: fit that again with `roigd calibrate`.")
    parser.add_argument("a", type=Path, metavar="A.pt", help="first checkpoint (its settings are kept)")
    parser.add_argument("b", type=Path, metavar="B.pt", help="second checkpoint")
    parser.add_argument("out", type=Path, help="checkpoint to write")
    parser.add_argument("--weight", type=float, default=0.5, metavar="W",
                        help="B's share, in [0, 1] (default 0.5: halfway)")
    parser.add_argument("--parts", choices=AVERAGE_PARTS, default="all",
                        help="average every weight (all, the default), or only ROI-GD's or FCGN's grasp head, "
                             "or only the RPN and object head (detector), or only one of those two (rpn, "
                             "object-head; with --weight 1, B's object head on A's proposals and grasp head)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.train.average import average_checkpoints

    done = average_checkpoints(args.a, args.b, args.out, weight=args.weight, parts=args.parts)
    print(f"{args.out}: {done.checkpoint.model_kind}, {done.averaged} tensors of {args.parts} averaged "
          f"({1 - args.weight:g} x {args.a} + {args.weight:g} x {args.b}), {done.kept} kept from {args.a}; "
          "grasp scores still calibrated as A's (run roigd calibrate)")
    return 0
