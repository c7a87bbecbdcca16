"""Grasp and detection metrics: rectangle-metric accuracy, AP, mAP with grasp.

Pure functions on numpy arrays (see ``docs/method.md``, "Evaluation"). They
take a whole data set at once as flat arrays, each row tagged with its image
number, so that the work is vectorised over images instead of looping over
them. Shape shorthand: I images, D detections, N ground-truth objects, G
ground-truth grasps (all images together), C classes (integer ids 0..C-1).
Boxes are (x1, y1, x2, y2) and grasps (x, y, w, h, theta) in pixels and
degrees, as in :mod:`roigd.geometry`.

Rectangle metric: a predicted grasp is right when some ground-truth grasp has
rotated IoU > 0.25 with it and an angle difference (modulo 180 degrees) below
30 degrees (:func:`roigd.geometry.rectangle_metric`).

Top-1 accuracy: an image's top-1 grasp (the first grasp of its highest-scoring
detection) is judged against all ground-truth grasps of the image; an image
without a prediction counts as wrong.

Detection matching follows PASCAL VOC: per image and class, detections are
taken by decreasing score; each takes the ground-truth object of its class with
the highest box IoU (as :func:`roigd.geometry.box_iou`, computed per pair by
:func:`roigd.geometry.paired_box_iou`; the first of equals in file order). With
IoU > 0.5 it is a true positive if that object is not yet matched, otherwise a
duplicate and a false positive; with IoU <= 0.5 it is a false positive. A
detection never falls back to its second-best object.

mAP with grasp adds that a true positive's top-1 grasp must satisfy the
rectangle metric against its matched object's own grasps. Two deliberate
differences from the authors' code (``docs/method.md``):

1. All ground truth counts: a class's objects count in every image, also in
   images where the class was not detected (their code counts a class's
   ground truth only in images with a detection of that class).
2. A higher-scored detection with a wrong grasp still takes its object: a
   later duplicate on the same object is a false positive (their code lets the
   duplicate take the object if its grasp is right).

mAP with grasp ranks the detections by their object score, as the paper and
the authors' code do (``rank="object"``). With ``rank="pair"`` it ranks each
detection, with its top-1 grasp, by object score x that grasp's score: the
confidence that both the object and its grasp are right (a probability when
both scores are calibrated). Matching for mAP with grasp then takes the
detections in that order too (the first on an object is its true positive
or its false positive); object mAP always ranks by the object score.

Objects with no ground-truth grasp are left out of mAP with grasp like VOC
"difficult" objects: they are not counted in the class's ground truth, and a
detection whose best-IoU object (IoU > 0.5) is one of them counts neither as a
true nor as a false positive. They count normally in object mAP.

The mean runs over the classes that have ground truth (for mAP with grasp:
objects with grasps). A detection of a class without ground truth is a false
positive of a class that is not averaged, so it changes nothing. Detections
with equal scores keep their input order (a stable sort), which fixes AP where
VOC's unstable sort would leave it to chance.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from roigd.geometry import (
    RECT_METRIC_ANGLE,
    RECT_METRIC_IOU,
    angle_difference,
    as_grasps,
    paired_box_iou,
    paired_rotated_iou,
)

BOX_IOU_THRESHOLD = 0.5
RANKINGS = ("object", "pair")
"""How mAP with grasp ranks detections (module doc): by object score, or by object score x top-1 grasp score."""


def accuracy(correct: Iterable[bool]) -> float:
    """Fraction of True values; NaN when there are none at all."""
    values = np.fromiter((bool(c) for c in correct), dtype=bool)
    return float(values.mean()) if values.size else float("nan")


def average_precision(scores: np.ndarray, is_tp: np.ndarray, n_gt: int) -> float:
    """Area under the precision-recall curve, all-point interpolation (VOC 2010+).

    scores: (D,) detection confidences; is_tp: (D,) bool, True for true
    positives (false positives otherwise; leave ignored detections out).
    n_gt: number of ground-truth objects. Detections are ranked by decreasing
    score (equal scores in input order); precision is replaced by its running
    maximum from the right (the monotone envelope) and summed over the steps
    of recall. Returns NaN when ``n_gt`` is 0; 0.0 when nothing is detected.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    tp = np.asarray(is_tp, dtype=bool).reshape(-1)
    if scores.shape != tp.shape:
        raise ValueError(f"{scores.shape[0]} scores but {tp.shape[0]} is_tp flags")
    if n_gt < 0 or tp.sum() > n_gt:
        raise ValueError(f"{int(tp.sum())} true positives cannot come from {n_gt} ground-truth objects")
    if n_gt == 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    tp = tp[np.argsort(-scores, kind="stable")]
    hits = np.cumsum(tp)
    recall = hits / n_gt
    precision = hits / np.arange(1, tp.size + 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))



# ----------------------------------------------------------------------------
# Comparing rows group by group (images, objects) without a loop over groups
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class _Pairs:
    """Every (query row, truth row) pair of the same group, ordered by group.

    query, truth: (M,) int64 row numbers; group: (M,) int64 their group.
    """

    query: np.ndarray
    truth: np.ndarray
    group: np.ndarray

    def __getitem__(self, keep: np.ndarray) -> "_Pairs":
        return _Pairs(self.query[keep], self.truth[keep], self.group[keep])


def _group_pairs(query_group: np.ndarray, truth_group: np.ndarray) -> _Pairs:
    """All same-group pairs; rows with a negative group take part in none."""
    q_rows = np.nonzero(query_group >= 0)[0]
    t_rows = np.nonzero(truth_group >= 0)[0]
    q_rows = q_rows[np.argsort(query_group[q_rows], kind="stable")]
    t_rows = t_rows[np.argsort(truth_group[t_rows], kind="stable")]
    q_ids, q_first, q_count = np.unique(query_group[q_rows], return_index=True, return_counts=True)
    t_ids, t_first, t_count = np.unique(truth_group[t_rows], return_index=True, return_counts=True)
    common, qi, ti = np.intersect1d(q_ids, t_ids, assume_unique=True, return_indices=True)
    per_group = q_count[qi] * t_count[ti]
    local = np.arange(per_group.sum()) - np.repeat(np.cumsum(per_group) - per_group, per_group)
    width = np.repeat(t_count[ti], per_group)
    query = q_rows[np.repeat(q_first[qi], per_group) + local // width]
    truth = t_rows[np.repeat(t_first[ti], per_group) + local % width]
    return _Pairs(query, truth, np.repeat(common, per_group))


def grouped_rectangle_metric(pred: np.ndarray, pred_group: np.ndarray, truth: np.ndarray, truth_group: np.ndarray,
                             iou_threshold: float = RECT_METRIC_IOU,
                             angle_threshold: float = RECT_METRIC_ANGLE) -> np.ndarray:
    """(P,) bool: each predicted grasp satisfies the rectangle metric against the truth of its group.

    pred: (P, 5) grasps, rows of NaN for "no grasp" (False); pred_group: (P,)
    int group of each (e.g. image or object number; negative: False).
    truth: (T, 5) grasps; truth_group: (T,) their groups. A prediction is right
    when some truth grasp of the same group has rotated IoU > ``iou_threshold``
    and an angle difference (modulo 180) < ``angle_threshold`` degrees, as in
    :func:`roigd.geometry.rectangle_metric`. The IoU is computed for the pairs
    that pass the angle test, pair by pair.
    """
    pred = np.asarray(pred, dtype=np.float64).reshape(-1, 5)
    truth = as_grasps(truth)
    pred_group = np.where(np.all(np.isfinite(pred), axis=1), np.asarray(pred_group, dtype=np.int64).reshape(-1), -1)
    pairs = _group_pairs(pred_group, np.asarray(truth_group, dtype=np.int64).reshape(-1))
    pairs = pairs[angle_difference(pred[pairs.query, 4], truth[pairs.truth, 4]) < angle_threshold]
    hit = paired_rotated_iou(pred[pairs.query], truth[pairs.truth]) > iou_threshold
    return np.bincount(pairs.query[hit], minlength=pred.shape[0]) > 0


def top1_correct(grasp: np.ndarray | None, truth: np.ndarray) -> bool:
    """Whether one predicted grasp (5,) satisfies the rectangle metric against truth (G, 5).

    ``grasp`` None (no prediction) or an empty ``truth`` gives False.
    """
    if grasp is None:
        return False
    truth = as_grasps(truth)
    return bool(grouped_rectangle_metric(as_grasps(grasp)[:1], np.zeros(1, dtype=np.int64),
                                         truth, np.zeros(truth.shape[0], dtype=np.int64))[0])


# ----------------------------------------------------------------------------
# Detections and ground truth of a data set
# ----------------------------------------------------------------------------

def _ints(values: np.ndarray | list | None, n: int) -> np.ndarray:
    return np.zeros(n, dtype=np.int64) if values is None else np.asarray(values, dtype=np.int64).reshape(-1)


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of a set of images as flat arrays.

    boxes: (N, 4) object boxes; labels: (N,) int64 class ids; image: (N,)
    int64 image number of each object (all 0 if left out: one image).
    grasps: (G, 5); grasp_owner: (G,) int64 object rows in 0..N-1.
    """

    boxes: np.ndarray
    labels: np.ndarray
    grasps: np.ndarray
    grasp_owner: np.ndarray
    image: np.ndarray | None = None

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "labels", np.asarray(self.labels, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "image", _ints(self.image, boxes.shape[0]))
        object.__setattr__(self, "grasps", as_grasps(self.grasps))
        owner = np.asarray(self.grasp_owner, dtype=np.int64).reshape(-1)
        object.__setattr__(self, "grasp_owner", owner)
        if not self.labels.shape[0] == self.image.shape[0] == boxes.shape[0]:
            raise ValueError("GroundTruth: boxes, labels and image differ in length")
        if owner.shape[0] != self.grasps.shape[0]:
            raise ValueError("GroundTruth: grasps and grasp_owner differ in length")
        if owner.size and (owner.min() < 0 or owner.max() >= boxes.shape[0]):
            raise ValueError("GroundTruth: grasp_owner names a row outside boxes")

    @property
    def has_grasps(self) -> np.ndarray:
        """(N,) bool: objects that own at least one ground-truth grasp."""
        return np.bincount(self.grasp_owner, minlength=self.boxes.shape[0]) > 0


@dataclass(frozen=True)
class Detections:
    """Detections of a set of images as flat arrays.

    boxes: (D, 4); labels: (D,) int64 class ids; scores: (D,); top_grasps:
    (D, 5) each detection's best grasp, a row of NaN where it has none;
    image: (D,) int64 image number (all 0 if left out: one image);
    top_grasp_scores: (D,) the top grasps' scores in [0, 1], 0 where a
    detection has none (all 1 if left out: ranking by pairs is then ranking
    by objects).
    """

    boxes: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    top_grasps: np.ndarray
    image: np.ndarray | None = None
    top_grasp_scores: np.ndarray | None = None

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "labels", np.asarray(self.labels, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "scores", np.asarray(self.scores, dtype=np.float64).reshape(-1))
        object.__setattr__(self, "top_grasps", np.asarray(self.top_grasps, dtype=np.float64).reshape(-1, 5))
        object.__setattr__(self, "image", _ints(self.image, boxes.shape[0]))
        grasp_scores = np.ones(boxes.shape[0]) if self.top_grasp_scores is None else self.top_grasp_scores
        object.__setattr__(self, "top_grasp_scores", np.asarray(grasp_scores, dtype=np.float64).reshape(-1))
        if not (self.labels.shape[0] == self.scores.shape[0] == self.top_grasps.shape[0]
                == self.image.shape[0] == self.top_grasp_scores.shape[0] == boxes.shape[0]):
            raise ValueError("Detections: boxes, labels, scores, top_grasps, top_grasp_scores and image "
                             "differ in length")

    def ranking_scores(self, rank: str) -> np.ndarray:
        """(D,) the scores mAP with grasp ranks by (:data:`RANKINGS`; ValueError for another)."""
        if rank not in RANKINGS:
            raise ValueError(f"rank must be one of {', '.join(RANKINGS)}, got {rank!r}")
        return self.scores if rank == "object" else self.scores * self.top_grasp_scores


@dataclass(frozen=True)
class DetectionMatch:
    """Result of matching detections (in input order) to ground-truth objects.

    gt_index: (D,) int64 the object row each detection overlaps most among
        the objects of its image and class, -1 where that IoU is not above the
        threshold (or there is no such object).
    first: (D,) bool, True for the highest-scored detection on its object
        (the true positive); False for duplicates and unmatched detections.
    """

    gt_index: np.ndarray
    first: np.ndarray


def match_detections(dets: Detections, truth: GroundTruth, iou_threshold: float = BOX_IOU_THRESHOLD,
                     scores: np.ndarray | None = None) -> DetectionMatch:
    """Greedy VOC matching of detections to objects of the same image and class (see module doc).

    scores: (D,) the order in which detections take their objects (default: ``dets.scores``).
    """
    pairs = _group_pairs(dets.image, truth.image)
    pairs = pairs[dets.labels[pairs.query] == truth.labels[pairs.truth]]
    iou = paired_box_iou(dets.boxes[pairs.query], truth.boxes[pairs.truth])
    by_detection = np.lexsort((pairs.truth, -iou, pairs.query))
    _, best = np.unique(pairs.query[by_detection], return_index=True)
    best = by_detection[best]
    best = best[iou[best] > iou_threshold]
    gt_index = np.full(dets.boxes.shape[0], -1, dtype=np.int64)
    gt_index[pairs.query[best]] = pairs.truth[best]
    return DetectionMatch(gt_index, first_on_object(gt_index, dets.scores if scores is None else scores))


def first_on_object(gt_index: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """(D,) bool: the highest-scored detection on each object (equal scores: the first in input order).

    gt_index: (D,) each detection's object (``DetectionMatch.gt_index``; -1: none); scores: (D,).
    """
    order = np.argsort(-scores, kind="stable")
    ranked = order[gt_index[order] >= 0]
    _, first_pos = np.unique(gt_index[ranked], return_index=True)
    first = np.zeros(gt_index.shape[0], dtype=bool)
    first[ranked[first_pos]] = True
    return first


@dataclass(frozen=True)
class Judgement:
    """Per-detection outcome (input order).

    object_tp: (D,) true positive for object mAP (every detection counts).
    grasp_tp: (D,) true positive for mAP with grasp.
    grasp_counted: (D,) False for detections on an object without grasps,
        which mAP with grasp ignores.
    grasp_first: (D,) the first detection on its object in mAP with grasp's
        order (``object_tp`` when that order is the object score's).
    grasp_scores: (D,) the scores mAP with grasp ranks by
        (:meth:`Detections.ranking_scores`).
    gt_index: (D,) int64 the ground-truth object row each detection matched
        best (-1: none; :class:`DetectionMatch`).
    """

    object_tp: np.ndarray
    grasp_tp: np.ndarray
    grasp_counted: np.ndarray
    grasp_first: np.ndarray
    grasp_scores: np.ndarray
    gt_index: np.ndarray


def judge_detections(dets: Detections, truth: GroundTruth, iou_threshold: float = BOX_IOU_THRESHOLD,
                     rank: str = "object") -> Judgement:
    """Match detections and judge each true positive's top-1 grasp against its object's grasps.

    rank: mAP with grasp's order (:data:`RANKINGS`, module doc).
    """
    grasp_scores = dets.ranking_scores(rank)
    match = match_detections(dets, truth, iou_threshold)
    # a detection's best-IoU object does not depend on the order; only who is first on it does
    grasp_first = match.first if rank == "object" else first_on_object(match.gt_index, grasp_scores)
    matched = match.gt_index >= 0
    no_grasp_object = np.zeros_like(matched)
    no_grasp_object[matched] = ~truth.has_grasps[match.gt_index[matched]]
    owner = np.where(grasp_first & ~no_grasp_object, match.gt_index, -1)
    grasp_ok = grouped_rectangle_metric(dets.top_grasps, owner, truth.grasps, truth.grasp_owner)
    return Judgement(object_tp=match.first, grasp_tp=grasp_first & grasp_ok, grasp_counted=~no_grasp_object,
                     grasp_first=grasp_first, grasp_scores=grasp_scores, gt_index=match.gt_index)


@dataclass(frozen=True)
class DetectionEvaluation:
    """Per-class AP and their means.

    ap, ap_grasp: (C,) object AP and AP with grasp, NaN for a class without
    (graspable) ground truth. n_gt: (C,) objects per class; n_gt_grasp: (C,)
    objects with at least one grasp. map_object, map_grasp: means over the
    classes with n_gt > 0 (n_gt_grasp > 0); NaN if there is none.
    found_grasp_accuracy: of the objects with grasps that a detection found
    (its first detection in mAP with grasp's order), the share whose top-1 grasp is right: the grasps'
    part of mAP with grasp, apart from the detector's; NaN if none was found.
    n_found: the number of such objects; n_found_class, n_found_right: (C,)
    the same per class, and how many of them have a right top-1 grasp.
    """

    ap: np.ndarray
    ap_grasp: np.ndarray
    n_gt: np.ndarray
    n_gt_grasp: np.ndarray
    map_object: float
    map_grasp: float
    found_grasp_accuracy: float = float("nan")
    n_found: int = 0
    n_found_class: np.ndarray | None = None
    n_found_right: np.ndarray | None = None


def _nanmean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def _check_labels(labels: np.ndarray, n_classes: int) -> np.ndarray:
    if labels.size and (labels.min() < 0 or labels.max() >= n_classes):
        raise ValueError(f"labels must be class ids in 0..{n_classes - 1}, got {labels.min()}..{labels.max()}")
    return labels


def evaluate_detections(dets: Detections, truth: GroundTruth, n_classes: int,
                        iou_threshold: float = BOX_IOU_THRESHOLD, rank: str = "object") -> DetectionEvaluation:
    """Object mAP and mAP with grasp of ``dets`` against ``truth`` (see module doc).

    ``truth`` must hold every image scored (all ground truth counts); images
    without detections simply have no rows in ``dets``. rank: mAP with
    grasp's order (:data:`RANKINGS`).
    """
    _check_labels(dets.labels, n_classes)
    _check_labels(truth.labels, n_classes)
    return summarize_judgement(dets, truth, judge_detections(dets, truth, iou_threshold, rank), n_classes)


def summarize_judgement(dets: Detections, truth: GroundTruth, judged: Judgement, n_classes: int,
                        image_counts: np.ndarray | None = None) -> DetectionEvaluation:
    """Per-class AP and their means from judged detections.

    image_counts: (I,) int >= 0, image i counted that many times (its
    detections and objects repeated; a bootstrap resample); None: once each.
    Judging never looks beyond an image, so this equals judging the repeated images.
    """
    det_w = None if image_counts is None else np.asarray(image_counts, dtype=np.int64)[dets.image]
    gt_w = None if image_counts is None else np.asarray(image_counts, dtype=np.int64)[truth.image]
    labels = dets.labels

    def counted(rows: np.ndarray) -> np.ndarray:
        return rows if det_w is None else np.repeat(rows, det_w[rows])

    n_gt = np.bincount(truth.labels, weights=gt_w, minlength=n_classes).astype(np.int64)
    n_gt_grasp = np.bincount(truth.labels[truth.has_grasps], minlength=n_classes,
                             weights=None if gt_w is None else gt_w[truth.has_grasps]).astype(np.int64)
    ap = np.full(n_classes, np.nan)
    ap_grasp = np.full(n_classes, np.nan)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_classes + 1))
    for c in range(n_classes):
        idx = order[bounds[c]:bounds[c + 1]]
        rows = counted(idx)
        ap[c] = average_precision(dets.scores[rows], judged.object_tp[rows], int(n_gt[c]))
        kept = counted(idx[judged.grasp_counted[idx]])
        ap_grasp[c] = average_precision(judged.grasp_scores[kept], judged.grasp_tp[kept], int(n_gt_grasp[c]))
    found = counted(np.nonzero(judged.grasp_first & judged.grasp_counted)[0])
    n_found = int(found.size)
    right = judged.grasp_tp[found].astype(np.float64)
    return DetectionEvaluation(ap=ap, ap_grasp=ap_grasp, n_gt=n_gt, n_gt_grasp=n_gt_grasp,
                               map_object=_nanmean(ap), map_grasp=_nanmean(ap_grasp),
                               found_grasp_accuracy=float(right.mean()) if n_found else float("nan"),
                               n_found=n_found,
                               n_found_class=np.bincount(labels[found], minlength=n_classes).astype(np.int64),
                               n_found_right=np.bincount(labels[found], weights=right,
                                                         minlength=n_classes).astype(np.int64))
