"""Grasp-score calibration: make "score > 0.5" mean "more likely right than wrong".

The grasp classifier is trained against hard-mined negatives (3 per
positive), so its softmax scores sit near the positive share of that set
and say little about how often a grasp is right. Platt scaling fixes the
meaning without changing any ranking: on held-out images, each grasp of
each *found* object (the first true-positive detection of a ground-truth
object with grasps; for single-object data the top detection) gets the
outcome "right by the rectangle metric against that object's own grasps",
and a one-feature logistic regression ``P(right) = sigmoid(a * logit(p) + b)``
is fitted to those outcomes. ROI-GD then reports the calibrated score
(``ModelConfig.grasp_score_calibration``).

Shapes: M judged grasps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from roigd.data.base import GraspDataset
from roigd.errors import UsageError
from roigd.evaluation.predictions import ImagePredictions
from roigd.evaluation.scoring import found_objects, has_label_or_box
from roigd.geometry import rectangle_metric

BIN_EDGES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
"""Score bins of the reliability table."""


@dataclass(frozen=True)
class GraspOutcomes:
    """scores (M,) the grasps' scores; right (M,) bool; best (M,) bool, True for each object's
    first (best-scored) grasp; objects: the found objects judged."""

    scores: np.ndarray
    right: np.ndarray
    best: np.ndarray
    objects: int


def grasp_outcomes(dataset: GraspDataset, predictions: Mapping[str, ImagePredictions],
                   ids: Sequence[str]) -> GraspOutcomes:
    """Score and outcome of every grasp of every found object with ground-truth grasps in ``ids``.

    Found objects are matched as mAP matches them
    (:func:`roigd.evaluation.scoring.found_objects`). Single-object data (or
    predictions without labels and boxes): the image's top detection, judged
    against all the image's grasps.
    """
    annotations = [dataset.annotation(dataset.position(image_id)) for image_id in ids]
    if dataset.single_object or not has_label_or_box(predictions):
        judged = [(predictions[image_id].best(), ann.grasps) for image_id, ann in zip(ids, annotations)
                  if image_id in predictions and predictions[image_id].detections and ann.grasps.shape[0]]
    else:
        judged = [(found.detection, found.grasps) for found in found_objects(annotations, ids, predictions)]
    judged = [(det, own) for det, own in judged if det.grasps.shape[0]]
    if not judged:
        return GraspOutcomes(np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0, dtype=bool), 0)
    scores = [np.asarray(det.grasp_scores, dtype=np.float64) for det, _ in judged]
    right = [rectangle_metric(det.grasps, own) for det, own in judged]
    best = [np.arange(len(s)) == 0 for s in scores]
    return GraspOutcomes(np.concatenate(scores), np.concatenate(right), np.concatenate(best), len(judged))


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-7, 1 - 1e-7)
    return np.log(p) - np.log1p(-p)


def fit_platt(scores: np.ndarray, right: np.ndarray, ridge: float = 1e-3, iterations: int = 50) -> tuple[float, float]:
    """``(a, b)`` of ``P(right) = sigmoid(a * logit(score) + b)`` by Newton's method (maximum likelihood).

    A small ridge on ``a`` and ``b`` keeps the fit finite when the outcomes
    are (nearly) separable. UsageError when there are fewer than 20 grasps,
    when all outcomes are the same, or when the scores rank wrong grasps
    above right ones (a <= 0: calibration would reverse the order).
    """
    right = np.asarray(right, dtype=np.float64)
    if right.size < 20 or right.min() == right.max():
        raise UsageError(f"calibration needs at least 20 judged grasps with both outcomes, got {right.size} "
                         f"({int(right.sum())} right)")
    x = np.stack([_logit(np.asarray(scores, dtype=np.float64)), np.ones_like(right)], axis=1)
    theta = np.zeros(2)
    for _ in range(iterations):
        p = 1 / (1 + np.exp(-(x @ theta)))
        gradient = x.T @ (p - right) + ridge * theta
        hessian = (x * (p * (1 - p))[:, None]).T @ x + ridge * np.eye(2)
        step = np.linalg.solve(hessian, gradient)
        theta -= step
        if np.abs(step).max() < 1e-10:
            break
    a, b = float(theta[0]), float(theta[1])
    if not a > 0:
        raise UsageError(f"the grasp scores do not rank right grasps above wrong ones (fitted a = {a:.3g}); "
                         "calibration would reverse them")
    return a, b


def apply_platt(scores: np.ndarray, calibration: tuple[float, float]) -> np.ndarray:
    """``sigmoid(a * logit(scores) + b)`` (numpy twin of ``roigd.model.grasp_head.calibrate_scores``)."""
    a, b = calibration
    return 1 / (1 + np.exp(-(a * _logit(np.asarray(scores, dtype=np.float64)) + b)))


@dataclass(frozen=True)
class ReliabilityRow:
    """Grasps with a score in [low, high): how many, their mean score, the share right."""

    low: float
    high: float
    count: int
    mean_score: float
    accuracy: float


def reliability(scores: np.ndarray, right: np.ndarray, edges: Sequence[float] = BIN_EDGES) -> list[ReliabilityRow]:
    """The non-empty score bins (the last bin includes 1.0)."""
    scores = np.asarray(scores, dtype=np.float64)
    right = np.asarray(right, dtype=bool)
    which = np.clip(np.searchsorted(edges, scores, side="right") - 1, 0, len(edges) - 2)
    rows = []
    for i in range(len(edges) - 1):
        inside = which == i
        if inside.any():
            rows.append(ReliabilityRow(edges[i], edges[i + 1], int(inside.sum()), float(scores[inside].mean()),
                                       float(right[inside].mean())))
    return rows
