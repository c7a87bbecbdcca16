"""Score a predictions file against a data set's ground truth.

Two kinds of result (:meth:`ScoreResult.to_dict` holds exactly the keys that apply):

- Grasps only, when no prediction carries a label or box (single-object data
  sets such as Cornell and Jacquard, or a class-agnostic grasp detector such
  as FCGN on any data set): ``grasp_accuracy``, ``per_image``, ``images``.
- Otherwise (predictions with labels and boxes): ``grasp_accuracy``,
  ``map_grasp``, ``map_object``, ``map_grasp_rank`` (how mAP with grasp
  ranked the detections: ``object``, the paper's, or ``pair``, by object score
  x top-1 grasp score; :mod:`roigd.evaluation.metrics`),
  ``found_grasp_accuracy`` (of the objects with
  grasps that were found, the share whose top-1 grasp is right: the grasps'
  part of mAP with grasp), ``per_class``, ``per_image``, ``images``, and on
  data sets with instance masks ``affiliation`` (on whose pixels the found
  objects' grasps lie: :mod:`roigd.evaluation.affiliation`).
  Every detection then needs a label and a box.

``grasp_accuracy`` is always the rectangle-metric accuracy of the top-1 grasp:
the first grasp of the image's highest-scoring detection, judged against all
ground-truth grasps of the image (in a multi-object scene: "is the scene's best
grasp a good grasp of some object"). An image without predictions counts as
wrong. Images without any ground-truth grasp cannot be judged: they are left
out of ``grasp_accuracy`` and ``per_image`` (``images`` still counts them).
mAP follows :mod:`roigd.evaluation.metrics`; images without predictions leave
all their objects unmatched. ``per_class`` lists the classes with ground truth
(the ones averaged); ``ap_grasp`` is NaN (null in JSON) for a class none of
whose objects has a grasp; ``found`` and ``found_grasp_accuracy`` are the
class's part of ``found_grasp_accuracy`` (NaN when none was found).

Predictions for images of the data set outside ``split_ids`` are ignored; an
image id the data set does not have at all is a DataError.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from roigd.data.base import GraspDataset
from roigd.errors import DataError, UsageError
from roigd.evaluation.affiliation import Affiliation, image_tallies, summarize_tallies
from roigd.evaluation.bootstrap import JudgedImages
from roigd.evaluation.metrics import (
    RANKINGS,
    Detections,
    GroundTruth,
    accuracy,
    evaluate_detections,
    grouped_rectangle_metric,
    judge_detections,
    match_detections,
)
from roigd.evaluation.predictions import Detection, ImagePredictions
from roigd.records import Annotation


@dataclass(frozen=True)
class ClassScore:
    """AP of one class; ``n_gt`` objects, ``n_gt_grasp`` of them with grasps; ``found`` of those found
    (as ``found_grasp_accuracy`` counts them), ``found_right`` of those with a right top-1 grasp."""

    ap: float
    ap_grasp: float
    n_gt: int
    n_gt_grasp: int
    found: int = 0
    found_right: int = 0

    @property
    def found_grasp_accuracy(self) -> float:
        """The class's share of found objects with a right top-1 grasp; NaN if none was found."""
        return self.found_right / self.found if self.found else float("nan")


@dataclass(frozen=True)
class ScoreResult:
    """Scores of one predictions file (see the module doc for which fields apply).

    grasp_accuracy: fraction of judged images whose top-1 grasp is right.
    per_image: image id -> top-1 grasp right (images with ground-truth grasps).
    images: number of images scored.
    map_grasp, map_object: mAP with grasp and object mAP, None for
        single-object scoring (NaN when no class has ground truth).
    per_class: class name -> ClassScore, None for single-object scoring.
    found_grasp_accuracy, found: see the module doc; None for single-object
        scoring (NaN when no object with grasps was found).
    affiliation: where the found objects' top-1 grasps lie, by the instance
        masks (:mod:`roigd.evaluation.affiliation`); None without masks and
        for single-object scoring.
    rank: how mAP with grasp, ``found_grasp_accuracy`` and ``affiliation``
        ranked the detections (:data:`roigd.evaluation.metrics.RANKINGS`).
    """

    grasp_accuracy: float
    per_image: dict[str, bool]
    images: int
    map_grasp: float | None = None
    map_object: float | None = None
    per_class: dict[str, ClassScore] | None = None
    found_grasp_accuracy: float | None = None
    found: int | None = None
    affiliation: Affiliation | None = None
    rank: str = "object"

    @property
    def multi_object(self) -> bool:
        return self.per_class is not None

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` object: keys of issue 2 item 6 that apply, in a fixed order."""
        out: dict[str, Any] = {"grasp_accuracy": self.grasp_accuracy}
        if self.per_class is not None:
            out["map_grasp"] = self.map_grasp
            out["map_object"] = self.map_object
            out["map_grasp_rank"] = self.rank
            out["found_grasp_accuracy"] = self.found_grasp_accuracy
            out["per_class"] = {name: {"ap": c.ap, "ap_grasp": c.ap_grasp, "found": c.found,
                                       "found_grasp_accuracy": c.found_grasp_accuracy}
                                for name, c in self.per_class.items()}
            if self.affiliation is not None:
                out["affiliation"] = self.affiliation.to_dict()
        out["per_image"] = dict(self.per_image)
        out["images"] = self.images
        return out


def check_ranking(rank: str) -> None:
    """UsageError unless ``rank`` is one of :data:`roigd.evaluation.metrics.RANKINGS`."""
    if rank not in RANKINGS:
        raise UsageError(f"ranking must be one of {', '.join(RANKINGS)}, got {rank!r}")


def has_label_or_box(predictions: Mapping[str, ImagePredictions]) -> bool:
    """True when some detection carries a label or a box: objects are then scored (module doc)."""
    return any(d.label is not None or d.box is not None for p in predictions.values() for d in p.detections)


def check_prediction_ids(dataset: GraspDataset, predictions: Mapping[str, ImagePredictions],
                         source: str | Path | None) -> None:
    """DataError naming ``source`` (the predictions file) for a predicted image ``dataset`` lacks."""
    for image_id in predictions:
        try:
            dataset.position(image_id)
        except DataError:
            raise DataError(source, f"image {image_id!r} is not in the {dataset.format_name or 'given'} "
                                    f"data set at {dataset.root}") from None


def _top_grasp(pred: ImagePredictions | None) -> np.ndarray:
    """(5,) the image's top-1 grasp, NaN when it has none."""
    grasp = pred.top_grasp if pred is not None else None
    return np.full(5, np.nan) if grasp is None else grasp


def _ground_truth(annotations: Sequence[Annotation], class_ids: Mapping[str, int]) -> GroundTruth:
    """All objects and grasps as flat arrays; grasp owners become object rows."""
    n_objects = np.array([len(ann.objects) for ann in annotations], dtype=np.int64)
    first_row = np.concatenate([[0], np.cumsum(n_objects)[:-1]]) if annotations else np.zeros(0, np.int64)
    boxes = [ann.boxes for ann in annotations]
    grasps = [ann.grasps for ann in annotations]
    owners = [ann.grasp_owner + row for ann, row in zip(annotations, first_row.tolist())]
    return GroundTruth(
        boxes=np.concatenate(boxes) if boxes else np.zeros((0, 4)),
        labels=[class_ids[name] for ann in annotations for name in ann.class_names],
        image=np.repeat(np.arange(len(annotations)), n_objects),
        grasps=np.concatenate(grasps) if grasps else np.zeros((0, 5)),
        grasp_owner=np.concatenate(owners) if owners else np.zeros(0, np.int64))


def _detection_rows(ids: Sequence[str], predictions: Mapping[str, ImagePredictions]) -> list[tuple[int, Detection]]:
    """(image number in ``ids``, detection) of every detection, in the row order of :func:`_detections`."""
    return [(number, det) for number, image_id in enumerate(ids)
            for det in (predictions[image_id].detections if image_id in predictions else ())]


def _detections(ids: Sequence[str], predictions: Mapping[str, ImagePredictions], class_ids: Mapping[str, int],
                source: str | Path | None) -> Detections:
    """All detections of the scored images as flat arrays; DataError if one lacks a label or box."""
    rows = _detection_rows(ids, predictions)
    for number, det in rows:
        if det.label is None or det.box is None:
            missing = "label" if det.label is None else "box"
            k = predictions[ids[number]].detections.index(det)
            raise DataError(source, f"image {ids[number]!r}, detection {k}: has no {missing}; scoring objects "
                                    "(when any prediction has a label or box) needs both")
    nan_grasp = np.full(5, np.nan)
    return Detections(
        boxes=np.array([d.box for _, d in rows]).reshape(-1, 4),
        labels=[class_ids[d.label] for _, d in rows],
        scores=[d.score for _, d in rows],
        top_grasps=np.array([nan_grasp if d.top_grasp is None else d.top_grasp for _, d in rows]).reshape(-1, 5),
        image=[number for number, _ in rows],
        top_grasp_scores=[float(d.grasp_scores[0]) if d.grasp_scores.shape[0] else 0.0 for _, d in rows])


def _class_ids(annotations: Sequence[Annotation], predictions: Mapping[str, ImagePredictions]) -> dict[str, int]:
    """Class ids: classes with ground truth first (sorted), then predicted-only labels."""
    truth = sorted({name for ann in annotations for name in ann.class_names})
    extra = sorted({d.label for p in predictions.values() for d in p.detections
                    if d.label is not None} - set(truth))
    return {name: i for i, name in enumerate(truth + extra)}


def _top1(annotations: Sequence[Annotation], ids: Sequence[str],
          predictions: Mapping[str, ImagePredictions]) -> dict[str, bool]:
    """Image id -> top-1 grasp right, for the images with ground-truth grasps."""
    judged = [i for i, ann in enumerate(annotations) if ann.grasps.shape[0]]
    top = np.array([_top_grasp(predictions.get(ids[i])) for i in judged]).reshape(-1, 5)
    truth = [annotations[i].grasps for i in judged]
    truth_image = np.repeat(np.arange(len(judged)), [t.shape[0] for t in truth])
    ok = grouped_rectangle_metric(top, np.arange(len(judged)),
                                  np.concatenate(truth) if truth else np.zeros((0, 5)), truth_image)
    return {ids[i]: bool(v) for i, v in zip(judged, ok)}


def _objects(annotations: Sequence[Annotation], ids: Sequence[str], predictions: Mapping[str, ImagePredictions],
             source: str | Path | None) -> tuple[Detections, GroundTruth, dict[str, int]]:
    """The images' detections and ground truth as arrays, and the class ids they use."""
    class_ids = _class_ids(annotations, predictions)
    return _detections(ids, predictions, class_ids, source), _ground_truth(annotations, class_ids), class_ids


def _object_scores(annotations: Sequence[Annotation], ids: Sequence[str],
                   predictions: Mapping[str, ImagePredictions],
                   source: str | Path | None, rank: str) -> dict[str, Any]:
    """The multi-object fields of ScoreResult."""
    dets, truth, class_ids = _objects(annotations, ids, predictions, source)
    result = evaluate_detections(dets, truth, n_classes=len(class_ids), rank=rank)
    per_class = {name: ClassScore(ap=float(result.ap[c]), ap_grasp=float(result.ap_grasp[c]),
                                  n_gt=int(result.n_gt[c]), n_gt_grasp=int(result.n_gt_grasp[c]),
                                  found=int(result.n_found_class[c]), found_right=int(result.n_found_right[c]))
                 for name, c in sorted(class_ids.items()) if result.n_gt[c] > 0}
    return {"map_grasp": result.map_grasp, "map_object": result.map_object, "per_class": per_class,
            "found_grasp_accuracy": result.found_grasp_accuracy, "found": result.n_found}


@dataclass(frozen=True)
class FoundObject:
    """A ground-truth object with grasps and the detection that found it (its first true positive).

    grasps: (G, 5) the object's own ground-truth grasps.
    position: the object's position in its annotation's ``objects``.
    """

    image_id: str
    detection: Detection
    grasps: np.ndarray
    position: int


def found_objects(annotations: Sequence[Annotation], ids: Sequence[str],
                  predictions: Mapping[str, ImagePredictions], rank: str = "object") -> list[FoundObject]:
    """The found objects of the images ``ids`` (annotations in the same order), matched as mAP with
    grasp matches with ranking ``rank`` (each object's first detection in that order).

    Needs labels and boxes on every detection (DataError otherwise).
    """
    class_ids = _class_ids(annotations, predictions)
    truth = _ground_truth(annotations, class_ids)
    dets = _detections(ids, predictions, class_ids, None)
    match = match_detections(dets, truth, scores=dets.ranking_scores(rank))
    rows = _detection_rows(ids, predictions)
    first_row = np.searchsorted(truth.image, np.arange(len(ids)))
    by_owner = np.argsort(truth.grasp_owner, kind="stable")  # each object's grasps in file order
    bounds = np.searchsorted(truth.grasp_owner[by_owner], np.arange(truth.boxes.shape[0] + 1))
    found = []
    for i in np.flatnonzero(match.first):
        gt = match.gt_index[i]
        own = truth.grasps[by_owner[bounds[gt]:bounds[gt + 1]]]
        if own.shape[0]:
            number, det = rows[i]
            found.append(FoundObject(image_id=ids[number], detection=det, grasps=own,
                                     position=int(match.gt_index[i] - first_row[number])))
    return found


def _affiliation_tallies(dataset: GraspDataset, annotations: Sequence[Annotation], ids: Sequence[str],
                         predictions: Mapping[str, ImagePredictions], rank: str) -> np.ndarray | None:
    """Per-image affiliation tallies (:func:`roigd.evaluation.affiliation.image_tallies`) on a data
    set with instance masks; None (and no work) without them."""
    if not ids or not dataset.has_masks():
        return None
    return image_tallies(dataset, annotations, ids, found_objects(annotations, ids, predictions, rank))


def read_annotations(dataset: GraspDataset, ids: Sequence[str], progress: bool = False) -> list[Annotation]:
    """The annotations of images ``ids`` of ``dataset``, in that order (DataError for an id it does not
    hold); progress: a tqdm bar on stderr (shown only on a terminal)."""
    positions = [dataset.position(image_id) for image_id in ids]
    bar = tqdm(positions, desc="reading annotations", unit="img", file=sys.stderr,
               disable=None if progress else True)
    return [dataset.annotation(pos) for pos in bar]


def _scored_images(dataset: GraspDataset, predictions: Mapping[str, ImagePredictions],
                   split_ids: Sequence[str] | None, source: str | Path | None,
                   progress: bool, annotations: Sequence[Annotation] | None = None
                   ) -> tuple[list[str], list[Annotation]]:
    """The ids to score and their annotations (``annotations`` when the caller has read them with
    :func:`read_annotations`), after the checks of :func:`score`."""
    check_prediction_ids(dataset, predictions, source)
    ids = list(dataset.ids if split_ids is None else split_ids)
    repeated = [image_id for image_id, n in Counter(ids).items() if n > 1]
    if repeated:
        raise DataError(dataset.root, f"image {repeated[0]!r} is listed twice in the images to score")
    if annotations is None:
        return ids, read_annotations(dataset, ids, progress)
    if len(annotations) != len(ids):
        raise ValueError(f"{len(annotations)} annotations given for {len(ids)} images to score")
    return ids, list(annotations)


def score(dataset: GraspDataset, predictions: Mapping[str, ImagePredictions],
          split_ids: Sequence[str] | None = None, *, source: str | Path | None = None,
          progress: bool = False, rank: str = "object") -> ScoreResult:
    """Score ``predictions`` (image id -> ImagePredictions) on ``dataset``.

    split_ids: the images to score (default: all of ``dataset.ids``).
    rank: how mAP with grasp ranks detections (:data:`roigd.evaluation.metrics.RANKINGS`).
    source: the predictions file, named in errors. progress: a tqdm bar on
    stderr (shown only on a terminal). Reads annotations, and the instance
    masks of images with found objects when the data set has masks (for
    ``affiliation``); no images.
    Raises DataError for a predicted image id the data set does not hold,
    and for detections without label or box when objects are scored.
    """
    check_ranking(rank)
    ids, annotations = _scored_images(dataset, predictions, split_ids, source, progress)
    per_image = _top1(annotations, ids, predictions)
    grasp_accuracy = accuracy(per_image.values())
    if not has_label_or_box(predictions):
        return ScoreResult(grasp_accuracy=grasp_accuracy, per_image=per_image, images=len(ids))
    tallies = _affiliation_tallies(dataset, annotations, ids, predictions, rank)
    return ScoreResult(grasp_accuracy=grasp_accuracy, per_image=per_image, images=len(ids), rank=rank,
                       **_object_scores(annotations, ids, predictions, source, rank),
                       affiliation=None if tallies is None else summarize_tallies(tallies))


def judge(dataset: GraspDataset, predictions: Mapping[str, ImagePredictions],
          split_ids: Sequence[str] | None = None, *, source: str | Path | None = None,
          progress: bool = False, annotations: Sequence[Annotation] | None = None,
          rank: str = "object") -> JudgedImages:
    """Every detection and every image's top-1 grasp of ``predictions`` judged once, for
    :func:`roigd.evaluation.bootstrap.paired_bootstrap` (same checks and rules as :func:`score`;
    rank: mAP with grasp's order, as there).

    annotations: the scored images' annotations in order, when the caller has read them (one
    :func:`read_annotations` for several predictions files judged on one data set); None: read here.
    """
    check_ranking(rank)
    ids, annotations = _scored_images(dataset, predictions, split_ids, source, progress, annotations)
    per_image = _top1(annotations, ids, predictions)
    top1 = np.array([float(per_image[i]) if i in per_image else np.nan for i in ids])
    if not has_label_or_box(predictions):
        return JudgedImages(top1)
    dets, truth, class_ids = _objects(annotations, ids, predictions, source)
    tallies = _affiliation_tallies(dataset, annotations, ids, predictions, rank)
    return JudgedImages(top1, (dets, truth, judge_detections(dets, truth, rank=rank), len(class_ids)), tallies)
