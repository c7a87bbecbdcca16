"""Label the scenes of a ``roigd synth`` data set again, with other labelling settings.

The grasp labeller samples candidate rectangles and keeps those the simulated
gripper can execute (:mod:`roigd.synth.grasps`); with the default 100
candidates an object gets a handful of grasps, a sample of the ones it has.
The rectangle metric calls a predicted grasp right only near a label, so a
sparse sample calls good grasps wrong (a tape roll can be held anywhere on its
wall, and its labels cover three or four places). Relabelling rebuilds every
scene from ``Scenes/<id>.json``, renders it again, checks that the rendering
is the one written (the instance mask may differ in at most
``MAX_MASK_PIXELS_CHANGED`` pixels; otherwise a DataError names the scene),
and labels it with ``labels``; the scenes, boxes, classes, images, depth and
masks stay the same (their files are copied), only ``Grasps/`` changes; the
annotation is copied last, so an annotation on disk means a complete scene.
The labeller is this version's: a set made before a labeller change (see
docs/experiments.md) gets the current candidate rules, with the settings given.

Scene ``id`` draws its candidates from ``SeedSequence([seed, int(id), RELABEL_STREAM])``
(``seed`` from the source's ``meta.json``), so the result does not depend on
``workers``; ``draw`` N > 0 uses ``SeedSequence([seed, int(id), RELABEL_STREAM, N])``
instead: the same scenes labelled with the same settings from other candidates,
to measure how much a score owes to the labeller's own random draw. The new
folder's ``meta.json`` is the source's with ``labels`` replaced and
``relabelled_from`` (the source folder, its labels and the draw) added;
its splits are the source's, restricted to ``split`` when one is given.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from roigd.data.vmrd import (
    ANNOTATIONS_DIR,
    DEPTH_DIR,
    GRASPS_DIR,
    IMAGES_DIR,
    MASKS_DIR,
    VMRDDataset,
    grasp_lines,
    write_image_sets,
)
from roigd.errors import DataError, UsageError
from roigd.fileio import atomic_write_bytes, atomic_write_text
from roigd.synth.grasps import LabelConfig, label_grasps
from roigd.synth.gripper import GripperConfig
from roigd.synth.scene import connect, rebuild_scene, render
from roigd.synth.workers import run_tasks
from roigd.synth.writer import META_FILE, SCENES_DIR, read_meta, read_scene_record, scene_sample, write_meta

RELABEL_STREAM = 0x2E1A
MAX_MASK_PIXELS_CHANGED = 50


@dataclass(frozen=True)
class RelabelSummary:
    """What a relabelling wrote: scenes, grasps before and after, seconds taken."""

    root: Path
    scenes: int
    grasps_before: int
    grasps_after: int
    seconds: float

    def to_dict(self) -> dict:
        return {"out": str(self.root), "scenes": self.scenes, "grasps_before": self.grasps_before,
                "grasps_after": self.grasps_after, "seconds": self.seconds}


def source_labels(root: Path) -> tuple[dict, LabelConfig]:
    """The source's ``meta.json`` and the labelling settings it records."""
    meta = read_meta(root)
    try:
        recorded = dict(meta["labels"])
        recorded["gripper"] = GripperConfig(**recorded["gripper"])
        return meta, LabelConfig(**recorded)
    except (KeyError, TypeError) as exc:
        raise DataError(Path(root) / META_FILE, f"no usable 'labels' settings ({exc})") from None


def labels_with(base: LabelConfig, tries: int, max_per_object: int) -> LabelConfig:
    """``base`` with ``tries`` candidates per object (giving up on an object after 30% of them
    without a grasp, as the defaults do) and at most ``max_per_object`` grasps."""
    if tries < 1 or max_per_object < 1:
        raise UsageError(f"label tries and grasps per object must be at least 1, got {tries} and {max_per_object}")
    return replace(base, tries_per_object=tries, give_up_after=max(1, round(0.3 * tries)),
                   max_per_object=max_per_object)


def label_stream(seed: int, image_id: str, draw: int = 0) -> np.random.SeedSequence:
    """The seed sequence scene ``image_id`` draws its relabelling candidates from (module doc;
    ``relabel`` refuses a negative ``draw``)."""
    entropy = [int(seed), int(image_id), RELABEL_STREAM] + ([int(draw)] if draw else [])
    return np.random.SeedSequence(entropy)


def _relabel_one(client: int, src: Path, out: Path, dataset: VMRDDataset, i: int, seed: tuple[int, int],
                 labels: LabelConfig, texture_dir: Path) -> tuple[int, int]:
    """Relabel and write scene ``i`` (``seed``: the source's seed and the draw); returns its grasp
    counts before and after."""
    iid = dataset.ids[i]
    old_grasps, old_mask = dataset.annotation(i).grasps.shape[0], dataset.load_mask(iid)
    record = read_scene_record(src, iid)
    scene = rebuild_scene(client, record, texture_dir)
    rendering = render(scene)
    visible = sorted((pos for pos, item in enumerate(record["objects"]) if item["index"]),
                     key=lambda pos: record["objects"][pos]["index"])
    mask = scene_sample(iid, scene, rendering, visible, {}).mask
    if old_mask is None or old_mask.shape != mask.shape:
        raise DataError(src / MASKS_DIR / f"{iid}.png", "missing or of another size than the rebuilt scene")
    changed = int((old_mask != mask).sum())
    if changed > MAX_MASK_PIXELS_CHANGED:
        raise DataError(src / SCENES_DIR / f"{iid}.json",
                        f"the rebuilt scene differs from the written mask in {changed} pixels "
                        "(scene record edited, or written by another version?)")
    rng = np.random.default_rng(label_stream(seed[0], iid, seed[1]))
    sample = scene_sample(iid, scene, rendering, visible, label_grasps(scene, rendering, visible, rng, labels))
    for folder, name in ((SCENES_DIR, f"{iid}.json"), (IMAGES_DIR, f"{iid}.jpg"), (DEPTH_DIR, f"{iid}.png"),
                         (MASKS_DIR, f"{iid}.png")):
        if (src / folder / name).is_file():
            atomic_write_bytes(out / folder / name, (src / folder / name).read_bytes())
    atomic_write_text(out / GRASPS_DIR / f"{iid}.txt", grasp_lines(sample.annotation))
    atomic_write_bytes(out / ANNOTATIONS_DIR / f"{iid}.xml", (src / ANNOTATIONS_DIR / f"{iid}.xml").read_bytes())
    return old_grasps, sample.annotation.grasps.shape[0]


_STATE: dict = {}


def _init_worker(src: str, out: str, split: str | None, seed: tuple[int, int], labels: LabelConfig,
                 texture_dir: str) -> None:
    dataset = VMRDDataset(src)
    _STATE.update(client=connect(), src=Path(src), out=Path(out), seed=seed, labels=labels,
                  texture_dir=Path(texture_dir), dataset=dataset.split(split) if split else dataset)


def _run_one(i: int) -> tuple[int, int]:
    s = _STATE
    return _relabel_one(s["client"], s["src"], s["out"], s["dataset"], i, s["seed"], s["labels"], s["texture_dir"])


def _close_worker() -> None:
    import pybullet as p

    p.disconnect(_STATE["client"])
    _STATE.clear()


def relabel(src: str | Path, out: str | Path, labels: LabelConfig, split: str | None = None, workers: int = 1,
            progress: bool = True, draw: int = 0) -> RelabelSummary:
    """Write ``src``'s scenes (those of ``split``, or all) with new grasp labels into ``out``
    (``draw``: which candidates, see the module doc)."""
    import time

    from tqdm import tqdm

    src, out = Path(src), Path(out)
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if draw < 0:
        raise UsageError(f"--draw must be 0 or more, got {draw}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"output folder {out} is not a new or empty folder")
    if out.resolve() == src.resolve():
        raise UsageError("the output folder must differ from the source")
    meta, before = source_labels(src)
    dataset = VMRDDataset(src)
    splits = {name: dataset.split_ids(name) for name in ("trainval", "test")}
    if split is not None:
        dataset = dataset.split(split)
        splits = {name: ids for name, ids in splits.items() if name == split}
    seed = int(meta.get("seed", 0))
    start = time.perf_counter()
    (out / SCENES_DIR).mkdir(parents=True, exist_ok=True)
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-relabel-"))
    bar = tqdm(total=len(dataset), unit="scene", desc="relabel", file=sys.stderr, disable=not progress)
    try:
        initargs = (str(src), str(out), split, (seed, draw), labels, str(texture_dir))
        counts = run_tasks(len(dataset), workers, _init_worker, initargs, _run_one, _close_worker,
                           progress=bar.update)
    finally:
        bar.close()
        shutil.rmtree(texture_dir, ignore_errors=True)
    write_image_sets(out, splits)
    new_meta = dict(meta, labels=asdict(labels), relabelled_from={"folder": str(src), "labels": asdict(before),
                                                                          "draw": draw})
    write_meta(out, new_meta)
    return RelabelSummary(root=out, scenes=len(counts), grasps_before=sum(c[0] for c in counts),
                          grasps_after=sum(c[1] for c in counts), seconds=time.perf_counter() - start)
