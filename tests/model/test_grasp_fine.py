"""The grasp head that also sees each ROI's stride-8 (``grasp_fine``) or stride-4 (``grasp_finer``) backbone features,
beyond the paper."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from roigd.errors import UsageError
from roigd.model.backbone import build_backbone
from roigd.model.detector import FEATURE_NAME
from roigd.model.factory import build_model
from roigd.model.grasp_inputs import FINE_NAME, FINER_NAME, GraspInputs, backbone_maps
from roigd.model.test_flips import MirrorViews, flip_boxes, flip_images

from .conftest import branch_pair, outputs_of

BRANCHES = [("grasp_fine", "fine"), ("grasp_finer", "finer")]
"""Each branch's ModelConfig flag and GraspHead module."""


@pytest.mark.parametrize("flag, module", BRANCHES)
def test_a_new_branch_leaves_every_output_as_it_was(scenes, flag: str, module: str) -> None:
    images, _ = scenes
    plain, fine = branch_pair(flag)
    assert any(k.startswith(f"grasp_head.{module}.") for k in fine.state_dict())
    assert not any(f".{module}." in k for k in plain.state_dict())
    for a, b in zip(outputs_of(plain, images), outputs_of(fine, images)):
        for key in ("boxes", "labels", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(a[key], b[key])


@pytest.mark.parametrize("flag, module", BRANCHES)
@pytest.mark.parametrize("changes", [{}, {"grasp_test_flips": ("h", "v", "hv", "t")}, {"grasp_test_rois": 2},
                                     {"grasp_test_roi": "box"}, {"box_test_flips": ("h",)}])
def test_a_trained_branch_moves_the_grasps_and_only_them(scenes, changes, flag: str, module: str) -> None:
    images, _ = scenes
    plain, fine = branch_pair(flag, **changes)
    with torch.no_grad():
        for p in getattr(fine.grasp_head, module).parameters():
            p.normal_(0.0, 0.5)
    before, after = outputs_of(plain, images), outputs_of(fine, images)
    for a, b in zip(before, after):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(a[key], b[key])
    assert any(not torch.equal(a["grasp_scores"], b["grasp_scores"]) for a, b in zip(before, after))


@pytest.mark.parametrize("backbone", ["resnet18", "efficientnet_lite0"])
def test_the_fine_maps_are_the_stride_8_and_4_stages_on_the_way_to_c4(make_config, backbone) -> None:
    parts = build_backbone(make_config(backbone=backbone, weights=None))
    body = parts.body.eval()
    batch = torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        maps = backbone_maps(body, batch, {parts.fine_index: FINE_NAME, parts.finer_index: FINER_NAME})
        torch.testing.assert_close(maps[FEATURE_NAME], body(batch))
        torch.testing.assert_close(maps[FINE_NAME], body[:parts.fine_index + 1](batch))
        torch.testing.assert_close(maps[FINER_NAME], body[:parts.finer_index + 1](batch))
        assert backbone_maps(body, batch, {}).keys() == {FEATURE_NAME}
    assert tuple(maps[FINE_NAME].shape) == (1, parts.fine_channels, 12, 16)
    assert tuple(maps[FINER_NAME].shape) == (1, parts.finer_channels, 24, 32)
    assert tuple(maps[FEATURE_NAME].shape[-2:]) == (6, 8)


@pytest.mark.parametrize("flip", ["h", "v", "hv", "t", "hvt"])
def test_the_fine_map_pooled_in_a_view_is_the_view_of_it_pooled(flip) -> None:
    _, fine = branch_pair("grasp_fine")
    y, x = torch.meshgrid(torch.arange(96.0), torch.arange(128.0), indexing="ij")
    batch = torch.stack([torch.sin(x / 60) * torch.cos(y / 70), x / 128, y / 96])[None]  # (1, 3, 96, 128)

    def maps(images: torch.Tensor) -> dict[str, torch.Tensor]:  # a "backbone" whose stride-8 and 4 maps are poolings
        return {FINE_NAME: F.avg_pool2d(images, 8), FINER_NAME: F.avg_pool2d(images, 4)}

    own = maps(batch)
    extra = GraspInputs(None, own[FINE_NAME], MirrorViews(maps, batch), fine.grid, fine.config.roi_sampling_ratio,
                        own[FINER_NAME])
    rois = [torch.tensor([[10.0, 20.0, 70.0, 50.0], [30.0, 5.0, 60.0, 90.0]])]
    size = [(96, 128)]
    plain, viewed = extra.pooled(rois, size, None), extra.pooled(rois, size, flip)
    s = fine.grid[0]
    for name, factor, pool in ((FINE_NAME, 2, extra.pool_fine), (FINER_NAME, 4, extra.pool_finer)):
        assert tuple(plain[name].shape) == (2, 3, factor * s, factor * s)
        direct = pool({name: flip_images(own[name], flip)}, [flip_boxes(rois[0], flip, 96, 128)], size)
        torch.testing.assert_close(viewed[name], direct)
        # the mirrored ROI's grid, mirrored back, is the ROI's own, to the one pixel of the map (8 or 4 of the
        # input) that the continuous box mirror x -> W - x and the pixel mirror i -> w - 1 - i differ by
        torch.testing.assert_close(flip_images(viewed[name], flip)[:, :1], plain[name][:, :1], atol=0.15, rtol=0)
        assert float((viewed[name] - plain[name]).abs().max()) > 0.3


@pytest.mark.parametrize("flag, module", BRANCHES)
def test_training_gives_finite_losses_that_reach_the_branch(scenes, flag: str, module: str) -> None:
    images, targets = scenes
    _, fine = branch_pair(flag)
    fine.train()
    losses = fine(images, targets)
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    last = getattr(fine.grasp_head, module)[-1].weight.grad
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
    with pytest.raises(UsageError, match="stride-4 features input .--grasp-finer. is ROI-GD's; this is a fcgn"):
        build_model("fcgn", 2, make_config(grasp_finer=True))
    _, finer = branch_pair("grasp_finer")
    with pytest.raises(ValueError, match="takes stride-4 features"):
        finer.grasp_head(torch.zeros(1, 256, 7, 7))
    with pytest.raises(ValueError, match="takes no stride-4 features"):
        plain.grasp_head(torch.zeros(1, 256, 7, 7), finer=torch.zeros(1, 64, 28, 28))
    both = build_model("roigd", 2, make_config(grasp_fine=True, grasp_finer=True))
    assert both.grasp_head.fine is not None and both.grasp_head.finer is not None
