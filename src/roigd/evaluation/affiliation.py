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
  ``covered_on_other``: the share of those whose top-1 grasp's centre shows another object;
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
    covered_on_other: float
    covered_accuracy: float
    free_accuracy: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


TALLY_FIELDS = ("on_owner", "on_other", "on_background", "covered", "covered_on_other", "covered_right", "free",
                "free_right")
"""What :func:`image_tallies` counts per image: found objects by where their top grasp lies; found
objects with a covered box centre, how many of their grasps lie on another object and how many
are right; the found objects and right grasps of the rest."""


def _share(count: float, total: float) -> float:
    return float(count / total) if total else float("nan")


def image_tallies(dataset: GraspDataset, annotations: Sequence[Annotation], ids: Sequence[str],
                  found: Sequence[FoundObject]) -> np.ndarray:
    """(I, 8) int64: per image of ``ids`` (annotations in the same order) the counts of
    :data:`TALLY_FIELDS` among its ``found`` objects (from
    :func:`roigd.evaluation.scoring.found_objects`).

    Needs instance masks (``dataset.has_masks()``); a DataError from the reader when a mask file is
    missing or malformed. Reads only the masks of images with a found object, one at a time.
    """
    row_of = {image_id: i for i, image_id in enumerate(ids)}
    tallies = np.zeros((len(ids), len(TALLY_FIELDS)), dtype=np.int64)
    column = {name: k for k, name in enumerate(TALLY_FIELDS)}
    mask_id, mask = None, np.zeros((0, 0), dtype=np.int32)
    for obj in found:
        if obj.image_id != mask_id:  # found objects come image by image: one mask in memory
            mask_id, mask = obj.image_id, dataset.load_mask(obj.image_id)
        row = tallies[row_of[obj.image_id]]
        truth = annotations[row_of[obj.image_id]].objects[obj.position]
        grasps = obj.detection.grasps
        where = None
        if grasps.shape[0]:
            value = mask_value_at(mask, grasps[0, 0], grasps[0, 1])
            where = "on_owner" if value == truth.index else "on_background" if value == 0 else "on_other"
            row[column[where]] += 1
        right = top1_correct(grasps[0] if grasps.shape[0] else None, obj.grasps)
        kind = "covered" if centre_covered(mask, truth) else "free"
        row[column[kind]] += 1
        row[column[f"{kind}_right"]] += int(right)
        if kind == "covered" and where == "on_other":
            row[column["covered_on_other"]] += 1
    return tallies


def summarize_tallies(tallies: np.ndarray, image_counts: np.ndarray | None = None) -> Affiliation:
    """The Affiliation of (I, 8) tallies, image i counted ``image_counts[i]`` times (default once)."""
    weighted = tallies if image_counts is None else tallies * np.asarray(image_counts, dtype=np.int64)[:, None]
    t = dict(zip(TALLY_FIELDS, weighted.sum(axis=0).tolist()))
    n = t["covered"] + t["free"]
    return Affiliation(found=int(n), on_owner=_share(t["on_owner"], n), on_other=_share(t["on_other"], n),
                       on_background=_share(t["on_background"], n), covered=int(t["covered"]),
                       covered_on_other=_share(t["covered_on_other"], t["covered"]),
                       covered_accuracy=_share(t["covered_right"], t["covered"]),
                       free_accuracy=_share(t["free_right"], t["free"]))

