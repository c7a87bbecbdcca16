"""``roigd combine``: the cascade baseline from a separately trained detector and grasper."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "combine", help="make a cascade checkpoint from a Faster R-CNN and an FCGN checkpoint",
        description="Write a cascade (Faster R-CNN + FCGN, closest-grasp rule) checkpoint from a "
                    "detector (faster-rcnn or cascade checkpoint) and a grasper (fcgn or cascade "
                    "checkpoint) trained apart, as the paper trains its baseline.")
    parser.add_argument("--detector", required=True, type=Path, help="faster-rcnn or cascade checkpoint")
    parser.add_argument("--grasper", required=True, type=Path, help="fcgn or cascade checkpoint")
    parser.add_argument("--grasp-thresh", type=float, default=None, metavar="T",
                        help="FCGN grasps scoring above T are the candidates each object takes the closest "
                             "of (default: the grasper's setting, the paper's 0.25); choose it on "
                             "held-out images")
    parser.add_argument("out", type=Path, help="cascade checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.train.combine import combine_cascade

    combined = combine_cascade(args.detector, args.grasper, args.out, args.grasp_thresh)
    size_mb = args.out.stat().st_size / 1e6
    print(f"{args.out}: cascade of a detector after {combined.metrics['detector_step']} steps and a grasper "
          f"after {combined.metrics['grasper_step']} steps, grasp threshold "
          f"{combined.model_config['cascade_grasp_thresh']:g}, {size_mb:.1f} MB")
    return 0
