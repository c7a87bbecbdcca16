"""The grasp head on a grid of its own (``grasp_grid``, beyond the paper): C4 pooled again at N x N for it."""

from __future__ import annotations

import pytest
import torch
from torchvision.ops import roi_align

from roigd.errors import UsageError
from roigd.model.detector import FEATURE_NAME
from roigd.model.factory import build_model

from .conftest import outputs_of, tiny_config


def _model(**changes) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model("roigd", 2, tiny_config(box_score_thresh=0.0, **changes)).eval()


def _head_inputs(model: torch.nn.Module, images: list[torch.Tensor]) -> list[tuple[tuple, dict]]:
    """The grasp head's positional and keyword inputs of each call during ``model(images)``."""
    seen: list[tuple[tuple, dict]] = []
    handle = model.grasp_head.register_forward_pre_hook(lambda _m, args, kwargs: seen.append((args, kwargs)),
                                                        with_kwargs=True)
    outputs_of(model, images)
    handle.remove()
    return seen


def test_a_grid_equal_to_the_object_heads_is_the_paper(scenes) -> None:
    images, targets = scenes
    paper, same = _model(), _model(grasp_grid=7)
    assert paper.grasp_roi_pool is None and same.grasp_roi_pool is None and same.grid == paper.grid == (7, 7)
    for a, b in zip(outputs_of(paper, images), outputs_of(same, images)):
        for key in ("boxes", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(a[key], b[key])
    paper.train(), same.train()
    torch.manual_seed(1)
    first = paper(images, targets)
    torch.manual_seed(1)
    second = same(images, targets)
    for name in first:
        torch.testing.assert_close(first[name], second[name])


@pytest.mark.parametrize("fine", [False, True])
def test_the_head_sees_c4_pooled_on_its_grid_and_gives_its_anchors(scenes, fine: bool) -> None:
    images, _ = scenes
    model = _model(grasp_grid=10, grasp_fine=fine, detections_per_img=3)
    assert model.grid == (10, 10) and not model.grasp_roi_pool.state_dict()  # no weights: checkpoints unchanged
    assert set(model.state_dict()) == set(_model(grasp_fine=fine).state_dict())
    (args, kwargs), = _head_inputs(model, images)
    assert tuple(args[0].shape[1:]) == (model.grasp_head.blocks[0].conv1.in_channels, 10, 10)
    if fine:
        assert tuple(kwargs["fine"].shape[-2:]) == (20, 20)
    logits, deltas = model.grasp_head(*args, **kwargs)
    assert logits.shape[1] == deltas.shape[1] == 10 * 10 * model.config.grasp_angles


def test_kept_roi_grasps_are_those_of_the_head_on_every_roi_pooled_on_its_grid(scenes) -> None:
    images, _ = scenes
    model = _model(grasp_grid=11, detections_per_img=5)
    captured = {}
    pool = model.roi_heads.box_roi_pool
    handle = pool.register_forward_hook(lambda _m, inputs, output: captured.update(inputs=inputs))
    out = outputs_of(model, images[:1])
    handle.remove()
    features, rois, sizes = captured["inputs"]
    c4 = features[FEATURE_NAME]
    pooled = roi_align(c4, rois, output_size=(11, 11), spatial_scale=c4.shape[-1] / sizes[0][1],
                       sampling_ratio=model.config.roi_sampling_ratio, aligned=False)
    with torch.no_grad():
        logits, deltas = model.grasp_head(pooled)
    anchors = model.coder.anchors(rois[0], model.grid)
    best = torch.softmax(logits, -1)[..., 1].argmax(dim=1)
    rows = torch.arange(len(best))
    every = model.coder.decode(deltas[rows, best], anchors[rows, best])
    for g in out[0]["grasps"][:, 0]:  # 128 px input: no resize
        assert torch.isclose(every, g, atol=1e-4).all(dim=1).any()


@pytest.mark.parametrize("changes", [{}, {"grasp_test_flips": ("h", "t")}, {"grasp_test_rois": 3},
                                     {"grasp_test_roi": "box", "grasp_fine": True}])
def test_another_grid_moves_the_grasps_and_only_them(scenes, changes) -> None:
    images, _ = scenes
    before, after = outputs_of(_model(**changes), images), outputs_of(_model(grasp_grid=12, **changes), images)
    for a, b in zip(before, after):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(a[key], b[key])
        assert tuple(b["grasps"].shape) == tuple(a["grasps"].shape)
    assert any(not torch.allclose(a["grasps"], b["grasps"]) for a, b in zip(before, after))


def test_training_on_its_grid_gives_finite_losses_and_positive_anchors(scenes) -> None:
    images, targets = scenes
    model = _model(grasp_grid=14, grasp_fine=True, grasp_positive_iou=0.4)
    model.train()
    seen = []
    handle = model.grasp_head.register_forward_hook(lambda _m, _i, output: seen.append(output[0].shape))
    losses = model(images, targets)
    handle.remove()
    assert seen and seen[0][1] == 14 * 14 * model.config.grasp_angles
    assert all(torch.isfinite(v) for v in losses.values()) and float(losses["loss_grasp_reg"].detach()) > 0
    sum(losses.values()).backward()
    assert float(model.grasp_head.regressor.weight.grad.abs().sum()) > 0


def test_only_roigd_has_it_and_it_is_a_positive_side(make_config) -> None:
    for kind in ("fcgn", "cascade", "faster-rcnn"):
        with pytest.raises(UsageError, match=r"grid of its own for the grasp head \(--grasp-grid 9\) is ROI-GD's"):
            build_model(kind, 2, make_config(grasp_grid=9))
    with pytest.raises(UsageError, match="grasp_grid must be >= 1 or None, got 0"):
        make_config(grasp_grid=0)
    assert make_config(grasp_grid=9).grasp_grid_size == 9 and make_config().grasp_grid_size == 7
