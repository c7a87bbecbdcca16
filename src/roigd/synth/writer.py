"""Writing synthetic scenes in the VMRD layout, plus their rebuild records.

Per scene: the VMRD files through :func:`roigd.data.vmrd.write_sample`
(``JPEGImages``, ``Annotations``, ``Grasps``, ``Depth``, ``Masks``) and
``Scenes/<id>.json``: camera (intrinsics, pose, matrices' inputs), lighting,
table, and every object with its shape parameters, colour, mass and settled
pose, so that the scene can be rebuilt in pybullet. Per data set:
``ImageSets/Main/{trainval,test}.txt`` and ``meta.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from roigd.data.vmrd import write_image_sets, write_sample
from roigd.fileio import atomic_write_text
from roigd.records import Annotation, GraspObject, Sample
from roigd.synth.scene import Rendering, Scene

SCENES_DIR = "Scenes"
META_FILE = "meta.json"
GENERATOR_VERSION = 1
"""Bumped whenever the same seed and arguments would give different scenes."""


def visible_objects(scene: Scene, rendering: Rendering, min_pixels: int) -> list[int]:
    """Positions in ``scene.objects`` of the objects with at least ``min_pixels`` visible pixels."""
    counts = np.bincount(rendering.segmentation[rendering.segmentation >= 0].ravel(),
                         minlength=max(o.body for o in scene.objects) + 1 if scene.objects else 1)
    return [i for i, o in enumerate(scene.objects) if counts[o.body] >= min_pixels]


def scene_sample(image_id: str, scene: Scene, rendering: Rendering, visible: list[int],
                 grasps: dict[int, np.ndarray]) -> Sample:
    """The :class:`Sample` of a scene: objects numbered 1.. in ``visible`` order.

    Boxes enclose each object's visible mask (pixel centres, our convention);
    parents / children are the support relations among visible objects.
    """
    index_of = {pos: k + 1 for k, pos in enumerate(visible)}
    seg = rendering.segmentation
    mask = np.zeros(seg.shape, dtype=np.int32)
    objects, all_grasps, owners = [], [], []
    children: dict[int, list[int]] = {pos: [] for pos in visible}
    for pos in visible:
        for parent in scene.parents.get(pos, ()):
            if parent in index_of:
                children[parent].append(index_of[pos])
    for k, pos in enumerate(visible):
        pixels = seg == scene.objects[pos].body
        mask[pixels] = index_of[pos]
        vs, us = np.nonzero(pixels)
        box = np.array([us.min(), vs.min(), us.max(), vs.max()], dtype=np.float64)
        parents = tuple(sorted(index_of[q] for q in scene.parents.get(pos, ()) if q in index_of))
        objects.append(GraspObject(index=index_of[pos], name=scene.objects[pos].spec.category, box=box,
                                   parents=parents, children=tuple(sorted(children[pos]))))
        g = grasps.get(pos, np.zeros((0, 5)))
        all_grasps.append(g)
        owners.extend([k] * len(g))
    height, width = seg.shape
    annotation = Annotation(image_id=image_id, size=(height, width), objects=tuple(objects),
                            grasps=np.concatenate(all_grasps) if all_grasps else np.zeros((0, 5)),
                            grasp_owner=np.asarray(owners, dtype=np.int64))
    return Sample(annotation=annotation, image=rendering.rgb, depth=rendering.depth, mask=mask)


def scene_record(image_id: str, scene: Scene, visible: list[int], rendering: Rendering) -> dict:
    """JSON-ready record from which :func:`roigd.synth.scene.rebuild_scene` rebuilds the scene."""
    index_of = {pos: k + 1 for k, pos in enumerate(visible)}
    seg = rendering.segmentation
    objects = []
    for pos, obj in enumerate(scene.objects):
        objects.append({
            "index": index_of.get(pos),
            "category": obj.spec.category,
            "visible_pixels": int(np.count_nonzero(seg == obj.body)),
            "position": list(obj.position),
            "orientation": list(obj.orientation),
            "parents": list(scene.parents.get(pos, ())),
            "spec": obj.spec.to_dict(),
        })
    return {
        "image_id": image_id,
        "generator_version": GENERATOR_VERSION,
        "units": "metres, quaternions x y z w, world z up, table top at z = 0",
        "camera": scene.camera.to_dict(),
        "lighting": asdict(scene.lighting),
        "table": scene.table.to_dict(),
        "objects": objects,
    }


def write_scene(root: Path, image_id: str, scene: Scene, rendering: Rendering, visible: list[int],
                grasps: dict[int, np.ndarray], jpeg_quality: int = 95) -> Sample:
    """Write one scene (VMRD files and ``Scenes/<id>.json``); returns the written sample."""
    sample = scene_sample(image_id, scene, rendering, visible, grasps)
    atomic_write_text(Path(root) / SCENES_DIR / f"{image_id}.json",
                      json.dumps(scene_record(image_id, scene, visible, rendering), indent=1) + "\n")
    write_sample(Path(root), sample, jpeg_quality=jpeg_quality)
    return sample


def write_splits(root: Path, ids: list[str], test_ids: set[str]) -> None:
    """``ImageSets/Main/trainval.txt`` and ``test.txt``, ids in scene order."""
    write_image_sets(Path(root), {"trainval": [i for i in ids if i not in test_ids],
                                  "test": [i for i in ids if i in test_ids]})


def write_meta(root: Path, meta: dict) -> None:
    """``meta.json``: generator version, seed, arguments, categories."""
    atomic_write_text(Path(root) / META_FILE, json.dumps(meta, indent=1) + "\n")


def _read_json(path: Path) -> dict:
    """A JSON file of a synthetic set (DataError if missing or broken)."""
    from roigd.errors import DataError

    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(path, "no such file (not a roigd synth data set?)") from None
    except json.JSONDecodeError as exc:
        raise DataError(path, f"malformed JSON ({exc.msg})", line=exc.lineno) from None


def read_meta(root: Path) -> dict:
    """The set's ``meta.json`` (DataError if missing or broken)."""
    return _read_json(Path(root) / META_FILE)


def read_scene_record(root: Path, image_id: str) -> dict:
    """The ``Scenes/<id>.json`` record of one scene (DataError if missing or broken)."""
    return _read_json(Path(root) / SCENES_DIR / f"{image_id}.json")
