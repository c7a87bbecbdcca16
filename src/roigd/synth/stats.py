"""Numbers and a contact sheet for a synthetic data set (``roigd synth --stats / --preview``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from roigd.data.vmrd import VMRDDataset
from roigd.errors import DataError
from roigd.geometry import box_iou
from roigd.records import Annotation, centre_covered

OVERLAP_IOU = 0.1


def _has_overlap(annotation: Annotation, threshold: float = OVERLAP_IOU) -> bool:
    if len(annotation.objects) < 2:
        return False
    iou = box_iou(annotation.boxes, annotation.boxes)
    np.fill_diagonal(iou, 0.0)
    return bool((iou >= threshold).any())


def _summary(values: list[float]) -> dict:
    if not values:
        return {"mean": 0.0, "min": 0, "max": 0}
    return {"mean": float(np.mean(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def dataset_stats(root: str | Path) -> dict:
    """Counts over every scene of the data set at ``root``.

    objects_per_scene, grasps_per_object (all objects) and
    grasps_per_graspable_object (objects with at least one grasp) as
    mean / min / max; categories: objects per class; overlapping_scenes:
    scenes with two boxes of IoU >= 0.1; stacked_scenes: scenes with an
    object lying on another (a ``father``); covered_objects / covered_share:
    objects whose box-centre pixel shows another object in the instance mask
    (the case the paper's cascade gets wrong), None without ``Masks/``.
    """
    dataset = VMRDDataset(root)
    n_objects, per_object, per_graspable = [], [], []
    categories: Counter = Counter()
    overlapping = stacked = total_grasps = covered = 0
    masked = dataset.has_masks()
    splits = {}
    for name in ("trainval", "test"):
        try:
            splits[name] = len(dataset.split_ids(name))
        except DataError:
            splits[name] = 0
    for i in range(len(dataset)):
        ann = dataset.annotation(i)
        n_objects.append(len(ann.objects))
        categories.update(ann.class_names)
        counts = np.bincount(ann.grasp_owner, minlength=len(ann.objects)) if ann.objects else np.zeros(0)
        per_object.extend(counts.tolist())
        per_graspable.extend(c for c in counts.tolist() if c > 0)
        total_grasps += int(ann.grasps.shape[0])
        overlapping += _has_overlap(ann)
        stacked += any(o.parents for o in ann.objects)
        if masked:
            mask = dataset.load_mask(dataset.ids[i])
            covered += sum(centre_covered(mask, obj) for obj in ann.objects)
    scenes = len(dataset)
    return {
        "root": str(root),
        "scenes": scenes,
        "splits": splits,
        "objects": int(sum(n_objects)),
        "objects_per_scene": _summary(n_objects),
        "categories": dict(sorted(categories.items())),
        "grasps": total_grasps,
        "grasps_per_object": _summary(per_object),
        "grasps_per_graspable_object": _summary(per_graspable),
        "graspable_share": len(per_graspable) / max(len(per_object), 1),
        "overlapping_scenes": overlapping,
        "overlapping_share": overlapping / max(scenes, 1),
        "stacked_scenes": stacked,
        "stacked_share": stacked / max(scenes, 1),
        "covered_objects": covered if masked else None,
        "covered_share": covered / max(sum(n_objects), 1) if masked else None,
    }


def draw_preview(root: str | Path, path: str | Path, count: int = 12, columns: int = 4) -> Path:
    """Contact sheet PNG of the first ``count`` scenes: boxes and grasps coloured by owner.

    Each scene is drawn by :func:`roigd.viz.draw_objects`: grasps with their
    opening edges (where the fingers are) thick and their jaw edges thin.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from roigd.fileio import atomic_open
    from roigd.viz import annotation_objects, draw_objects

    dataset = VMRDDataset(root)
    n = min(count, len(dataset))
    columns = max(1, min(columns, n))
    rows = max(1, -(-n // columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 3.2 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for k in range(n):
        sample = dataset[k]
        ax = axes.ravel()[k]
        ax.imshow(draw_objects(sample.image, annotation_objects(sample.annotation)))
        ax.set_title(sample.image_id, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=110)
    plt.close(fig)
    return path
