"""``roigd ensemble``: one ROI-GD checkpoint whose grasp heads, trained apart on one detector, are averaged."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ensemble", help="join ROI-GD grasp heads trained on one detector into one checkpoint",
        description="Write one ROI-GD checkpoint holding the grasp heads of two or more checkpoints that share "
                    "every other weight (grasp heads fine-tuned with --train-only grasp-head from one checkpoint). "
                    "At inference every head runs on the kept objects and their outputs are averaged anchor by "
                    "anchor: one more grasp-head pass per head, no other work. A head without a branch another has "
                    "(--grasp-fine, --grasp-depth) gets it at zero, which changes none of its outputs. The result "
                    "keeps the first checkpoint's settings and grasp-score calibration (fit that again with "
                    "`roigd calibrate`) and is for inference only.")
    parser.add_argument("members", nargs="+", type=Path, metavar="MEMBER.pt",
                        help="roigd checkpoints (two or more; the first one's settings are kept)")
    parser.add_argument("--out", required=True, type=Path, help="checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.train.ensemble import ensemble_checkpoints

    done = ensemble_checkpoints(args.members, args.out)
    filled = f", {done.zero_filled} tensors of missing branches set to zero" if done.zero_filled else ""
    print(f"{args.out}: roigd with {len(done.heads)} grasp heads ({', '.join(done.heads)}) on the first one's "
          f"detector{filled}; grasp scores still calibrated as the first one's (run roigd calibrate)")
    return 0
