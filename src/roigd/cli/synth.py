"""``roigd synth``: generate synthetic overlapping scenes, or describe a generated set."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import TYPE_CHECKING

from roigd.cli.output import emit_json, format_table
from roigd.errors import UsageError

if TYPE_CHECKING:
    from roigd.synth.grasps import LabelConfig


def parse_range(text: str) -> tuple[int, int]:
    """``"MIN-MAX"`` (or one number) as two integers; UsageError otherwise."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not match:
        raise UsageError(f"--objects must look like MIN-MAX (for example 3-8), got {text!r}")
    low = int(match.group(1))
    return low, int(match.group(2)) if match.group(2) else low


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` as (width, height) in pixels; UsageError otherwise."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match:
        raise UsageError(f"--size must look like WxH (for example 640x480), got {text!r}")
    return int(match.group(1)), int(match.group(2))


#: Grasp labelling density of `roigd synth` (the labeller's defaults) and of `roigd synth-relabel`.
SPARSE_LABELS = (100, 14)
DENSE_LABELS = (400, 40)


def add_label_arguments(parser: argparse.ArgumentParser, defaults: tuple[int, int]) -> None:
    """``--label-tries`` and ``--label-max``: the grasp labeller's candidates and grasps per object."""
    tries, most = defaults
    parser.add_argument("--label-tries", type=int, default=tries, metavar="N",
                        help=f"candidate grasp rectangles tried per object (default {tries}; more gives more of "
                             "the grasps an object has, and slower labelling)")
    parser.add_argument("--label-max", type=int, default=most, metavar="M",
                        help=f"grasps kept per object at most (default {most})")


def labels_of(args: argparse.Namespace, base: LabelConfig | None = None) -> LabelConfig:
    """The :class:`LabelConfig` of ``--label-tries`` / ``--label-max`` (on ``base``, default the labeller's)."""
    from roigd.synth.grasps import LabelConfig
    from roigd.synth.relabel import labels_with

    return labels_with(base or LabelConfig(), args.label_tries, args.label_max)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "synth", help="generate synthetic overlapping table-top scenes with owned grasps (VMRD layout)",
        description="Generate physics-settled, rendered RGB-D scenes with objects, boxes, grasps and grasp "
                    "owners in the VMRD layout; or, with --stats / --preview and no --scenes, describe OUT.")
    parser.add_argument("out", type=Path, metavar="OUT", help="output folder (new or empty)")
    parser.add_argument("--scenes", type=int, help="number of scenes to generate")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--objects", default="3-8", metavar="MIN-MAX", help="objects dropped per scene (3-8)")
    parser.add_argument("--overlap", choices=("none", "low", "high"), default="low",
                        help="how much objects touch and pile up (default low)")
    parser.add_argument("--size", default="640x480", metavar="WxH", help="image size in pixels (640x480)")
    parser.add_argument("--test-fraction", type=float, default=0.1,
                        help="share of scenes in test.txt (0.1; 1 for a test-only set)")
    parser.add_argument("--stats", action="store_true", help="print statistics of OUT")
    parser.add_argument("--preview", type=Path, metavar="FILE.png", help="draw a contact sheet of OUT's scenes")
    add_label_arguments(parser, SPARSE_LABELS)
    parser.add_argument("--json", action="store_true", help="print one JSON object (with --stats)")
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from roigd.synth.generate import SynthConfig
    from roigd.synth.scene import SceneConfig

    low, high = parse_range(args.objects)
    width, height = parse_size(args.size)
    scene = SceneConfig(width=width, height=height, min_objects=low, max_objects=high, overlap=args.overlap)
    return SynthConfig(scenes=args.scenes, seed=args.seed, workers=args.workers, test_fraction=args.test_fraction,
                       scene=scene, labels=labels_of(args))


def _print_stats(stats: dict) -> None:
    ops, gpo, gpg = stats["objects_per_scene"], stats["grasps_per_object"], stats["grasps_per_graspable_object"]
    rows = [
        ("scenes", stats["scenes"]),
        ("trainval / test", f"{stats['splits']['trainval']} / {stats['splits']['test']}"),
        ("objects per scene (mean, min-max)", f"{ops['mean']:.2f}, {ops['min']:.0f}-{ops['max']:.0f}"),
        ("grasps", stats["grasps"]),
        ("grasps per object (mean)", gpo["mean"]),
        ("grasps per graspable object (mean)", gpg["mean"]),
        ("graspable objects", f"{100 * stats['graspable_share']:.1f}%"),
        ("scenes with overlapping boxes (IoU >= 0.1)",
         f"{stats['overlapping_scenes']} ({100 * stats['overlapping_share']:.1f}%)"),
        ("scenes with an object on another", f"{stats['stacked_scenes']} ({100 * stats['stacked_share']:.1f}%)"),
    ]
    if stats["covered_objects"] is not None:
        rows.append(("objects whose box centre shows another object",
                     f"{stats['covered_objects']} ({100 * stats['covered_share']:.1f}%)"))
    print(format_table(["statistic", "value"], rows))
    print()
    print(format_table(["category", "objects"], list(stats["categories"].items())))


def run(args: argparse.Namespace) -> int:
    from roigd.synth.stats import dataset_stats, draw_preview

    if args.scenes is None and not (args.stats or args.preview):
        raise UsageError("give --scenes N to generate, or --stats / --preview to describe an existing OUT")
    if args.scenes is not None:
        from roigd.synth.generate import generate

        summary = generate(args.out, _config(args))
        if not (args.stats or args.json):
            print(f"wrote {len(summary.scenes)} scenes to {args.out} in {summary.seconds:.1f} s "
                  f"({summary.scenes_per_second:.2f} scenes/s)")
    elif not args.out.is_dir():
        raise UsageError(f"{args.out} is not a folder")
    if args.preview:
        draw_preview(args.out, args.preview)
    if args.stats or args.json:
        stats = dataset_stats(args.out)
        if args.json:
            emit_json(stats)
        else:
            _print_stats(stats)
    return 0
