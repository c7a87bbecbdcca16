"""The ceiling that sparse, randomly sampled labels put on top-1 grasp accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from roigd.errors import UsageError
from roigd.evaluation.ceiling import label_ceiling
from roigd.records import Annotation, GraspObject
from tests.evaluation.test_scoring import MemoryDataset

MUG = (GraspObject(index=1, name="mug", box=np.array([0.0, 0.0, 200.0, 100.0])),)
PLACES = [[20.0 + 40.0 * i, 50.0, 20.0, 10.0, 0.0] for i in range(4)]
"""Four grasps far enough apart that none passes the rectangle metric against another."""


def _set(per_image: dict[str, list[int]]) -> MemoryDataset:
    """Images labelled with the given PLACES (indices)."""
    return MemoryDataset([Annotation(image_id=i, size=(100, 200), objects=MUG,
                                     grasps=np.array([PLACES[k] for k in places]).reshape(-1, 5),
                                     grasp_owner=[0] * len(places)) for i, places in per_image.items()])


def test_random_and_best_valid_grasps_against_each_labelling() -> None:
    pool = _set({"a": [0, 1, 2, 3], "b": []})  # image b: no good grasp known
    labellings = [_set({"a": [0, 1], "b": [2]}), _set({"a": [1], "b": []}), _set({"a": [2], "b": [0]})]
    first, second, third = label_ceiling(pool, labellings, ["a", "b"])
    # Image a: 2, 1 and 1 of the 4 good grasps pass; image b counts as wrong where it is judged.
    assert (first.images, second.images, third.images) == (2, 1, 2)
    assert first.random_valid == pytest.approx((0.5 + 0.0) / 2)
    assert second.random_valid == pytest.approx(0.25) and third.random_valid == pytest.approx(0.125)
    # Left out, each labelling is judged by the grasp the other two label most often: for the first,
    # place 1 (labelled by the second) or 2 (by the third), the first in order: 1, which it labels.
    assert first.best_valid == pytest.approx(0.5)
    assert second.best_valid == 0.0  # the others agree most on place 0 (tie with 1 and 2; first)
    assert third.best_valid == 0.0  # place 1 for the others; the third labels 2
    alone = label_ceiling(pool, labellings[:1], ["a"])[0]
    assert alone.random_valid == 0.5 and np.isnan(alone.best_valid)
    assert alone.to_dict() == {"images": 1, "random_valid": 0.5, "best_valid": alone.best_valid}
    with pytest.raises(UsageError):
        label_ceiling(pool, [], ["a"])
