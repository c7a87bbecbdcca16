"""How much top-1 grasp accuracy do a set's sparse labels leave to win? (`roigd.evaluation.ceiling`)

Usage: python benchmarks/bench_label_ceiling.py --pool DIR-dense --data DIR [--labels DIR-draw1 ...]
                                                [--split test] [--predictions NAME=PRED.json ...] [--json]

``--data`` and each ``--labels`` are labellings of the same scenes (``roigd synth-relabel DIR
DIR-drawK --label-tries 100 --label-max 14 --draw K`` for the sparse settings of ``roigd synth``);
``--pool`` holds grasps known to be good on them (``roigd synth-relabel DIR DIR-dense``). For each
labelling it prints the top-1 accuracy of a detector whose grasp is a random good one, of one that
picks the good grasp the other labellings label most often, and of each predictions file (as
``roigd score``'s ``grasp_accuracy``), then their means over the labellings. With ``--map-grasp``
(scenes of several objects) it prints instead, per labelling, the mAP with grasp of a detector that finds
every object exactly and gives each a random good grasp of its own (``--draws`` draws), ranked at random
and by an oracle (``roigd.evaluation.ceiling.map_grasp_ceiling``), beside each predictions file's mAP
with grasp, its found-object grasp accuracy, and its mAP with grasp when each found object's grasp is a
random good one instead (``with_good_grasps``: what its grasps cost). With ``--json`` one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from roigd.cli.output import format_table
from roigd.data.registry import open_dataset
from roigd.evaluation.ceiling import class_ceiling, label_ceiling, map_grasp_ceiling, with_good_grasps
from roigd.evaluation.predictions import read_predictions
from roigd.evaluation.scoring import score


def _named(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PRED.json, got {text!r}")
    return name, Path(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pool", type=Path, required=True, help="the scenes with good grasps (dense labels)")
    parser.add_argument("--data", type=Path, required=True, help="the scenes with their own labels")
    parser.add_argument("--labels", type=Path, action="append", default=[], help="another labelling (repeat)")
    parser.add_argument("--split", default="test", help="split to judge (default test)")
    parser.add_argument("--predictions", type=_named, action="append", default=[], metavar="NAME=PRED.json",
                        help="a predictions file to score on every labelling (repeat)")
    parser.add_argument("--map-grasp", action="store_true", help="bound mAP with grasp (several objects a scene)")
    parser.add_argument("--per-class", action="store_true", help="class by class, on --data's labels")
    parser.add_argument("--draws", type=int, default=5, help="random draws of the good grasps (--map-grasp)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    roots = [args.data, *args.labels]
    labellings = [open_dataset(root, "vmrd", split=None) for root in roots]
    pool = open_dataset(args.pool, "vmrd", split=None)
    ids = labellings[0].split_ids(args.split)
    if args.map_grasp and args.per_class:
        parser.error("--map-grasp and --per-class are two reports; ask for one")
    if args.map_grasp:
        return _map_grasp(args, roots, labellings, pool, ids)
    if args.per_class:
        return _per_class(args, labellings[0], pool, ids)
    ceilings = label_ceiling(pool, labellings, ids)
    scored = {}
    for name, path in args.predictions:
        preds = read_predictions(path)
        scored[name] = [score(d, preds, ids, source=path).grasp_accuracy for d in labellings]
    rows = [{"labels": str(root), **c.to_dict(), **{name: acc[k] for name, acc in scored.items()}}
            for k, (root, c) in enumerate(zip(roots, ceilings))]
    means = {key: float(np.mean([r[key] for r in rows])) for key in ("random_valid", "best_valid", *scored)}
    if args.json:
        print(json.dumps({"pool": str(args.pool), "split": args.split, "labellings": rows, "mean": means}))
        return 0
    keys = ["random_valid", "best_valid", *scored]
    table = [[r["labels"], r["images"], *(f"{100 * r[k]:.1f}" for k in keys)] for r in rows]
    table.append(["mean", "", *(f"{100 * means[k]:.1f}" for k in keys)])
    print(f"top-1 grasp accuracy in % against each labelling; good grasps from {args.pool}")
    print(format_table(["labels", "images", "random good grasp", "best good grasp (left out)", *scored], table))
    return 0


def _per_class(args: argparse.Namespace, labelling, pool, ids: list[str]) -> int:
    """The ``--per-class`` report (module doc), on ``--data``'s labels."""
    classes = {name: c.to_dict() for name, c in class_ceiling(pool, labelling, ids).items()}
    for name, path in args.predictions:
        per_class = score(labelling, read_predictions(path), ids, source=path).per_class or {}
        for cls, row in classes.items():
            found = per_class.get(cls)
            row[name] = None if found is None else {"found": found.found,
                                                    "found_grasp_accuracy": found.found_grasp_accuracy}
    if args.json:
        print(json.dumps({"pool": str(args.pool), "labels": str(args.data), "split": args.split,
                          "classes": classes}))
        return 0

    def accuracy(row: dict | None) -> str:
        if row is None or row["found"] == 0:
            return "-"
        return f"{100 * row['found_grasp_accuracy']:.1f} ({row['found']})"

    names = [name for name, _ in args.predictions]
    table = [[cls, r["objects"], f"{r['labels']:.1f}", f"{r['pool']:.1f}", f"{100 * r['accepted']:.1f}",
              *(accuracy(r[n]) for n in names)] for cls, r in classes.items()]
    print(f"per class on {args.data}'s labels; good grasps from {args.pool}; predictions: % of the found objects "
          "with a right top grasp (found objects)")
    print(format_table(["class", "objects", "labels / object", "good grasps / object",
                        "random good grasp accepted %", *names], table))
    return 0


def _map_grasp(args: argparse.Namespace, roots: list[Path], labellings: list, pool, ids: list[str]) -> int:
    """The ``--map-grasp`` report (module doc)."""
    preds = {name: read_predictions(path) for name, path in args.predictions}
    rows = []
    for root, labelling in zip(roots, labellings):
        row = {"labels": str(root), **map_grasp_ceiling(pool, labelling, ids, draws=args.draws).to_dict()}
        for name, p in preds.items():
            result = score(labelling, p, ids, source=dict(args.predictions)[name])
            row[name] = {"map_grasp": result.map_grasp, "found_grasp_accuracy": result.found_grasp_accuracy,
                         "map_grasp_good_grasps": with_good_grasps(p, pool, labelling, ids, draws=args.draws)}
        rows.append(row)
    keys = ("accepted", "random_ranked", "oracle_ranked")
    means = {key: float(np.mean([r[key] for r in rows])) for key in keys}
    for name in preds:
        means[name] = {k: float(np.mean([r[name][k] for r in rows]))
                       for k in ("map_grasp", "found_grasp_accuracy", "map_grasp_good_grasps")}
    if args.json:
        print(json.dumps({"pool": str(args.pool), "split": args.split, "labellings": rows, "mean": means}))
        return 0

    def cells(r: dict) -> list[str]:
        out = [f"{100 * r[k]:.1f}" for k in keys]
        return out + [f"{100 * r[n]['map_grasp']:.1f} ({100 * r[n]['found_grasp_accuracy']:.1f}%), "
                      f"{100 * r[n]['map_grasp_good_grasps']:.1f}" for n in preds]

    table = [[r["labels"], r["objects"], *cells(r)] for r in rows]
    table.append(["mean", "", *cells(means)])
    print(f"against each labelling, %; a perfect detector with random good grasps from {args.pool} "
          f"({args.draws} draws); predictions: mAP with grasp (found-object grasp accuracy), "
          "then with random good grasps on the objects they find")
    print(format_table(["labels", "objects", "good grasp accepted", "mAP-g, random ranking", "mAP-g, oracle ranking",
                        *preds], table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
