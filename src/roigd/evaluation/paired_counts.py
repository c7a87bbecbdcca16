"""Paired counts: where two predictions files on the same images differ in outcome, one by one.

The bootstrap (:mod:`roigd.evaluation.bootstrap`) says how sure a difference
of a metric is; these counts say what it is made of: a difference of 1.3
points on 386 images may be 5 images one way and none the other, or 12 and 7.
Two units are counted: images (the top-1 grasp of ``grasp_accuracy``) and
ground-truth objects with grasps (found, and the top grasp of the detection
that found them right: the outcome ``found_grasp_accuracy`` and mAP with
grasp count). Each count comes with an exact two-sided sign test (McNemar's).
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from roigd.evaluation.bootstrap import JudgedImages


@dataclass(frozen=True)
class Changes:
    """Units (images or objects) right in one file and wrong in the other.

    judged: units judged in both files.
    a_only / b_only: units right in A only / in B only.
    p_value: two-sided exact sign test of ``a_only`` against ``b_only``: the
        chance of a split at least this uneven if each changed unit were a fair
        coin; 1.0 when none changed.
    """

    judged: int
    a_only: int
    b_only: int
    p_value: float

    @classmethod
    def of(cls, right_a: np.ndarray, right_b: np.ndarray) -> Changes:
        """From (U,) bools: each judged unit right in A, in B."""
        a_only, b_only = int(np.sum(right_a & ~right_b)), int(np.sum(right_b & ~right_a))
        return cls(judged=int(right_a.shape[0]), a_only=a_only, b_only=b_only, p_value=sign_test(a_only, b_only))

    def to_dict(self) -> dict[str, float]:
        return {"judged": self.judged, "a_only": self.a_only, "b_only": self.b_only, "p_value": self.p_value}


def sign_test(a_only: int, b_only: int) -> float:
    """Two-sided exact binomial p-value of ``a_only`` against ``b_only`` successes at 1/2."""
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _same_images(a: JudgedImages, b: JudgedImages) -> None:
    if a.images != b.images:
        raise ValueError(f"the two files were judged on {sorted({a.images, b.images})} images")


def top1_changes(a: JudgedImages, b: JudgedImages) -> Changes:
    """The images (with ground-truth grasps) whose top-1 grasp is right in one file only.

    Raises ValueError when the two were judged on different numbers of images.
    """
    _same_images(a, b)
    both = np.isfinite(a.top1) & np.isfinite(b.top1)
    return Changes.of(a.top1[both] == 1.0, b.top1[both] == 1.0)


def _objects_right(judged: JudgedImages) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool per ground-truth object: has grasps; found with a right top grasp."""
    _, truth, judgement, _ = judged.objects
    right = np.zeros(truth.labels.shape[0], dtype=bool)
    right[judgement.gt_index[judgement.grasp_tp]] = True
    return truth.has_grasps, right


def object_changes(a: JudgedImages, b: JudgedImages) -> Changes | None:
    """The objects with grasps found with a right top grasp in one file only (None: a file without objects).

    An object counts as right in a file when the detection that finds it
    (first in mAP with grasp's order) has a right top-1 grasp; not found, or
    found with a wrong grasp, is wrong. Raises ValueError when the two were
    judged on other images or other ground truth.
    """
    _same_images(a, b)
    if a.objects is None or b.objects is None:
        return None
    (graspable, right_a), (graspable_b, right_b) = _objects_right(a), _objects_right(b)
    if graspable.shape != graspable_b.shape or not np.array_equal(graspable, graspable_b):
        raise ValueError("the two files were judged against other ground-truth objects")
    return Changes.of(right_a[graspable], right_b[graspable])
