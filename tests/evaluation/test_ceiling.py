"""The ceiling that sparse, randomly sampled labels put on top-1 grasp accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from roigd.errors import DataError, UsageError
from roigd.evaluation.ceiling import class_ceiling, label_ceiling, map_grasp_ceiling, with_good_grasps
from roigd.evaluation.predictions import Detection, ImagePredictions
from roigd.evaluation.scoring import score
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


def _scene(image_id: str, names: tuple[str, ...], grasps: list[list[float]], owners: list[int]) -> Annotation:
    """One image with objects ``names`` side by side (100 px apart) and the given grasps."""
    objects = tuple(GraspObject(index=k + 1, name=n, box=np.array([100.0 * k, 0.0, 100.0 * k + 80.0, 100.0]))
                    for k, n in enumerate(names))
    return Annotation(image_id=image_id, size=(100, 100 * len(names)), objects=objects,
                      grasps=np.array(grasps, dtype=np.float64).reshape(-1, 5), grasp_owner=owners)


def test_map_ceiling_judges_each_object_by_a_good_grasp_of_its_own() -> None:
    # The mug's one good grasp lies where its labels are not; the box's is labelled.
    pool = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[0], PLACES[2]], [0, 1])])
    labels = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[1], PLACES[2]], [0, 1])])
    c = map_grasp_ceiling(pool, labels, ["a"], draws=2)
    assert (c.images, c.objects, c.draws) == (1, 2, 2)
    assert c.accepted == 0.5 and c.random_ranked == 0.5 and c.oracle_ranked == 0.5  # AP 0 (mug), 1 (box)
    # A good grasp of another object is not the mug's: with none of its own it has no grasp.
    pool = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[1]], [1])])
    assert map_grasp_ceiling(pool, labels, ["a"], draws=1).accepted == 0.0


def test_map_ceiling_rankings_random_and_oracle() -> None:
    # Two images of one mug each: image a's good grasp is labelled, image b's not.
    pool = MemoryDataset([_scene("a", ("mug",), [PLACES[0]], [0]), _scene("b", ("mug",), [PLACES[0]], [0])])
    labels = MemoryDataset([_scene("a", ("mug",), [PLACES[0]], [0]), _scene("b", ("mug",), [PLACES[1]], [0])])
    c = map_grasp_ceiling(pool, labels, ["a", "b"], draws=40, seed=3)
    assert c.accepted == 0.5
    assert c.oracle_ranked == pytest.approx(0.5)  # the right grasp first: precision 1 up to recall 0.5
    # Ranked at random the wrong one comes first in about half the draws: AP 0.25 there, 0.5 otherwise.
    assert 0.25 < c.random_ranked < 0.5
    assert map_grasp_ceiling(pool, labels, ["a", "b"], draws=40, seed=3) == c  # deterministic given the seed


def test_map_ceiling_refuses_other_scenes_and_no_draws() -> None:
    pool = MemoryDataset([_scene("a", ("box",), [PLACES[0]], [0])])
    labels = MemoryDataset([_scene("a", ("mug",), [PLACES[0]], [0])])
    with pytest.raises(DataError, match="image a: the pool's objects"):
        map_grasp_ceiling(pool, labels, ["a"])
    with pytest.raises(UsageError, match="draws >= 1"):
        map_grasp_ceiling(labels, labels, ["a"], draws=0)


def test_with_good_grasps_swaps_only_the_grasps_of_found_objects() -> None:
    pool = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[1], PLACES[2]], [0, 1])])
    labels = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[1], PLACES[2]], [0, 1])])
    wrong = np.array([PLACES[3]])  # labelled for neither object
    preds = {"a": ImagePredictions("a", [
        Detection(label="mug", score=0.9, box=np.array([0.0, 0.0, 80.0, 100.0]), grasps=wrong, grasp_scores=[0.5]),
        Detection(label="mug", score=0.8, box=np.array([100.0, 0.0, 180.0, 100.0]), grasps=wrong,
                  grasp_scores=[0.5]),  # on the box: a false positive of class mug, not an object found
        Detection(label="box", score=0.7, box=np.array([300.0, 0.0, 380.0, 100.0]), grasps=wrong,
                  grasp_scores=[0.5]),  # on nothing
    ])}
    assert score(labels, preds).map_grasp == 0.0
    # The mug's detection gets the mug's good grasp: AP with grasp 1 for the mug (its false positive
    # comes after it), 0 for the box, which no detection finds; the other two keep their grasps.
    assert with_good_grasps(preds, pool, labels, ["a"], draws=2) == pytest.approx((1.0 + 0.0) / 2)
    with pytest.raises(UsageError, match="draws >= 1"):
        with_good_grasps(preds, pool, labels, ["a"], draws=0)


def test_class_ceiling_judges_each_object_by_its_own_labels() -> None:
    # Image a: the mug has 2 good grasps (places 0, 1), 1 of them labelled; the box 1 (place 2), labelled.
    # Image b: the mug's labels miss its one good grasp; the box has labels but no good grasp known.
    # Image c: a mug without labels, not counted. In b the box's label lies at place 0, the mug's good grasp.
    pool = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[0], PLACES[1], PLACES[2]], [0, 0, 1]),
                          _scene("b", ("mug", "box"), [PLACES[0]], [0]),
                          _scene("c", ("mug",), [PLACES[0]], [0])])
    labels = MemoryDataset([_scene("a", ("mug", "box"), [PLACES[0], PLACES[2]], [0, 1]),
                            _scene("b", ("mug", "box"), [PLACES[3], PLACES[0]], [0, 1]),
                            _scene("c", ("mug",), [], [])])
    classes = class_ceiling(pool, labels, ["a", "b", "c"])
    assert list(classes) == ["box", "mug"]
    mug, box = classes["mug"], classes["box"]
    assert (mug.objects, mug.labels, mug.pool) == (2, 1.0, 1.5)
    assert mug.accepted == pytest.approx((0.5 + 0.0) / 2)
    # The box of image b: its label lies on the mug's good grasp, which is not the box's; no good grasp: 0.
    assert (box.objects, box.labels, box.pool) == (2, 1.0, 0.5)
    assert box.accepted == pytest.approx((1.0 + 0.0) / 2)
    assert mug.to_dict() == {"objects": 2, "labels": 1.0, "pool": 1.5, "accepted": mug.accepted}
    other = MemoryDataset([_scene("a", ("box", "mug"), [PLACES[0]], [0])])
    with pytest.raises(DataError, match="image a: the pool's objects"):
        class_ceiling(other, labels, ["a"])
