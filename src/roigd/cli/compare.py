"""``roigd compare``: two predictions files on the same images, with a paired bootstrap."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from roigd.cli.args import add_data_args
from roigd.cli.output import emit_json, format_table, percent
from roigd.errors import UsageError

DEFAULT_RESAMPLES = 1000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "compare", help="compare two predictions files (paired bootstrap over images)",
        description="Score two predictions files (for example two models' `roigd eval --predictions`) on "
                    "the same images and say how much of their difference the choice of images alone "
                    "could make: the images are drawn with replacement, both files scored on each draw, "
                    "and the 2.5th-97.5th percentiles of B - A reported, with the share of draws where B "
                    "is ahead. Metrics as in `roigd score`.")
    parser.add_argument("a", type=Path, metavar="A.json", help="predictions file A")
    parser.add_argument("b", type=Path, metavar="B.json", help="predictions file B")
    add_data_args(parser)
    parser.add_argument("--split", help="compare on this split of the data set only (e.g. test)")
    parser.add_argument("--resamples", type=int, default=DEFAULT_RESAMPLES,
                        help=f"bootstrap draws (default {DEFAULT_RESAMPLES})")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from roigd.data.registry import open_dataset
    from roigd.evaluation.bootstrap import paired_bootstrap
    from roigd.evaluation.predictions import read_predictions
    from roigd.evaluation.scoring import judge

    if args.resamples < 1:
        raise UsageError(f"--resamples must be at least 1, got {args.resamples}")
    dataset = open_dataset(args.data, args.format, split=None)
    split_ids = dataset.split_ids(args.split) if args.split else None
    judged = [judge(dataset, read_predictions(path), split_ids, source=path) for path in (args.a, args.b)]
    bar = tqdm(total=args.resamples, desc="bootstrap", unit="draw", file=sys.stderr, disable=None)
    result = paired_bootstrap(*judged, resamples=args.resamples, seed=args.seed, progress=bar.update)
    bar.close()
    if args.json:
        emit_json({"a": str(args.a), "b": str(args.b), "images": judged[0].images, "resamples": args.resamples,
                   "metrics": {name: d.to_dict() for name, d in result.items()}})
        return 0
    rows = [[name, d.a, d.b, d.difference, f"{d.low:+.4f} .. {d.high:+.4f}", percent(d.b_better)]
            for name, d in result.items()]
    print(f"A = {args.a}, B = {args.b}, {judged[0].images} images, {args.resamples} draws")
    print(format_table(["metric", "A", "B", "B - A", "95% of draws", "draws with B ahead"], rows))
    return 0
