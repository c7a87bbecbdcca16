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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roigd.data.base import GraspDataset
from roigd.errors import UsageError
from roigd.evaluation.metrics import grouped_rectangle_metric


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
