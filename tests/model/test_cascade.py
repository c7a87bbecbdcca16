"""The cascade's closest-grasp assignment, on a hand-made case and through the model."""

from __future__ import annotations

import torch

from roigd.model.cascade import assign_closest_grasps
from roigd.model.factory import build_model
from roigd.model.fcgn import ImageGrasps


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
