"""Paired bootstrap over images: how sure is a difference between two predictions files?

A test set of a few hundred scenes is one draw of scenes; another draw moves
mAP with grasp by several points (docs/experiments.md). Resampling the images
with replacement, and scoring both files on the *same* resample, gives the
spread of the difference that comes from the choice of scenes alone.

Each detection is judged once (:func:`roigd.evaluation.scoring.judge`:
matching and the rectangle metric never look beyond an image), so a resample
only repeats rows (:func:`roigd.evaluation.metrics.summarize_judgement` with
image counts): an image drawn m times contributes m copies of its
detections and of its ground truth. With every image drawn once the numbers
are exactly those of ``roigd score``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from roigd.evaluation.affiliation import summarize_tallies
from roigd.evaluation.metrics import Detections, GroundTruth, Judgement, summarize_judgement

METRICS = ("map_grasp", "map_object", "found_grasp_accuracy", "grasp_accuracy")
"""The numbers compared, named as in ``roigd score --json``."""
AFFILIATION_METRICS = ("covered_grasp_accuracy", "free_grasp_accuracy")
"""Compared too when both files were judged on a data set with instance masks: the found objects'
grasp accuracy where another object covers the box centre, and on the rest
(``affiliation.covered_accuracy`` / ``free_accuracy`` in ``roigd score --json``)."""


@dataclass(frozen=True)
class JudgedImages:
    """The judged outcome of one predictions file on I images.

    top1: (I,) float, 1.0 / 0.0 for the top-1 grasp right / wrong, NaN for an
        image without ground-truth grasps (not judged).
    objects: the detections, the ground truth (image numbers 0..I-1), their
        judgement and the number of class ids; None when the file has no labels
        or boxes (only ``grasp_accuracy`` applies).
    affiliation: (I, 8) per-image tallies of
        :func:`roigd.evaluation.affiliation.image_tallies`; None without masks
        or objects.
    """

    top1: np.ndarray
    objects: tuple[Detections, GroundTruth, Judgement, int] | None = None
    affiliation: np.ndarray | None = None

    @property
    def images(self) -> int:
        return int(self.top1.shape[0])


def resampled_metrics(judged: JudgedImages, counts: np.ndarray) -> dict[str, float]:
    """The metrics of :data:`METRICS` with image i counted ``counts[i]`` times ((I,) int >= 0)."""
    counts = np.asarray(counts, dtype=np.int64)
    judged_images = np.isfinite(judged.top1)
    weight = counts[judged_images]
    out = {"grasp_accuracy": float(np.sum(judged.top1[judged_images] * weight) / weight.sum())
           if weight.sum() else float("nan")}
    if judged.objects is None:
        return out
    dets, truth, judgement, n_classes = judged.objects
    result = summarize_judgement(dets, truth, judgement, n_classes, image_counts=counts)
    out.update(map_grasp=result.map_grasp, map_object=result.map_object,
               found_grasp_accuracy=result.found_grasp_accuracy)
    if judged.affiliation is not None:
        aff = summarize_tallies(judged.affiliation, counts)
        out.update(covered_grasp_accuracy=aff.covered_accuracy, free_grasp_accuracy=aff.free_accuracy)
    return out


@dataclass(frozen=True)
class Difference:
    """One metric of two files A and B on the same images; ``low``/``high``: the
    2.5th / 97.5th percentile of B - A over the resamples; ``b_better``: the share
    of resamples where B - A > 0."""

    a: float
    b: float
    low: float
    high: float
    b_better: float

    @property
    def difference(self) -> float:
        return self.b - self.a

    def to_dict(self) -> dict[str, float]:
        return {"a": self.a, "b": self.b, "difference": self.difference, "low": self.low, "high": self.high,
                "b_better": self.b_better}


Judged = JudgedImages | Sequence[JudgedImages]
"""One file judged against one labelling of the images, or against several labellings of the same
images (one JudgedImages each, in the same order for A and B)."""


def _labellings(judged: Judged) -> tuple[JudgedImages, ...]:
    return (judged,) if isinstance(judged, JudgedImages) else tuple(judged)


def _mean_metrics(per_labelling: Sequence[dict[str, float]], names: Sequence[str]) -> dict[str, float]:
    return {name: float(np.mean([m[name] for m in per_labelling])) for name in names}


def paired_bootstrap(a: Judged, b: Judged, resamples: int = 1000, seed: int = 0,
                     progress: Callable[[int], object] | None = None) -> dict[str, Difference]:
    """B against A on the same I images, each resample drawing I images with replacement.

    ``a`` and ``b`` may each be several judgements of one file against L
    labellings of the same images (e.g. the sparse labels of ``roigd synth``
    and of ``roigd synth-relabel --draw N``): every metric is then the mean
    over the labellings, and each resample also draws L labellings with
    replacement (the same for A and B), so the interval holds the labeller's
    luck as well as the choice of images. With one labelling the draws are
    exactly those of a plain bootstrap.

    Returns metric name -> Difference for the metrics both files have (all of
    :data:`METRICS` when both score objects, else ``grasp_accuracy``; and
    :data:`AFFILIATION_METRICS` when both carry affiliation tallies).
    progress: called with 1 after each resample (a tqdm bar's ``update``).
    Raises ValueError when the two were judged on different numbers of images
    or labellings.
    """
    a_all, b_all = _labellings(a), _labellings(b)
    if not a_all or len(a_all) != len(b_all):
        raise ValueError(f"A was judged against {len(a_all)} labellings and B against {len(b_all)}")
    images = {j.images for j in a_all + b_all}
    if len(images) != 1:
        raise ValueError(f"the two files were judged on {sorted(images)} images")
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    n_images, n_labellings = images.pop(), len(a_all)
    names = METRICS if all(j.objects is not None for j in a_all + b_all) else ("grasp_accuracy",)
    if all(j.affiliation is not None for j in a_all + b_all):
        names += AFFILIATION_METRICS
    ones = np.ones(n_images, dtype=np.int64)
    base_a = _mean_metrics([resampled_metrics(j, ones) for j in a_all], names)
    base_b = _mean_metrics([resampled_metrics(j, ones) for j in b_all], names)
    rng = np.random.default_rng(seed)
    diffs = {name: [] for name in names}
    for _ in range(resamples):
        counts = np.bincount(rng.integers(0, n_images, n_images), minlength=n_images)
        picks = rng.integers(0, n_labellings, n_labellings) if n_labellings > 1 else np.zeros(1, dtype=np.int64)
        once = {k: (resampled_metrics(a_all[k], counts), resampled_metrics(b_all[k], counts))
                for k in np.unique(picks)}
        for name in names:
            diffs[name].append(float(np.mean([once[k][1][name] - once[k][0][name] for k in picks])))
        if progress is not None:
            progress(1)
    out = {}
    for name in names:
        d = np.asarray(diffs[name])
        d = d[np.isfinite(d)]
        low, high = (np.percentile(d, [2.5, 97.5]) if d.size else (float("nan"), float("nan")))
        out[name] = Difference(a=base_a[name], b=base_b[name], low=float(low), high=float(high),
                               b_better=float(np.mean(d > 0)) if d.size else float("nan"))
    return out
