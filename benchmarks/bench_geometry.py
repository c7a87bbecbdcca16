"""Benchmark: rotated-rectangle IoU pairs per second (roigd.geometry.rotated_iou).

Two all-pairs matrices of 1000 x 1000 grasps:
- realistic: grasps of 10-80 px (opening and jaw) anywhere in a 640 x 480 image,
  so most pairs are far apart and skipped by the circle test;
- dense: the same sizes with centres within 15 px of one point, so nearly
  every pair overlaps and is clipped exactly.
Goal: >= 200,000 pairs/s. Prints numbers (``--json``: one JSON object).

    python benchmarks/bench_geometry.py [--n 1000] [--repeats 3] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from roigd.geometry import rotated_iou

GOAL_PAIRS_PER_S = 200_000


def random_grasps(rng: np.random.Generator, n: int, centre_box: tuple[float, float, float, float]) -> np.ndarray:
    """(n, 5) grasps with centres uniform in ``centre_box`` (x0, y0, x1, y1), sides 10-80 px."""
    x0, y0, x1, y1 = centre_box
    return np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), rng.uniform(10, 80, n),
                     rng.uniform(10, 80, n), rng.uniform(-90, 90, n)], axis=1)


def time_case(a: np.ndarray, b: np.ndarray, repeats: int) -> dict:
    """Median seconds of ``rotated_iou(a, b)`` and what the matrix holds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        iou = rotated_iou(a, b)
        times.append(time.perf_counter() - start)
    seconds = float(np.median(times))
    pairs = a.shape[0] * b.shape[0]
    return {"pairs": pairs, "seconds": seconds, "pairs_per_s": pairs / seconds,
            "overlapping_fraction": float(np.mean(iou > 0)), "goal_pairs_per_s": GOAL_PAIRS_PER_S}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="grasps per side of the all-pairs matrix")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    image = (0.0, 0.0, 640.0, 480.0)
    spot = (305.0, 225.0, 335.0, 255.0)
    cases = {
        "realistic": time_case(random_grasps(rng, args.n, image), random_grasps(rng, args.n, image), args.repeats),
        "dense": time_case(random_grasps(rng, args.n, spot), random_grasps(rng, args.n, spot), args.repeats),
    }
    if args.json:
        print(json.dumps(cases))
        return 0
    for name, c in cases.items():
        print(f"{name:9s} {c['pairs']:>9,d} pairs in {c['seconds']:.3f} s: {c['pairs_per_s']:>12,.0f} pairs/s "
              f"({100 * c['overlapping_fraction']:.1f}% overlap; goal {GOAL_PAIRS_PER_S:,d})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
