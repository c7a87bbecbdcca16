"""Distillation from the flip-averaged grasp head: the teacher's target is what the test-time flips compute."""

from __future__ import annotations

import copy

import pytest
import torch

from roigd.errors import UsageError
from roigd.model.detector import FEATURE_NAME, Detections
from roigd.model.factory import build_model
from roigd.model.grasp_head import calibrate_scores, decode_top_grasps
from roigd.model.reach import candidates_per_object
from roigd.model.roigd_net import split_per_image
from roigd.model.test_flips import FLIPS, MIRRORS, MirrorViews


def test_split_per_image_follows_the_positions() -> None:
    proposals = [torch.zeros(3, 4), torch.zeros(0, 4), torch.zeros(2, 4)]
    pos = torch.tensor([0, 2, 3, 4])  # two ROIs of image 0, none of image 1, two of image 2
    rois = torch.arange(16.0).reshape(4, 4)
    parts = split_per_image(rois, pos, proposals)
    assert [p.shape[0] for p in parts] == [2, 0, 2]
    torch.testing.assert_close(torch.cat(parts), rois)


@pytest.mark.parametrize("flips", [(), MIRRORS, FLIPS], ids=["none", "mirrors", "all"])
def test_the_teacher_target_is_the_test_time_flip_average(flips, make_config) -> None:
    # two images of different sizes (so one is padded) and ROIs on both: the teacher's outputs, decoded,
    # are exactly the grasps that the same head gives at test time with these flips
    torch.manual_seed(0)
    config = make_config(grasp_test_flips=flips, grasp_distill_flips=flips, grasp_distill_weight=1.0)
    model = build_model("roigd", 3, config).eval()
    model.set_grasp_teacher(copy.deepcopy(model.grasp_head))
    gen = torch.Generator().manual_seed(5)
    images = [torch.rand(3, 96, 128, generator=gen), torch.rand(3, 80, 112, generator=gen)]
    boxes = [torch.tensor([[10.0, 20.0, 70.0, 50.0], [60.0, 8.0, 120.0, 90.0]]),
             torch.tensor([[20.0, 15.0, 90.0, 75.0]])]
    with torch.no_grad():
        image_list, _ = model.transform(images)
        assert image_list.image_sizes[0] != image_list.image_sizes[1]
        batch = image_list.tensors
        features = {FEATURE_NAME: model.backbone(batch)}
        pooled = model.roi_heads.box_roi_pool(features, boxes, image_list.image_sizes)
        found = [Detections(boxes=b, labels=torch.ones(len(b), dtype=torch.int64), scores=torch.ones(len(b)),
                            roi_index=torch.arange(len(b))) for b in boxes]
        views = MirrorViews(model.backbone, batch)
        expected = model._attach_grasps(features, views, pooled, boxes, found, image_list.image_sizes)
        logits, deltas = model._teacher_outputs(pooled, boxes, image_list.image_sizes, MirrorViews(model.backbone,
                                                                                                   batch))
    rois = torch.cat(boxes)
    top = decode_top_grasps(model.coder, logits, deltas, model.coder.anchors(rois, model.grid),
                            candidates_per_object(config))
    scores = calibrate_scores(top.scores, config.grasp_score_calibration)
    for out, grasps, score in zip(expected, top.grasps.split([2, 1]), scores.split([2, 1])):
        torch.testing.assert_close(grasps, out["grasps"])
        torch.testing.assert_close(score, out["grasp_scores"])


def test_training_with_flip_distillation_gives_a_finite_loss_that_the_flips_change(make_config, scenes) -> None:
    images, targets = scenes
    losses = {}
    for flips in ((), MIRRORS):
        torch.manual_seed(0)
        model = build_model("roigd", 2, make_config(grasp_distill_weight=1.0, grasp_distill_flips=flips)).train()
        model.set_grasp_teacher(copy.deepcopy(model.grasp_head))
        out = model(images, targets)
        out["loss_grasp_distill"].backward()
        assert all(torch.isfinite(p.grad).all() for p in model.grasp_head.parameters() if p.grad is not None)
        assert all(p.grad is None for p in model._teacher[0].parameters())
        losses[flips] = float(out["loss_grasp_distill"].detach())
    assert all(value > 0 for value in losses.values())
    assert losses[()] != pytest.approx(losses[MIRRORS])


def test_bad_distillation_flips_are_refused(make_config) -> None:
    for bad in (("x",), ("h", "h"), "h"):
        with pytest.raises(UsageError, match="grasp_distill_flips"):
            make_config(grasp_distill_flips=bad)
    with pytest.raises(UsageError, match="grasp_distill_flips with a transpose"):
        make_config(grasp_angles=3, grasp_distill_flips=("t",))
    config = make_config(grasp_distill_flips=MIRRORS)
    assert type(config).from_dict(config.to_dict()) == config
