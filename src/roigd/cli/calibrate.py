"""``roigd calibrate``: make ROI-GD's grasp scores estimate how often a grasp is right,
or choose the cascade's grasp threshold; both on held-out images."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

from roigd.cli.args import add_checkpoint_arg, add_data_args, parse_test_flips
from roigd.cli.output import emit_json, format_table
from roigd.data.registry import open_dataset
from roigd.errors import UsageError
from roigd.model.config import CASCADE_GRASP_RULES, GRASP_TEST_ROIS
from roigd.model.inference_options import InferenceOptions


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="fit ROI-GD's grasp-score calibration, or the cascade's grasp threshold, on held-out images",
        description="ROI-GD: run the checkpoint on held-out images (never the test set), judge every grasp "
                    "of every found object by the rectangle metric, fit P(right) = sigmoid(a logit(score) + b) "
                    "and write the checkpoint with that calibration: its grasp scores then estimate how "
                    "often a grasp is right, so the paper's 0.5 threshold means 'more likely right than "
                    "wrong'. Rankings and mAP do not change. Cascade: try every FCGN score threshold of "
                    "0.05, 0.06, ..., 0.50 and write the checkpoint with the one of the highest mAP with "
                    "grasp (ties: the closest to the paper's 0.25), for the checkpoint's grasp rule or --grasp-rule.")
    add_checkpoint_arg(parser, help="ROI-GD or cascade checkpoint", required=True)
    add_data_args(parser, "data set folder (held-out images)")
    parser.add_argument("--split", default="all", help="split to fit on (default: all; 'all' for every image)")
    parser.add_argument("out", type=Path, help="calibrated checkpoint to write")
    parser.add_argument("--grasp-rule", choices=CASCADE_GRASP_RULES,
                        help="cascade only: the rule that gives objects their grasps, written with the threshold "
                             "(closest: the paper's, the one closest to the box centre; best-of-closest: the "
                             "best-scored of the grasp_top_k closest); default: the checkpoint's")
    parser.add_argument("--min-grasp-height", type=float, metavar="M",
                        help="cascade only: choose the threshold with the reach check on (grasps centred less "
                             "than M metres above the table passed over, read from the depth images; e.g. "
                             "0.006), and write the check into the checkpoint; default: the checkpoint's")
    parser.add_argument("--test-flips", type=parse_test_flips, metavar="F",
                        help="fit with the test-time flips on (none, mirrors, all or a comma list, as in roigd "
                             "eval): ROI-GD's grasp scores, or the cascade's threshold on FCGN's scores, averaged "
                             "over the views; and write them into the checkpoint; default: the checkpoint's")
    parser.add_argument("--grasp-roi", choices=GRASP_TEST_ROIS,
                        help="ROI-GD only: fit with the grasp head on this ROI of each object (proposal, the "
                             "paper's, or box, the refined box; as in roigd eval) and write it into the "
                             "checkpoint; default: the checkpoint's")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.set_defaults(func=run)


def _rows(rows) -> list[list[object]]:
    return [[f"{r.low:.1f}-{r.high:.1f}", r.count, r.mean_score, r.accuracy] for r in rows]


def run(args: argparse.Namespace) -> int:
    from roigd.train.calibrate import calibrate_checkpoint
    from roigd.train.checkpoint import load_checkpoint

    dataset = open_dataset(args.data, args.format, split=None)
    split_ids = None if args.split == "all" else dataset.split_ids(args.split)
    checkpoint = load_checkpoint(args.checkpoint)
    if checkpoint.model_kind == "cascade":
        if args.grasp_roi is not None:
            raise UsageError(f"--grasp-roi is for ROI-GD; {args.checkpoint} is a cascade")
        return _run_cascade(args, dataset, split_ids, checkpoint)
    for option, value in (("--grasp-rule", args.grasp_rule), ("--min-grasp-height", args.min_grasp_height)):
        if value is not None:
            raise UsageError(f"{option} is for a cascade; {args.checkpoint} is a {checkpoint.model_kind} model")
    result = calibrate_checkpoint(args.checkpoint, dataset, split_ids, args.out, progress=not args.json,
                                  checkpoint=checkpoint,
                                  options=InferenceOptions(test_flips=args.test_flips, grasp_roi=args.grasp_roi))
    if args.json:
        emit_json({"kind": "roigd", **asdict(result), "calibration": list(result.calibration),
                   "test_flips": list(result.test_flips), "out": str(args.out)})
        return 0
    a, b = result.calibration
    settings = f" with test-time flips {','.join(result.test_flips)}" if result.test_flips else ""
    settings += f", the grasp head on the {result.grasp_roi}" if result.grasp_roi != "proposal" else ""
    print(f"{args.out}: grasp score = sigmoid({a:.3f} logit(p) + {b:.3f}), fitted on {result.grasps} grasps "
          f"of {result.objects} found objects{settings}")
    headers = ["score", "grasps", "mean score", "share right"]
    print("\nbefore\n" + format_table(headers, _rows(result.before)))
    print("\nafter\n" + format_table(headers, _rows(result.after)))
    print(f"\nbest grasp right: {result.best_right:.3f}; best grasp above 0.5: "
          f"{result.best_above_half_before:.3f} before, {result.best_above_half_after:.3f} after")
    return 0


def _run_cascade(args: argparse.Namespace, dataset, split_ids, checkpoint) -> int:
    from roigd.train.cascade_threshold import choose_cascade_threshold

    choice = choose_cascade_threshold(args.checkpoint, dataset, split_ids, args.out, progress=not args.json,
                                      checkpoint=checkpoint, rule=args.grasp_rule,
                                      options=InferenceOptions(min_grasp_height=args.min_grasp_height,
                                                               test_flips=args.test_flips))
    if args.json:
        emit_json({"kind": "cascade", **asdict(choice), "out": str(args.out)})
        return 0
    settings = "" if choice.min_grasp_height is None else f" with the reach check at {choice.min_grasp_height:g} m"
    settings += f" with test-time flips {','.join(choice.test_flips)}" if choice.test_flips else ""
    print(f"{args.out}: cascade grasp threshold {choice.threshold:g} (was {choice.before:g}) for the "
          f"{choice.rule} rule{settings}, chosen on "
          f"{len(dataset.ids) if split_ids is None else len(split_ids)} images by mAP with grasp")
    print(format_table(["threshold", "mAP with grasp", "found-object grasp accuracy"],
                       [[r.threshold, r.map_grasp, r.found_grasp_accuracy] for r in choice.rows]))
    return 0
