"""``roigd compare``: two predictions files on the same images, with a paired bootstrap."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from roigd.cli.args import add_data_args, add_rank_arg
from roigd.cli.output import emit_json, format_table, percent
from roigd.errors import DataError, UsageError

if TYPE_CHECKING:
    from roigd.data.base import GraspDataset
    from roigd.records import Annotation

DEFAULT_RESAMPLES = 1000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "compare", help="compare two predictions files (paired bootstrap over images)",
        description="Score two predictions files (for example two models' `roigd eval --predictions`) on "
                    "the same images and say how much of their difference the choice of images alone "
                    "could make: the images are drawn with replacement, both files scored on each draw, "
                    "and the 2.5th-97.5th percentiles of B - A reported, with the share of draws where B "
                    "is ahead. Metrics as in `roigd score`. Also counts the images whose top-1 grasp is right "
                    "in one file only, and the objects found with a right top grasp in one file only, each with "
                    "an exact sign test of the two counts.")
    parser.add_argument("a", type=Path, metavar="A.json", help="predictions file A")
    parser.add_argument("b", type=Path, metavar="B.json", help="predictions file B")
    add_data_args(parser)
    parser.add_argument("--split", help="compare on this split of the data set only (e.g. test)")
    parser.add_argument("--labels", type=Path, action="append", default=[], metavar="DIR",
                        help="another labelling of the same images, e.g. from `roigd synth-relabel --draw N` "
                             "(repeat for more): the metrics are then the mean over every labelling, --data's "
                             "included, and each bootstrap draw also draws the labellings with replacement, "
                             "so the interval holds the labeller's luck too")
    parser.add_argument("--resamples", type=int, default=DEFAULT_RESAMPLES,
                        help=f"bootstrap draws (default {DEFAULT_RESAMPLES})")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    add_rank_arg(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run)


def other_labelling(first: GraspDataset, first_annotations: Sequence[Annotation], other: GraspDataset,
                    ids: Sequence[str], root: Path) -> list[Annotation]:
    """``other``'s annotations of the compared images ``ids`` (``first_annotations`` are ``first``'s);
    DataError when a labelling (``--labels`` folder ``root``) has other images or objects than ``first``."""
    from roigd.evaluation.scoring import read_annotations

    if set(ids) - set(other.ids):
        missing = sorted(set(ids) - set(other.ids))
        raise DataError(root, f"has no image {missing[0]} (and {len(missing) - 1} more) of the compared images: "
                              "not a labelling of the same images")
    annotations = read_annotations(other, ids)
    for image_id, one, two in zip(ids, first_annotations, annotations):
        if [(o.name, tuple(o.box)) for o in one.objects] != [(o.name, tuple(o.box)) for o in two.objects]:
            raise DataError(root, f"image {image_id} has other objects than in {first.root}: "
                                  "not a labelling of the same images")
    return annotations


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from roigd.cli.score import made_by_line
    from roigd.data.registry import open_dataset
    from roigd.evaluation.bootstrap import paired_bootstrap
    from roigd.evaluation.paired_counts import object_changes, top1_changes
    from roigd.evaluation.predictions import read_predictions_file
    from roigd.evaluation.scoring import judge, read_annotations

    if args.resamples < 1:
        raise UsageError(f"--resamples must be at least 1, got {args.resamples}")
    datasets = [open_dataset(root, args.format, split=None) for root in [args.data, *args.labels]]
    split_ids = datasets[0].split_ids(args.split) if args.split else None
    ids = list(datasets[0].ids if split_ids is None else split_ids)
    annotations = [read_annotations(datasets[0], ids)]  # each labelling read once, for both files
    annotations += [other_labelling(datasets[0], annotations[0], other, ids, root)
                    for root, other in zip(args.labels, datasets[1:])]
    files = {path: read_predictions_file(path) for path in (args.a, args.b)}
    predictions = {path: read.images for path, read in files.items()}
    judged = [[judge(dataset, predictions[path], split_ids, source=path, annotations=notes, rank=args.rank)
               for dataset, notes in zip(datasets, annotations)] for path in (args.a, args.b)]
    bar = tqdm(total=args.resamples, desc="bootstrap", unit="draw", file=sys.stderr, disable=None)
    result = paired_bootstrap(*judged, resamples=args.resamples, seed=args.seed, progress=bar.update)
    bar.close()
    images = judged[0][0].images
    changes = top1_changes(judged[0][0], judged[1][0])
    objects = object_changes(judged[0][0], judged[1][0])
    if args.json:
        emit_json({"a": str(args.a), "b": str(args.b), "images": images, "labellings": len(datasets),
                   "map_grasp_rank": args.rank, "made_by": {"a": files[args.a].made_by, "b": files[args.b].made_by},
                   "resamples": args.resamples, "metrics": {name: d.to_dict() for name, d in result.items()},
                   "top1_changes": changes.to_dict(),
                   "object_changes": None if objects is None else objects.to_dict()})
        return 0
    rows = [[name, d.a, d.b, d.difference, f"{d.low:+.4f} .. {d.high:+.4f}", percent(d.b_better)]
            for name, d in result.items()]
    labellings = f", the mean over {len(datasets)} labellings" if args.labels else ""
    ranked = "" if args.rank == "object" else ", mAP with grasp ranking pairs by object x grasp score"
    print(f"A = {args.a}, B = {args.b}, {images} images{labellings}, {args.resamples} draws{ranked}")
    for name, path in (("A", args.a), ("B", args.b)):
        print(f"{name} {made_by_line(files[path].made_by)}")
    print(format_table(["metric", "A", "B", "B - A", "95% of draws", "draws with B ahead"], rows))
    own = f" (against {args.data}'s labels)" if args.labels else ""
    print(f"top-1 grasp right in A only on {changes.a_only} images, in B only on {changes.b_only}, of "
          f"{changes.judged} judged{own}; sign test p = {changes.p_value:.3g}")
    if objects is not None:
        print(f"objects with grasps found with a right top grasp in A only: {objects.a_only}, in B only: "
              f"{objects.b_only}, of {objects.judged}{own}; sign test p = {objects.p_value:.3g}")
    return 0
