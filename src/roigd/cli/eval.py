"""``roigd eval``: run a trained network on a split, write its predictions, print the scores."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.args import (
    add_checkpoint_arg,
    add_data_args,
    add_finger_room_args,
    add_grasp_roi_args,
    add_rank_arg,
    add_reach_arg,
    add_test_flips_arg,
    inference_options,
)
from roigd.cli.output import emit_json
from roigd.cli.score import checks_line, format_result
from roigd.data.registry import open_dataset

DEFAULT_EVAL_SPLIT = {"vmrd": "test", "cornell": "iw-0-test", "jacquard": "iw-0-test"}
"""The split evaluated when none is named."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval", help="evaluate a checkpoint on a data set (grasp accuracy, mAP with grasp)",
        description="Run a trained network on a split of a data set, write the predictions file that "
                    "`roigd score` reads, and print the same scores `roigd score` gives for it.")
    add_checkpoint_arg(parser)
    add_data_args(parser)
    parser.add_argument("--split", help="split to evaluate (default: test for vmrd, iw-0-test otherwise; "
                                        "'all' for every image)")
    parser.add_argument("--predictions", type=Path, help="write the predictions JSON here")
    parser.add_argument("--batch-size", type=int, default=1, help="images per forward pass (default: 1)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device (default: cpu)")
    add_reach_arg(parser)
    add_finger_room_args(parser, "each scene's depth and camera, Depth/ and Scenes/ of `roigd synth`",
                         " (the cascade: take the closest free candidate)")
    add_test_flips_arg(parser)
    add_grasp_roi_args(parser)
    add_rank_arg(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.train.evaluate import EvalRequest, evaluate

    dataset = open_dataset(args.data, args.format, split=None)
    split = args.split or DEFAULT_EVAL_SPLIT.get(args.format, "all")
    request = EvalRequest(checkpoint=args.checkpoint, split=split, predictions_path=args.predictions,
                          batch_size=args.batch_size, device=args.device, rank=args.rank,
                          max_blockage=args.max_blockage, opening_margin=args.opening_margin,
                          inference=inference_options(args))
    result = evaluate(dataset, request)
    if args.json:
        emit_json({**result.score.to_dict(), "checks": result.checks})
    else:
        print(format_result(result.score))
        print(checks_line(result.checks))
    return 0
