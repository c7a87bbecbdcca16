"""The grasp head that also sees each ROI's stride-8 backbone features (``grasp_fine``, beyond the paper)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from roigd.errors import UsageError
from roigd.model.backbone import build_backbone
from roigd.model.detector import FEATURE_NAME
from roigd.model.factory import build_model
from roigd.model.grasp_inputs import FINE_NAME, GraspInputs, backbone_maps
from roigd.model.test_flips import MirrorViews, flip_boxes, flip_images

from .conftest import branch_pair, outputs_of


def test_a_new_branch_leaves_every_output_as_it_was(scenes) -> None:
    images, _ = scenes
    plain, fine = branch_pair("grasp_fine")
    assert any(k.startswith("grasp_head.fine.") for k in fine.state_dict())
    assert not any(".fine." in k for k in plain.state_dict())
    for a, b in zip(outputs_of(plain, images), outputs_of(fine, images)):
        for key in ("boxes", "labels", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(a[key], b[key])


@pytest.mark.parametrize("changes", [{}, {"grasp_test_flips": ("h", "v", "hv", "t")}, {"grasp_test_rois": 2},
                                     {"grasp_test_roi": "box"}, {"box_test_flips": ("h",)}])
def test_a_trained_branch_moves_the_grasps_and_only_them(scenes, changes) -> None:
    images, _ = scenes
    plain, fine = branch_pair("grasp_fine", **changes)
    with torch.no_grad():
        for p in fine.grasp_head.fine.parameters():
            p.normal_(0.0, 0.5)
    before, after = outputs_of(plain, images), outputs_of(fine, images)
    for a, b in zip(before, after):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(a[key], b[key])
    assert any(not torch.equal(a["grasp_scores"], b["grasp_scores"]) for a, b in zip(before, after))


@pytest.mark.parametrize("backbone", ["resnet18", "efficientnet_lite0"])
def test_the_fine_map_is_the_stride_8_stage_on_the_way_to_c4(make_config, backbone) -> None:
    parts = build_backbone(make_config(backbone=backbone, weights=None))
    body = parts.body.eval()
    batch = torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        maps = backbone_maps(body, batch, parts.fine_index)
        torch.testing.assert_close(maps[FEATURE_NAME], body(batch))
        torch.testing.assert_close(maps[FINE_NAME], body[:parts.fine_index + 1](batch))
        assert backbone_maps(body, batch, None).keys() == {FEATURE_NAME}
    assert tuple(maps[FINE_NAME].shape) == (1, parts.fine_channels, 12, 16)
    assert tuple(maps[FEATURE_NAME].shape[-2:]) == (6, 8)


@pytest.mark.parametrize("flip", ["h", "v", "hv", "t", "hvt"])
def test_the_fine_map_pooled_in_a_view_is_the_view_of_it_pooled(flip) -> None:
    _, fine = branch_pair("grasp_fine")
    y, x = torch.meshgrid(torch.arange(96.0), torch.arange(128.0), indexing="ij")
    batch = torch.stack([torch.sin(x / 60) * torch.cos(y / 70), x / 128, y / 96])[None]  # (1, 3, 96, 128)

    def maps(images: torch.Tensor) -> dict[str, torch.Tensor]:  # a "backbone" whose stride-8 map is a pooling
        return {FINE_NAME: F.avg_pool2d(images, 8)}

    extra = GraspInputs(None, maps(batch)[FINE_NAME], MirrorViews(maps, batch), fine.grid,
                        fine.config.roi_sampling_ratio)
    rois = [torch.tensor([[10.0, 20.0, 70.0, 50.0], [30.0, 5.0, 60.0, 90.0]])]
    size = [(96, 128)]
    plain = extra.pooled(rois, size, None)["fine"]
    viewed = extra.pooled(rois, size, flip)["fine"]
    s = fine.grid[0]
    assert tuple(plain.shape) == (2, 3, 2 * s, 2 * s)
    direct = extra.pool_fine({FINE_NAME: flip_images(maps(batch)[FINE_NAME], flip)},
                             [flip_boxes(rois[0], flip, 96, 128)], size)
    torch.testing.assert_close(viewed, direct)
    # the mirrored ROI's grid, mirrored back, is the ROI's own, to the one pixel of the map (8 of the input) that
    # the continuous box mirror x -> W - x and the pixel mirror i -> w - 1 - i differ by (RoIAlign as C4's)
    torch.testing.assert_close(flip_images(viewed, flip)[:, :1], plain[:, :1], atol=0.15, rtol=0)
    assert float((viewed - plain).abs().max()) > 0.3


def test_training_gives_finite_losses_that_reach_the_branch(scenes) -> None:
    images, targets = scenes
    _, fine = branch_pair("grasp_fine")
    fine.train()
    losses = fine(images, targets)
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    last = fine.grasp_head.fine[2].weight.grad
    assert last is not None and float(last.abs().sum()) > 0


def test_only_roigd_takes_it_and_the_head_says_what_it_lacks(make_config) -> None:
    for kind in ("fcgn", "cascade", "faster-rcnn"):
        with pytest.raises(UsageError, match="stride-8 features input .* is ROI-GD's; this is a"):
            build_model(kind, 2, make_config(grasp_fine=True))
    _, fine = branch_pair("grasp_fine")
    channels = fine.grasp_head.fine[0].in_channels
    with pytest.raises(ValueError, match="takes stride-8 features"):
        fine.grasp_head(torch.zeros(1, 256, 7, 7))
    plain = build_model("roigd", 2, make_config())
    with pytest.raises(ValueError, match="takes no stride-8 features"):
        plain.grasp_head(torch.zeros(1, 256, 7, 7), fine=torch.zeros(1, channels, 14, 14))
    assert not make_config(grasp_fine=True).needs_depth
