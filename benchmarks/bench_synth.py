"""Benchmark of ``roigd synth``: scenes per second, and where one scene's time goes.

Usage: python benchmarks/bench_synth.py [--scenes 20] [--workers 2] [--size 640x480] [--overlap high]
Prints the end-to-end rate (process start-up included) and, for one worker,
the median seconds of each stage of a scene.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from roigd.synth.generate import SynthConfig, _Worker, generate, scene_rng
from roigd.synth.grasps import LabelConfig, label_grasps
from roigd.synth.scene import SceneConfig, build_scene, render
from roigd.synth.writer import visible_objects, write_scene


def stage_times(scene_config: SceneConfig, scenes: int, out: Path) -> dict[str, float]:
    """Median seconds per stage over ``scenes`` scenes built in this process."""
    texture_dir = out / "textures"
    worker = _Worker(texture_dir)
    rows = []
    labels = LabelConfig()
    for index in range(scenes):
        rng = scene_rng(1234, index)
        t0 = time.perf_counter()
        scene = build_scene(worker.client, scene_config, rng, texture_dir)
        t1 = time.perf_counter()
        rendering = render(scene)
        t2 = time.perf_counter()
        visible = visible_objects(scene, rendering, labels.min_pixels)
        grasps = label_grasps(scene, rendering, visible, rng, labels)
        t3 = time.perf_counter()
        write_scene(out / "stages", f"{index:06d}", scene, rendering, visible, grasps)
        t4 = time.perf_counter()
        rows.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0))
    worker.close()
    med = np.median(np.asarray(rows), axis=0)
    return dict(zip(("build+settle", "render", "label", "write", "total"), med.tolist()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--overlap", default="high")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))
    scene_config = SceneConfig(width=width, height=height, overlap=args.overlap)
    tmp = Path(tempfile.mkdtemp(prefix="bench-synth-"))
    try:
        stages = stage_times(scene_config, min(args.scenes, 10), tmp)
        print(f"one worker, median seconds per scene ({args.size}, overlap {args.overlap}):")
        for name, seconds in stages.items():
            print(f"  {name:13s} {seconds:.3f}")
        config = SynthConfig(scenes=args.scenes, seed=1, workers=args.workers, scene=scene_config)
        summary = generate(tmp / "run", config, progress=False)
        print(f"{args.scenes} scenes with {args.workers} workers: {summary.seconds:.1f} s, "
              f"{summary.scenes_per_second:.2f} scenes/s (start-up included)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
