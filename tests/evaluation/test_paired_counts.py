"""Paired counts (roigd.evaluation.paired_counts): images and objects right in one file only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roigd.evaluation.paired_counts import object_changes, sign_test, top1_changes
from roigd.evaluation.predictions import Detection, ImagePredictions, ground_truth_predictions
from roigd.evaluation.scoring import judge
from tests.evaluation.test_bootstrap import random_scenes


def test_sign_test_matches_the_binomial_tails() -> None:
    assert sign_test(0, 0) == 1.0
    assert sign_test(3, 3) == 1.0
    assert sign_test(0, 5) == pytest.approx(2 / 32)
    want = 2 * sum(math.comb(19, i) for i in range(8)) / 2 ** 19
    assert sign_test(12, 7) == sign_test(7, 12) == pytest.approx(want)
    assert 0.35 < sign_test(12, 7) < 0.37  # 0.359: five images in nineteen say little
    assert sign_test(0, 20) < 2e-6


def test_top1_changes_count_the_images_right_in_one_file_only() -> None:
    rng = np.random.default_rng(5)
    data, preds = random_scenes(rng, 60)
    _, other = random_scenes(np.random.default_rng(6), 60)
    a, b = judge(data, preds), judge(data, other)
    changes = top1_changes(a, b)
    both = np.isfinite(a.top1) & np.isfinite(b.top1)
    assert changes.judged == int(both.sum()) and 0 < changes.judged <= 60
    assert changes.a_only - changes.b_only == round(changes.judged * (a.top1[both].mean() - b.top1[both].mean()))
    assert changes.a_only > 0 and changes.b_only > 0
    same = top1_changes(a, a)
    assert (same.a_only, same.b_only, same.p_value) == (0, 0, 1.0)
    with pytest.raises(ValueError, match="judged on"):
        top1_changes(a, judge(*random_scenes(rng, 5)))


def test_object_changes_follow_found_grasp_accuracy_and_the_ground_truth_wins() -> None:
    data, preds = random_scenes(np.random.default_rng(7), 40)
    truth = {i: ground_truth_predictions(data.load_annotation(i), True) for i in data.ids}
    a, b = judge(data, preds), judge(data, truth)
    changes = object_changes(a, b)
    anns = [data.load_annotation(i) for i in data.ids]
    graspable = sum(int(len(set(ann.grasp_owner.tolist()))) for ann in anns)
    assert changes.judged == graspable  # every object with grasps, found or not
    assert changes.a_only == 0 and changes.b_only > 0 and changes.p_value < 0.01  # the truth is never wrong
    # right in A = found with a right grasp: as many as found_grasp_accuracy x found
    found_right = int(np.sum(a.objects[2].grasp_tp))
    assert changes.judged - changes.b_only == found_right
    assert object_changes(a, a).p_value == 1.0
    # grasps without labels or boxes (FCGN's kind of file): no objects to count
    bare = {i: ImagePredictions(i, [Detection(label=None, score=d.score, box=None, grasps=d.grasps,
                                              grasp_scores=d.grasp_scores) for d in p.detections])
            for i, p in preds.items()}
    assert object_changes(judge(data, bare), judge(data, bare)) is None
    assert top1_changes(judge(data, bare), a).judged > 0
