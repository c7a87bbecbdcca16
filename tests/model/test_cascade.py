"""The cascade's closest-grasp assignment, on a hand-made case and through the model."""

from __future__ import annotations

import pytest
import torch

from roigd.data.torch_dataset import LabelMap
from roigd.errors import UsageError
from roigd.model.cascade import assign_closest_grasps, closest_passing
from roigd.model.factory import build_model
from roigd.model.fcgn import ImageGrasps
from roigd.model.reach import keep_reachable
from roigd.train.evaluate import to_image_predictions


def test_each_object_takes_the_grasp_closest_to_its_centre() -> None:
    boxes = torch.tensor([[0.0, 0.0, 20.0, 20.0],      # centre (10, 10)
                          [40.0, 40.0, 80.0, 60.0],    # centre (60, 50)
                          [90.0, 0.0, 100.0, 10.0]])   # centre (95, 5)
    grasps = torch.tensor([[58.0, 52.0, 10.0, 5.0, 0.0],   # near object 1
                           [12.0, 9.0, 10.0, 5.0, 30.0],   # near object 0
                           [70.0, 50.0, 10.0, 5.0, -45.0],  # second for object 1
                           [90.0, 20.0, 10.0, 5.0, 60.0]])  # nearest to object 2
    scores = torch.tensor([0.9, 0.8, 0.7, 0.3])
    assigned, assigned_scores = assign_closest_grasps(boxes, grasps, scores, top_k=2)
    assert assigned.shape == (3, 2, 5) and assigned_scores.shape == (3, 2)
    torch.testing.assert_close(assigned[:, 0], grasps[[1, 0, 3]])
    torch.testing.assert_close(assigned[1, 1], grasps[2])
    torch.testing.assert_close(assigned_scores[:, 0], scores[[1, 0, 3]])


def test_no_candidate_grasp_gives_empty_grasps() -> None:
    boxes = torch.tensor([[0.0, 0.0, 20.0, 20.0]])
    assigned, scores = assign_closest_grasps(boxes, torch.zeros(0, 5), torch.zeros(0), top_k=5)
    assert assigned.shape == (1, 0, 5) and scores.shape == (1, 0)
    none, none_scores = assign_closest_grasps(torch.zeros(0, 4), torch.ones(3, 5), torch.ones(3), top_k=5)
    assert none.shape == (0, 3, 5) and none_scores.shape == (0, 3)


@pytest.mark.parametrize("top_k", [1, 3])
def test_checking_candidates_closest_first_gives_the_result_of_filtering_them_all(top_k: int) -> None:
    generator = torch.Generator().manual_seed(0)
    for trial in range(40):
        n, m = int(torch.randint(1, 6, (1,), generator=generator)), int(torch.randint(1, 30, (1,), generator=generator))
        corners = torch.rand(n, 2, generator=generator) * 100
        boxes = torch.cat([corners, corners + 20], dim=1)
        grasps = torch.cat([torch.rand(m, 2, generator=generator) * 120, torch.full((m, 3), 10.0)], dim=1)
        scores = torch.rand(m, generator=generator)
        good = torch.rand(m, generator=generator) < (0.0 if trial % 10 == 0 else 0.4)  # some images: none passes
        asked: list[int] = []

        def passes(candidates: torch.Tensor) -> torch.Tensor:
            rows = [int((grasps == c).all(dim=1).nonzero()[0]) for c in candidates]
            assert not set(rows) & set(asked)  # each candidate asked once
            asked.extend(rows)
            return good[rows]

        expected = assign_closest_grasps(boxes, *keep_reachable(grasps, scores, good), top_k)
        got = closest_passing(boxes, grasps, scores, top_k, passes)
        torch.testing.assert_close(got[0], expected[0])
        torch.testing.assert_close(got[1], expected[1])
        if not good.any():
            assert sorted(asked) == list(range(m))
    seen: list[torch.Tensor] = []
    near_and_far = torch.tensor([[90.0, 90, 10, 10, 0], [5, 5, 10, 10, 0]])
    few = closest_passing(torch.tensor([[0.0, 0, 10, 10]]), near_and_far, torch.tensor([0.9, 0.5]), 1,
                          lambda c: seen.append(c) or torch.ones(len(c), dtype=torch.bool))
    torch.testing.assert_close(few[0], near_and_far[None, 1:])
    assert len(seen) == 1 and torch.equal(seen[0], near_and_far[1:])  # the far one was never checked


def test_cascade_uses_only_fcgn_grasps_above_the_threshold(make_config, scenes, monkeypatch) -> None:
    images, _ = scenes
    model = build_model("cascade", 2, make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.25)).eval()
    candidates = ImageGrasps(grasps=torch.tensor([[5.0, 5.0, 10.0, 5.0, 0.0], [100.0, 100.0, 10.0, 5.0, 45.0]]),
                             scores=torch.tensor([0.9, 0.6]))
    seen = {}

    def fake_all_grasps(imgs, score_thresh=None):
        seen["thresh"] = score_thresh
        return [candidates for _ in imgs]

    monkeypatch.setattr(model.grasper, "all_grasps", fake_all_grasps)
    with torch.no_grad():
        out = model(images)
    assert seen["thresh"] == 0.25
    for det in out:
        centres = (det["boxes"][:, :2] + det["boxes"][:, 2:]) / 2
        near_first = (centres - 5.0).norm(dim=1) <= (centres - 100.0).norm(dim=1)
        expected = torch.where(near_first, 5.0, 100.0)
        torch.testing.assert_close(det["grasps"][:, 0, 0], expected)


def _two_candidate_cascade(make_config, monkeypatch, **changes):
    """A cascade whose FCGN offers, for every image, a weak grasp inside it and a strong one far outside."""
    model = build_model("cascade", 2, make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.25,
                                                  **changes)).eval()
    candidates = ImageGrasps(grasps=torch.tensor([[900.0, 900.0, 10.0, 5.0, 45.0], [50.0, 50.0, 10.0, 5.0, 0.0]]),
                             scores=torch.tensor([0.9, 0.3]))
    monkeypatch.setattr(model.grasper, "all_grasps", lambda imgs, score_thresh=None: [candidates for _ in imgs])
    return model


def test_the_paper_s_rule_gives_each_object_its_closest_grasp_even_in_the_predictions_file(
        make_config, scenes, monkeypatch) -> None:
    images, _ = scenes
    model = _two_candidate_cascade(make_config, monkeypatch)
    assert model.config.cascade_grasp_rule == "closest"
    with torch.no_grad():
        out = model(images)
    label_map = LabelMap(("a", "b"))
    for k, det in enumerate(out):
        n = det["boxes"].shape[0]
        assert n > 0 and det["grasps"].shape == (n, 1, 5) and det["grasp_scores"].shape == (n, 1)
        torch.testing.assert_close(det["grasps"][:, 0, 0], torch.full((n,), 50.0))  # the closest, the weaker
        # Converting to a predictions file (which orders grasps best first) keeps the paper's choice:
        # sorting the grasps by score made the cascade's top grasp the best-scored of its five nearest.
        predictions = to_image_predictions(det, f"img{k}", label_map)
        order = torch.argsort(-det["scores"], stable=True)
        tops = torch.tensor([d.grasps[0, 0] for d in predictions.detections], dtype=torch.float32)
        torch.testing.assert_close(tops, det["grasps"][order, 0, 0])


def test_best_of_closest_puts_the_best_scored_nearby_grasp_first(make_config, scenes, monkeypatch) -> None:
    images, _ = scenes
    model = _two_candidate_cascade(make_config, monkeypatch, cascade_grasp_rule="best-of-closest", grasp_top_k=2)
    with torch.no_grad():
        out = model(images)
    for det in out:
        assert det["grasps"].shape[1] == 2
        torch.testing.assert_close(det["grasps"][:, 0, 0], torch.full((det["boxes"].shape[0],), 900.0))
        torch.testing.assert_close(det["grasp_scores"], torch.tensor([[0.9, 0.3]]).expand(det["boxes"].shape[0], 2))


def test_unknown_grasp_rule_is_refused(make_config) -> None:
    with pytest.raises(UsageError, match="cascade_grasp_rule must be one of closest, best-of-closest"):
        make_config(cascade_grasp_rule="nearest")
