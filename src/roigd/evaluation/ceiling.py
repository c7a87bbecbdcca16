"""How high can a top-1 grasp score against labels that are a random sample of an object's grasps?

The rectangle metric calls a grasp right only near a label. When the labels
are a random sample of the grasps an object has (``roigd synth`` keeps at most
14 of 100 candidates), a perfectly good grasp is judged wrong whenever the
sample missed its place, so even a perfect grasp detector scores below 100%.
This measures that ceiling with a pool of known-good grasps (e.g. the dense
labels of ``roigd synth-relabel``, 98.8% of which lift their object in
simulation) and L labellings of the same images (``synth-relabel --draw N``):

- ``random_valid``: a detector whose top-1 grasp is any good grasp, chosen
  without regard to where the labeller puts labels: for each image, the share
  of the pool's grasps that the rectangle metric accepts, averaged;
- ``best_valid``: a detector that knows the labeller's habits as well as the
  other L - 1 labellings show them: for each labelling, each image's pool grasp
  accepted by the most of the *other* labellings, judged on this one (left out,
  so the choice never sees the labels it is judged by).

Both per labelling, over the images that labelling judges (those with at least
one label; an image whose pool is empty counts as wrong), as ``grasp_accuracy``
of ``roigd score`` judges a predictions file: the top-1 grasp against all the
image's labels.

In scenes of several objects the same question bounds mAP with grasp
(:func:`map_grasp_ceiling`): a detector that finds every object exactly (its
labelled box and class) and gives each one a random good grasp of its own
(from the pool's grasps of that object), scored as ``roigd score`` scores a
predictions file. Its detection scores are either uninformed (random: the
detector cannot tell which of its grasps the labels accept, and then AP with
grasp is about the square of the accepted share, since the rejected grasps stay
in the ranking as false positives) or an oracle's (the accepted grasps first:
AP with grasp is then the accepted share itself). :func:`with_good_grasps` splits a
real detector's loss the same way: its own detections and scores, each found
object's grasps replaced by a random good grasp of that object.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.errors import DataError, UsageError
from roigd.evaluation.metrics import grouped_rectangle_metric
from roigd.evaluation.predictions import Detection, ImagePredictions
from roigd.evaluation.scoring import read_annotations, score
from roigd.geometry import box_iou
from roigd.records import Annotation


@dataclass(frozen=True)
class LabellingCeiling:
    """Top-1 accuracy of a good-grasp detector against one labelling (fractions in [0, 1]).

    images: images this labelling judges; random_valid, best_valid: see the module doc
    (``best_valid`` is NaN with a single labelling: there are no others to learn from).
    """

    images: int
    random_valid: float
    best_valid: float

    def to_dict(self) -> dict:
        return {"images": self.images, "random_valid": self.random_valid, "best_valid": self.best_valid}


def _accepted(pool: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(P,) bool: which pool grasps (P, 5) the rectangle metric accepts against ``labels`` (G, 5)."""
    if not len(pool) or not len(labels):
        return np.zeros(len(pool), dtype=bool)
    return grouped_rectangle_metric(pool, np.zeros(len(pool), np.int64), labels, np.zeros(len(labels), np.int64))


def label_ceiling(pool: GraspDataset, labellings: Sequence[GraspDataset],
                  image_ids: Sequence[str]) -> list[LabellingCeiling]:
    """One :class:`LabellingCeiling` per labelling, for ``image_ids`` (in every data set).

    pool: data set whose grasps are the good grasps (all objects' grasps of an image).
    labellings: the same images labelled L >= 1 times. UsageError for no labelling.
    """
    if not labellings:
        raise UsageError("label_ceiling needs at least one labelling")
    n = len(labellings)
    random_valid: list[list[float]] = [[] for _ in range(n)]
    best_valid: list[list[float]] = [[] for _ in range(n)]
    for image_id in image_ids:
        candidates = pool.load_annotation(image_id).grasps
        labels = [d.load_annotation(image_id).grasps for d in labellings]
        accepted = np.stack([_accepted(candidates, g) for g in labels]).reshape(n, len(candidates))
        for k in range(n):
            if not len(labels[k]):
                continue  # not judged in this labelling
            if not len(candidates):
                random_valid[k].append(0.0)
                best_valid[k].append(0.0)
                continue
            random_valid[k].append(float(accepted[k].mean()))
            if n > 1:
                others = np.delete(accepted, k, axis=0).mean(axis=0)
                best_valid[k].append(float(accepted[k, int(np.argmax(others))]))
    return [LabellingCeiling(images=len(random_valid[k]),
                             random_valid=float(np.mean(random_valid[k])) if random_valid[k] else float("nan"),
                             best_valid=float(np.mean(best_valid[k])) if best_valid[k] else float("nan"))
            for k in range(n)]


@dataclass(frozen=True)
class MapCeiling:
    """mAP with grasp (fractions in [0, 1]) of a perfect detector with random good grasps, one labelling.

    images: images scored; objects: objects with labels (those mAP with grasp counts);
    accepted: share of those objects whose drawn good grasp the labels accept (the
    detector's ``found_grasp_accuracy``); random_ranked: mAP with grasp with random
    detection scores; oracle_ranked: the same grasps, accepted ones ranked first.
    Each a mean over ``draws`` random draws of the grasps (and the scores).
    """

    images: int
    objects: int
    draws: int
    accepted: float
    random_ranked: float
    oracle_ranked: float

    def to_dict(self) -> dict:
        return {"images": self.images, "objects": self.objects, "draws": self.draws, "accepted": self.accepted,
                "random_ranked": self.random_ranked, "oracle_ranked": self.oracle_ranked}


def _same_objects(pool: Annotation, labels: Annotation, where: str | Path) -> None:
    """DataError (naming ``where``, the pool) unless its image holds the labelling's objects, in order."""
    if pool.class_names != labels.class_names:
        raise DataError(where, f"image {labels.image_id}: the pool's objects {pool.class_names} are not "
                               f"the labelling's {labels.class_names}; both must label the same scenes")


def _check_draws(draws: int, caller: str) -> None:
    """UsageError naming ``caller`` unless ``draws`` >= 1."""
    if draws < 1:
        raise UsageError(f"{caller} needs draws >= 1, got {draws}")


def _paired_annotations(pool: GraspDataset, labelling: GraspDataset,
                        image_ids: Sequence[str]) -> tuple[list[str], list[Annotation], list[Annotation]]:
    """The ids, the pool's and the labelling's annotations of ``image_ids``, checked to hold the same objects."""
    ids = list(image_ids)
    annotations = read_annotations(labelling, ids)
    pools = read_annotations(pool, ids)
    for p, a in zip(pools, annotations):
        _same_objects(p, a, pool.root)
    return ids, pools, annotations


def _perfect_detections(pool: Annotation, labels: Annotation, rng: np.random.Generator,
                        oracle: bool) -> ImagePredictions:
    """Every object of ``labels`` found at its box, with a random good grasp of its own from ``pool``."""
    dets = []
    for k, (obj, box) in enumerate(zip(labels.objects, labels.boxes)):
        own = pool.grasps[pool.grasp_owner == k]
        grasp = own[rng.integers(len(own))][None] if len(own) else np.zeros((0, 5))
        rank = float(rng.random())
        if oracle:
            rank += float(_accepted(grasp, labels.grasps[labels.grasp_owner == k]).any())
        dets.append(Detection(label=obj.name, score=rank, box=box, grasps=grasp,
                              grasp_scores=np.ones(len(grasp))))
    return ImagePredictions(labels.image_id, dets)


def _good_grasps_on(pred: ImagePredictions, pool: Annotation, labels: Annotation,
                    rng: np.random.Generator) -> ImagePredictions:
    """``pred`` with each detection on an object (same class, box IoU > 0.5, the best; the first of equals,
    as mAP's matching takes it) given one random good grasp of that object from ``pool`` instead of its own."""
    names = np.array(labels.class_names)
    dets = []
    for d in pred.detections:
        grasps, grasp_scores = d.grasps, d.grasp_scores
        if d.box is not None and len(names):
            iou = np.where(names == d.label, box_iou(d.box[None], labels.boxes)[0], 0.0)
            k = int(np.argmax(iou))
            own = pool.grasps[pool.grasp_owner == k]
            if iou[k] > 0.5 and len(own):
                grasps, grasp_scores = own[rng.integers(len(own))][None], np.ones(1)
        dets.append(Detection(label=d.label, score=d.score, box=d.box, grasps=grasps, grasp_scores=grasp_scores))
    return ImagePredictions(pred.image_id, dets)


def with_good_grasps(predictions: Mapping[str, ImagePredictions], pool: GraspDataset, labelling: GraspDataset,
                     image_ids: Sequence[str], draws: int = 5, seed: int = 0) -> float:
    """mAP with grasp of ``predictions`` on ``labelling`` when every detection that finds an object has a
    random good grasp of that object (from ``pool``, the same scenes) instead of its own; mean over ``draws``.

    The gap to the predictions' own mAP with grasp is what their grasps cost, the gap to
    :attr:`MapCeiling.random_ranked` what their detections cost. Deterministic given ``seed``.
    """
    _check_draws(draws, "with_good_grasps")
    ids, pools, annotations = _paired_annotations(pool, labelling, image_ids)
    maps = []
    for draw in range(draws):
        rng = np.random.default_rng([seed, draw])
        swapped = {a.image_id: _good_grasps_on(predictions[a.image_id], p, a, rng)
                   for p, a in zip(pools, annotations) if a.image_id in predictions}
        maps.append(float(score(labelling, swapped, ids).map_grasp))
    return float(np.mean(maps))


def map_grasp_ceiling(pool: GraspDataset, labelling: GraspDataset, image_ids: Sequence[str],
                      draws: int = 5, seed: int = 0) -> MapCeiling:
    """The :class:`MapCeiling` of ``labelling`` on ``image_ids`` (module doc), ``draws`` >= 1 draws.

    pool: the same scenes with grasps known to be good (e.g. dense labels). Deterministic given
    ``seed``. DataError where an image's objects differ between the two; UsageError for draws < 1.
    """
    _check_draws(draws, "map_grasp_ceiling")
    ids, pools, annotations = _paired_annotations(pool, labelling, image_ids)
    runs: dict[str, list[float]] = {"accepted": [], "random_ranked": [], "oracle_ranked": []}
    for draw in range(draws):
        for oracle, key in ((False, "random_ranked"), (True, "oracle_ranked")):
            rng = np.random.default_rng([seed, draw])  # the same grasps for both rankings
            preds = {a.image_id: _perfect_detections(p, a, rng, oracle) for p, a in zip(pools, annotations)}
            result = score(labelling, preds, ids)
            runs[key].append(float(result.map_grasp))
        runs["accepted"].append(float(result.found_grasp_accuracy))
    objects = sum(len(np.unique(a.grasp_owner)) for a in annotations)
    return MapCeiling(images=len(ids), objects=objects, draws=draws,
                      **{key: float(np.mean(values)) for key, values in runs.items()})


@dataclass(frozen=True)
class ClassCeiling:
    """What a random good grasp of its own scores on one class's objects against their labels.

    objects: objects of the class with at least one label (those ``found_grasp_accuracy``
    counts); labels, pool: their labels and their pool's good grasps per object, means;
    accepted: the share of an object's good grasps that its own labels accept (0 for an
    object without a good grasp), mean over the objects, in [0, 1]: where a detector's
    ``per_class`` ``found_grasp_accuracy`` stands well below it the model loses, where both
    are low the labels do.
    """

    objects: int
    labels: float
    pool: float
    accepted: float

    def to_dict(self) -> dict:
        return {"objects": self.objects, "labels": self.labels, "pool": self.pool, "accepted": self.accepted}


def class_ceiling(pool: GraspDataset, labelling: GraspDataset,
                  image_ids: Sequence[str]) -> dict[str, ClassCeiling]:
    """Class name -> :class:`ClassCeiling` over ``image_ids`` (sorted by name; only classes with labels).

    pool: the same scenes with grasps known to be good (e.g. dense labels). Each object is
    judged by its own labels only (the rectangle metric against the grasps it owns), as
    ``roigd score`` judges a found object. DataError where an image's objects differ.
    """
    _, pools, annotations = _paired_annotations(pool, labelling, image_ids)
    counts: dict[str, list[tuple[int, int, float]]] = {}
    for p, a in zip(pools, annotations):
        for k, obj in enumerate(a.objects):
            labels = a.grasps[a.grasp_owner == k]
            if not len(labels):
                continue
            good = p.grasps[p.grasp_owner == k]
            share = float(_accepted(good, labels).mean()) if len(good) else 0.0
            counts.setdefault(obj.name, []).append((len(labels), len(good), share))
    return {name: ClassCeiling(objects=len(rows), labels=float(np.mean([r[0] for r in rows])),
                               pool=float(np.mean([r[1] for r in rows])),
                               accepted=float(np.mean([r[2] for r in rows])))
            for name, rows in sorted(counts.items())}
