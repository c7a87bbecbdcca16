"""Benchmark: `roigd score` on a VMRD-layout data set of 10,000 images x 100 grasps.

Writes, in a temporary folder, the annotation files of a VMRD-layout data set
(``Annotations/*.xml``, ``Grasps/*.txt``, ``ImageSets/Main/test.txt``; no
images: the reader takes the size from the XML and scoring reads no pixels)
and a predictions file with noisy detections (some wrong classes, some
misplaced boxes, false positives, grasps near or far from the truth). Then it
times ``roigd score --json`` in a subprocess (interpreter start included).
Generation is timed separately. Goal: scoring in < 30 s on 2 cores.

    python benchmarks/bench_score.py [--images 10000] [--grasps 100] [--objects 5] [--seed 0]
                                     [--phases] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.data.vmrd import ANNOTATIONS_DIR, GRASPS_DIR, VMRDDataset, annotation_xml, grasp_lines, write_image_sets
from roigd.evaluation.predictions import Detection, ImagePredictions, read_predictions, write_predictions
from roigd.evaluation.scoring import score
from roigd.fileio import atomic_write_text
from roigd.records import Annotation, GraspObject, Sample

GOAL_SECONDS = 30.0
IMAGE_SIZE = (750, 1000)
CLASSES = tuple(f"class{c:02d}" for c in range(31))
PREDICTED_GRASPS = 5
FALSE_POSITIVES = 2


def random_annotation(rng: np.random.Generator, image_id: str, n_objects: int, n_grasps: int) -> Annotation:
    """Objects with boxes of 80-300 px and ``n_grasps`` grasps shared among them, inside their boxes."""
    height, width = IMAGE_SIZE
    sizes = rng.uniform(80, 300, size=(n_objects, 2))
    corner = rng.uniform(0, 1, size=(n_objects, 2)) * (np.array([width, height]) - sizes - 1)
    boxes = np.concatenate([corner, corner + sizes], axis=1)
    objects = tuple(GraspObject(index=k + 1, name=str(rng.choice(CLASSES)), box=boxes[k]) for k in range(n_objects))
    owner = np.sort(rng.integers(0, n_objects, size=n_grasps))
    frac = rng.uniform(0.2, 0.8, size=(n_grasps, 2))
    centres = boxes[owner, :2] + frac * sizes[owner]
    grasps = np.column_stack([centres, rng.uniform(20, 80, n_grasps), rng.uniform(10, 30, n_grasps),
                              rng.uniform(-90, 90, n_grasps)])
    return Annotation(image_id=image_id, size=IMAGE_SIZE, objects=objects, grasps=grasps, grasp_owner=owner)


def noisy_predictions(rng: np.random.Generator, ann: Annotation) -> ImagePredictions:
    """One detection per object (jittered box, 10% wrong class) plus false positives."""
    detections = []
    for position, obj in enumerate(ann.objects):
        own = ann.grasps_of(position)
        picks = own[rng.integers(0, own.shape[0], PREDICTED_GRASPS)] if own.shape[0] else np.zeros((0, 5))
        grasps = picks + rng.normal(0, 1, picks.shape) * np.array([6.0, 6.0, 4.0, 3.0, 15.0])
        grasps[:, 2:4] = np.abs(grasps[:, 2:4])
        box = obj.box + rng.normal(0, 12, 4)
        box = np.concatenate([np.minimum(box[:2], box[2:]), np.maximum(box[:2], box[2:])])
        label = obj.name if rng.uniform() > 0.1 else str(rng.choice(CLASSES))
        detections.append(Detection(label=label, score=float(rng.uniform()), box=box, grasps=grasps,
                                    grasp_scores=np.sort(rng.uniform(size=grasps.shape[0]))[::-1]))
    for _ in range(FALSE_POSITIVES):
        x, y = rng.uniform(0, 800), rng.uniform(0, 600)
        grasp = np.array([[x + 50, y + 50, 40, 20, rng.uniform(-90, 90)]])
        detections.append(Detection(label=str(rng.choice(CLASSES)), score=float(rng.uniform(0, 0.5)),
                                    box=np.array([x, y, x + 100, y + 100]), grasps=grasp, grasp_scores=[0.5]))
    return ImagePredictions(ann.image_id, detections)


def generate(root: Path, n_images: int, n_objects: int, n_grasps: int, seed: int) -> Path:
    """Write the data set's annotation files under ``root`` and return the predictions file."""
    rng = np.random.default_rng(seed)
    ids, preds = [], []
    for i in range(n_images):
        ann = random_annotation(rng, f"{i:05d}", n_objects, n_grasps)
        atomic_write_text(root / GRASPS_DIR / f"{ann.image_id}.txt", grasp_lines(ann))
        atomic_write_text(root / ANNOTATIONS_DIR / f"{ann.image_id}.xml", annotation_xml(ann, f"{ann.image_id}.jpg"))
        ids.append(ann.image_id)
        preds.append(noisy_predictions(rng, ann))
    write_image_sets(root, {"test": ids})
    path = root / "predictions.json"
    write_predictions(path, preds)
    return path


def time_score(root: Path, predictions: Path) -> tuple[float, dict]:
    """Wall seconds of ``roigd score --json`` in a fresh interpreter, and its JSON result."""
    command = [sys.executable, "-m", "roigd.cli.main", "score", "--data", str(root), "--format", "vmrd",
               "--predictions", str(predictions), "--split", "test", "--json"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"roigd score failed ({done.returncode}): {done.stderr.strip()}")
    return seconds, json.loads(done.stdout)


class _Cached(GraspDataset):
    """Annotations read once and kept, so that scoring alone can be timed."""

    format_name = "vmrd"

    def __init__(self, annotations: dict[str, Annotation]) -> None:
        self._annotations = annotations
        super().__init__(".", list(annotations))

    def load_annotation(self, image_id: str) -> Annotation:
        return self._annotations[image_id]

    def load_sample(self, image_id: str) -> Sample:
        raise NotImplementedError("the benchmark has no images")


def time_phases(root: Path, predictions: Path) -> dict[str, float]:
    """In-process seconds of: reading the predictions, reading the annotations, the metrics alone."""
    start = time.perf_counter()
    preds = read_predictions(predictions)
    read_s = time.perf_counter() - start
    dataset = VMRDDataset(root)
    start = time.perf_counter()
    annotations = {image_id: dataset.load_annotation(image_id) for image_id in dataset.ids}
    annotations_s = time.perf_counter() - start
    start = time.perf_counter()
    score(_Cached(annotations), preds)
    return {"read_predictions_s": read_s, "read_annotations_s": annotations_s,
            "metrics_s": time.perf_counter() - start}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=10_000)
    parser.add_argument("--grasps", type=int, default=100, help="ground-truth grasps per image")
    parser.add_argument("--objects", type=int, default=5, help="objects per image")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--phases", action="store_true",
                        help="also time reading predictions, reading annotations and the metrics in-process")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="roigd-bench-score-") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        predictions = generate(root, args.images, args.objects, args.grasps, args.seed)
        generation = time.perf_counter() - start
        predictions_mb = predictions.stat().st_size / 1e6
        seconds, result = time_score(root, predictions)
        phases = time_phases(root, predictions) if args.phases else {}
    report = {"images": args.images, "grasps_per_image": args.grasps, "objects_per_image": args.objects,
              "generation_s": generation, "predictions_mb": predictions_mb, "score_s": seconds,
              "images_per_s": args.images / seconds, "goal_s": GOAL_SECONDS,
              "grasp_accuracy": result["grasp_accuracy"], "map_grasp": result["map_grasp"],
              "map_object": result["map_object"], **phases}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"generated {args.images:,d} images x {args.grasps} grasps ({args.objects} objects each) "
          f"and {predictions_mb:.1f} MB of predictions in {generation:.1f} s")
    print(f"roigd score: {seconds:.2f} s ({report['images_per_s']:,.0f} images/s; goal < {GOAL_SECONDS:.0f} s)")
    print(f"  grasp accuracy {report['grasp_accuracy']:.4f}, mAP with grasp {report['map_grasp']:.4f}, "
          f"object mAP {report['map_object']:.4f}")
    if phases:
        print("in-process: " + ", ".join(f"{k[:-2].replace('_', ' ')} {v:.2f} s" for k, v in phases.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
