"""Grasp-score calibration: outcomes of found objects' grasps, the Platt fit, reliability bins."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roigd.errors import UsageError
from roigd.evaluation.calibration import apply_platt, fit_platt, grasp_outcomes, reliability
from roigd.evaluation.predictions import Detection, ImagePredictions
from roigd.model.grasp_head import calibrate_scores
from tests.evaluation.test_scoring import centre_grasp, scene_set, single_object_set


def _det(label: str | None, x: float, thetas: list[float], score: float = 0.9) -> Detection:
    box = None if label is None else np.array([x, 0.0, x + 60.0, 60.0])
    return Detection(label=label, score=score, box=box, grasps=[centre_grasp(x, t) for t in thetas],
                     grasp_scores=np.linspace(0.4, 0.2, len(thetas)))


def test_outcomes_judge_found_objects_against_their_own_grasps() -> None:
    data = scene_set()  # s0: mug at 0 (grasp), box at 200 (no grasp); s1: mug at 300 (grasp)
    preds = {"s0": ImagePredictions("s0", [_det("mug", 0.0, [0.0, 90.0]),
                                           _det("mug", 1.0, [0.0], score=0.5),     # duplicate: not found
                                           _det("box", 200.0, [0.0]),             # found, but no grasps
                                           _det("mug", 400.0, [0.0], score=0.8)]),  # false positive
             "s1": ImagePredictions("s1", [_det("mug", 300.0, [90.0, 0.0, 45.0])])}
    out = grasp_outcomes(data, preds, data.ids)
    assert out.objects == 2
    assert out.right.tolist() == [True, False, False, True, False]
    assert out.best.tolist() == [True, False, True, False, False]
    np.testing.assert_allclose(out.scores, [0.4, 0.2, 0.4, 0.3, 0.2])


def test_single_object_outcomes_take_the_top_detection() -> None:
    data = single_object_set()
    preds = {"im0": ImagePredictions("im0", [_det(None, 0.0, [60.0], score=0.3), _det(None, 0.0, [-30.0])])}
    out = grasp_outcomes(data, preds, data.ids)
    assert out.objects == 1 and out.right.tolist() == [False]


def test_platt_fit_recovers_a_known_calibration() -> None:
    rng = np.random.default_rng(0)
    scores = rng.uniform(0.05, 0.6, 20000)
    right = rng.random(20000) < apply_platt(scores, (2.0, 1.0))
    a, b = fit_platt(scores, right)
    assert a == pytest.approx(2.0, abs=0.1) and b == pytest.approx(1.0, abs=0.1)


def test_platt_fit_refuses_what_it_cannot_fit() -> None:
    with pytest.raises(UsageError, match="at least 20 judged grasps"):
        fit_platt(np.full(10, 0.3), np.arange(10) % 2 == 0)
    with pytest.raises(UsageError, match="both outcomes"):
        fit_platt(np.full(50, 0.3), np.ones(50, dtype=bool))
    scores = np.linspace(0.1, 0.9, 100)
    with pytest.raises(UsageError, match="do not rank right grasps above wrong ones"):
        fit_platt(scores, scores < 0.5)


def test_calibration_keeps_the_order_and_torch_matches_numpy() -> None:
    scores = torch.tensor([0.31, 0.3, 0.12, 0.05])
    calibrated = calibrate_scores(scores, (1.875, 2.2))
    assert torch.all(calibrated[:-1] > calibrated[1:])
    np.testing.assert_allclose(calibrated.numpy(), apply_platt(scores.numpy(), (1.875, 2.2)), rtol=1e-5)
    assert calibrate_scores(scores, None) is scores


def test_reliability_bins() -> None:
    rows = reliability(np.array([0.05, 0.15, 0.19, 1.0]), np.array([False, True, False, True]))
    assert [(r.low, r.count, r.accuracy) for r in rows] == [(0.0, 1, 0.0), (0.1, 2, 0.5), (0.9, 1, 1.0)]
    assert rows[1].mean_score == pytest.approx(0.17)
