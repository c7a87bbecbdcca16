"""``roigd synth-verify``: execute sampled grasp labels of a synthetic set in simulation."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.output import emit_json, format_table, percent
from roigd.errors import UsageError
from roigd.evaluation.predictions import PICK_RULES


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "synth-verify", help="check synthetic grasp labels with a simulated gripper",
        description="Rebuild scenes of a `roigd synth` data set, execute K sampled labelled grasps (and K random "
                    "rectangles on the same objects as a control) with a simulated parallel-jaw gripper, and "
                    "report the share that lifts its owner at least 10 cm without lifting another object. "
                    "With --predictions, execute instead each image's top-1 predicted grasp (the one the "
                    "rectangle metric judges) on the object its detection found (box IoU >= 0.5; without boxes: "
                    "the object under the grasp's centre), and report how often it lifts that object beside "
                    "the rectangle metric's verdict.")
    parser.add_argument("out", type=Path, metavar="OUT", help="a folder written by `roigd synth`")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--sample", type=int, metavar="K", help="labelled grasps to execute")
    what.add_argument("--predictions", type=Path, metavar="PRED.json",
                      help="a predictions file of the data set (`roigd eval --predictions`)")
    parser.add_argument("--split", metavar="S", help="with --predictions: the images judged (default: all)")
    parser.add_argument("--pick", choices=PICK_RULES,
                        help="with --predictions: whose grasp is executed: the best-scored detection's (object, "
                             "the default: the grasp the rectangle metric judges) or the detection with the "
                             "highest detection score x grasp score (joint: a robot that may take any object)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampling of --sample (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.synth.verify import verify

    if not args.out.is_dir():
        raise UsageError(f"{args.out} is not a folder")
    if args.predictions is not None:
        return _run_predictions(args)
    if args.split is not None or args.pick is not None:
        raise UsageError(f"{'--split' if args.split is not None else '--pick'} goes with --predictions")
    result = verify(args.out, args.sample, seed=args.seed).to_dict()
    if args.json:
        emit_json(result)
        return 0
    print(format_table(["grasps", "executed", "lift their owner"], [
        ("labelled", result["labels"], percent(result["label_success"])),
        ("random on the object", result["random"], percent(result["random_success"])),
    ]))
    print()
    rows = [(name, row["label"], f"{100 * row['label_lifted'] / max(row['label'], 1):.0f}%",
             f"{100 * row['random_lifted'] / max(row['random'], 1):.0f}%")
            for name, row in result["by_category"].items()]
    print(format_table(["category", "labels", "labelled ok", "random ok"], rows))
    return 0


def _run_predictions(args: argparse.Namespace) -> int:
    from roigd.evaluation.predictions import read_predictions
    from roigd.synth.verify import verify_predictions

    predictions = read_predictions(args.predictions)
    result = verify_predictions(args.out, predictions, split=args.split, source=args.predictions,
                                pick=args.pick or "object").to_dict()
    if args.json:
        emit_json(result)
        return 0

    chosen = ("top-1 predicted grasps" if result["pick"] == "object"
              else "grasps of the highest detection x grasp score")
    print(f"{chosen} of {args.predictions} on {result['images']} images of {args.out}")
    print(format_table(["top-1 grasps", "lift their object"], [
        ("all", percent(result["lift_success"])),
        ("right by the rectangle metric", percent(result["lifted_when_rectangle_right"])),
        ("wrong by the rectangle metric", percent(result["lifted_when_rectangle_wrong"])),
    ]))
    print(f"rectangle metric on the same images: {percent(result['rectangle_accuracy'])}")
    print()
    rows = [(name, row["images"], percent(row["lifted"] / row["images"]),
             percent(row["rectangle_right"] / row["images"])) for name, row in result["by_category"].items()]
    print(format_table(["object", "images", "lifted", "rectangle metric"], rows))
    return 0
