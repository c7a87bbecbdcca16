"""``roigd show``: draw one image of a data set with its objects and grasps."""

from __future__ import annotations

import argparse
from pathlib import Path

from roigd.cli.args import add_data_args
from roigd.data.registry import open_dataset
from roigd.errors import UsageError
from roigd.viz import annotation_objects, draw_objects, save_png


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "show", help="draw an image's objects and grasps",
        description="Draw one image of a data set: each object's box and class, and its grasps in "
                    "its own colour (thick edges: where the fingers are; thin: the closing sides).")
    add_data_args(parser)
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--index", type=int, help="position of the image in the data set (0-based)")
    which.add_argument("--image", help="image id (as in predictions files)")
    parser.add_argument("--out", required=True, type=Path, help="PNG file to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    dataset = open_dataset(args.data, args.format)
    if args.image is not None:
        image_id = args.image
        dataset.position(image_id)
    else:
        if not 0 <= args.index < len(dataset):
            raise UsageError(f"--index {args.index} is out of range: the data set has {len(dataset)} images")
        image_id = dataset.ids[args.index]
    sample = dataset.load_sample(image_id)
    picture = draw_objects(sample.image, annotation_objects(sample.annotation))
    save_png(args.out, picture)
    n = len(sample.objects)
    print(f"{args.out}: {image_id}, {n} object{'s' * (n != 1)}, {len(sample.grasps)} grasps")
    return 0
