"""Grasp-to-owner affiliation, measured with instance masks: on whose pixels the found objects' grasps lie.

The paper's case for ROI-GD is that a cascade, which gives each detected object the grasp
closest to its box centre, hands an object a neighbour's grasp where objects overlap. The
rectangle metric sees this only as "wrong"; on scenes with instance masks (our synthetic
sets write ``Masks/<id>.png``) it can be seen directly:

- ``on_owner`` / ``on_other`` / ``on_background``: of the found objects (the objects with
  grasps that a detection found, as in ``found_grasp_accuracy``), the shares whose top-1
  grasp's centre pixel shows the object itself / another object / no object (also: outside
  the image). A detection without grasps counts in none of the three.
- ``covered``: the found objects whose box-centre pixel shows another object, the case in
  which the grasp closest to the box centre may well be the other object's;
  ``covered_accuracy`` / ``free_accuracy``: the top-1 rectangle-metric accuracy of those and
  of the other found objects (their weighted mean is ``found_grasp_accuracy``).

Shares are in [0, 1]; NaN where nothing was counted. Grasp centres and box centres are
rounded to the nearest pixel (pixel centres at integers, as everywhere in roigd).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from roigd.data.base import GraspDataset
from roigd.evaluation.metrics import top1_correct
from roigd.records import Annotation, centre_covered, mask_value_at

if TYPE_CHECKING:
    from roigd.evaluation.scoring import FoundObject


@dataclass(frozen=True)
class Affiliation:
    """Where the found objects' top-1 grasps lie (see the module doc); ``found`` objects in all."""

    found: int
    on_owner: float
    on_other: float
    on_background: float
    covered: int
    covered_accuracy: float
    free_accuracy: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _share(count: int, total: int) -> float:
    return count / total if total else float("nan")


def affiliation(dataset: GraspDataset, annotations: Sequence[Annotation], ids: Sequence[str],
                found: Sequence[FoundObject]) -> Affiliation | None:
    """The affiliation of the ``found`` objects of the images ``ids`` (annotations in the same order;
    ``found`` from :func:`roigd.evaluation.scoring.found_objects`).

    None when ``dataset`` has no instance masks (checked on the first image); a DataError from
    the reader when a mask file of a set that has them is missing or malformed. Reads only the
    masks of images with a found object, one at a time.
    """
    if not ids or dataset.load_mask(ids[0]) is None:
        return None
    annotation_of = dict(zip(ids, annotations))
    mask_id, mask = None, np.zeros((0, 0), dtype=np.int32)
    where = {"owner": 0, "other": 0, "background": 0}
    covered = covered_right = free = free_right = 0
    for obj in found:
        if obj.image_id != mask_id:  # found objects come image by image: one mask in memory
            mask_id, mask = obj.image_id, dataset.load_mask(obj.image_id)
        truth = annotation_of[obj.image_id].objects[obj.position]
        grasps = obj.detection.grasps
        if grasps.shape[0]:
            value = mask_value_at(mask, grasps[0, 0], grasps[0, 1])
            where["owner" if value == truth.index else "background" if value == 0 else "other"] += 1
        right = top1_correct(grasps[0] if grasps.shape[0] else None, obj.grasps)
        if centre_covered(mask, truth):
            covered, covered_right = covered + 1, covered_right + right
        else:
            free, free_right = free + 1, free_right + right
    n = len(found)
    return Affiliation(found=n, on_owner=_share(where["owner"], n), on_other=_share(where["other"], n),
                       on_background=_share(where["background"], n), covered=covered,
                       covered_accuracy=_share(covered_right, covered), free_accuracy=_share(free_right, free))
