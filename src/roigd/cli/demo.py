"""``roigd demo``: one synthetic scene, the model's objects and grasps, ``demo.png``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from roigd.cli.args import add_checkpoint_arg
from roigd.cli.output import emit_json, format_table


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "demo", help="run the model on a synthetic scene and draw what it finds",
        description="Build one synthetic table-top scene in pybullet, run the model on it, write a picture of "
                    "every object's box and best grasp, and print a table of the objects and their best grasps.")
    add_checkpoint_arg(parser)
    parser.add_argument("--out", type=Path, default=Path("demo.png"), help="picture to write (demo.png)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene (0)")
    parser.add_argument("--min-score", type=float, default=0.3, help="objects drawn and listed from this score (0.3)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device (default: cpu)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from roigd.api import Detector
    from roigd.cli.predict import object_rows
    from roigd.robot.sim_scene import render_one_scene
    from roigd.viz import save_png

    start = time.perf_counter()
    detector = Detector.load(args.checkpoint, device=args.device)
    scene, rendering = render_one_scene(args.seed, "multi")
    result = detector(rendering.rgb, depth=rendering.depth)
    save_png(args.out, result.draw(min_score=args.min_score))
    seconds = time.perf_counter() - start
    in_scene = sorted(o.spec.category for o in scene.objects)
    if args.json:
        out = result.to_predictions(f"demo-{args.seed}").to_json_dict()
        emit_json({**out, "scene_objects": in_scene, "picture": str(args.out), "seconds": seconds})
        return 0
    headers, rows = object_rows(result, None, args.min_score)
    print(f"scene {args.seed}: {', '.join(in_scene)}")
    print(format_table(headers, rows) if rows else f"no object with score >= {args.min_score}")
    print(f"wrote {args.out} in {seconds:.1f} s")
    return 0
