"""``roigd score``: score a predictions file against a data set's ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from roigd.cli.args import add_data_args, add_rank_arg
from roigd.cli.output import emit_json, format_table, percent, roi_votes_text
from roigd.data.registry import open_dataset
from roigd.evaluation.affiliation import Affiliation
from roigd.evaluation.predictions import read_predictions_file
from roigd.evaluation.scoring import ScoreResult, score


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "score", help="score a predictions file (grasp accuracy, mAP with grasp)",
        description="Score the predictions file that `roigd eval` writes against a data set: top-1 grasp "
                    "accuracy by the rectangle metric (IoU > 0.25, angle < 30 degrees) and, for "
                    "multi-object scenes, mAP with grasp and object mAP per class.")
    add_data_args(parser)
    parser.add_argument("--predictions", required=True, type=Path, help="predictions JSON file")
    parser.add_argument("--split", help="score only this split of the data set (e.g. test)")
    add_rank_arg(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.set_defaults(func=run)


def _headline_rows(result: ScoreResult) -> list[list[object]]:
    judged = len(result.per_image)
    right = sum(result.per_image.values())
    rows: list[list[object]] = [["grasp accuracy (top-1)", result.grasp_accuracy, f"{right}/{judged} images"]]
    if result.multi_object:
        with_grasps = sum(c.n_gt_grasp > 0 for c in result.per_class.values())
        ranked = "" if result.rank == "object" else ", pairs ranked by object x grasp score"
        rows.append(["mAP with grasp", result.map_grasp, f"{with_grasps} classes{ranked}"])
        rows.append(["object mAP", result.map_object, f"{len(result.per_class)} classes"])
        rows.append(["grasp accuracy of found objects", result.found_grasp_accuracy,
                     f"{result.found} objects with grasps found"])
        if result.affiliation is not None:
            rows += _affiliation_rows(result.affiliation)
    rows.append(["images", result.images, ""])
    return rows


def _affiliation_rows(aff: Affiliation) -> list[list[object]]:
    """Where the found objects' top grasps lie (data sets with instance masks)."""
    free = aff.found - aff.covered
    return [["top grasp centred on its own object", aff.on_owner,
             f"found objects; on another {percent(aff.on_other)}, on none {percent(aff.on_background)}"],
            ["grasp accuracy, box centre on another object", aff.covered_accuracy,
             f"{aff.covered} found objects; top grasp on another {percent(aff.covered_on_other)}"],
            ["grasp accuracy, the other found objects", aff.free_accuracy, f"{free} found objects"]]


def format_result(result: ScoreResult) -> str:
    """Human-readable tables: headline numbers, then AP per class (multi-object)."""
    text = format_table(["metric", "value", "of"], _headline_rows(result))
    if result.multi_object and result.per_class:
        rows = [[name, c.ap, c.ap_grasp, c.n_gt, c.n_gt_grasp, c.found, c.found_grasp_accuracy]
                for name, c in result.per_class.items()]
        text += "\n\n" + format_table(["class", "AP", "AP with grasp", "objects", "with grasps", "found",
                                         "top grasp right"], rows)
    return text


def checks_line(checks: dict) -> str:
    """One line for people: which grasp checks were on (:attr:`roigd.train.evaluate.EvalResult.checks`)."""
    reach = checks["min_grasp_height"]
    parts = ["reach check " + ("off" if reach is None else f"{reach:g} m"),
             "finger-room check " + ("off" if checks["max_blockage"] is None else
                                     f"{checks['max_blockage']:g} m (opening margin {checks['opening_margin']:g} m)"),
             "test-time flips " + (",".join(checks["test_flips"]) or "off"),
             "object flips " + (",".join(checks["box_test_flips"]) or "off"),
             "ROI votes " + roi_votes_text(checks.get("test_rois", 1)),
             "grasp ROI " + checks.get("grasp_roi", "proposal")]
    return "grasp checks: " + ", ".join(parts)


def made_by_line(made_by: dict | None) -> str:
    """One line for people: what wrote a predictions file (its ``made_by``, :mod:`roigd.evaluation.predictions`)."""
    if made_by is None:
        return "made by: not recorded in the file"
    known = ("command", "model", "step", "checkpoint", "checks")
    checks = made_by.get("checks")
    if any(key not in made_by for key in known) or not isinstance(checks, dict):
        return "made by: " + json.dumps(made_by, sort_keys=True)
    try:
        checked = checks_line(checks)
    except (KeyError, TypeError, ValueError):
        checked = "grasp checks: " + json.dumps(checks, sort_keys=True)
    source = made_by["checkpoint"] or "a model not read from a file"
    return (f"made by: {made_by['command']}, {made_by['model']} model at step {made_by['step']} from {source}; "
            f"{checked}")


def run(args: argparse.Namespace) -> int:
    read = read_predictions_file(args.predictions)
    dataset = open_dataset(args.data, args.format, split=None)
    split_ids = dataset.split_ids(args.split) if args.split else None
    result = score(dataset, read.images, split_ids, source=args.predictions, progress=True, rank=args.rank)
    if args.json:
        emit_json({**result.to_dict(), "made_by": read.made_by})
    else:
        print(made_by_line(read.made_by))
        print(format_result(result))
    return 0
