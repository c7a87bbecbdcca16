"""The grasp head that sees each ROI's height above the table (``grasp_depth``, beyond the paper)."""

from __future__ import annotations

import pytest
import torch

from roigd.errors import UsageError
from roigd.model.factory import build_model
from roigd.model.grasp_inputs import HEIGHT_NAME, GraspInputs, split_height
from roigd.model.test_flips import flip_boxes, flip_images
from roigd.model.transform import HEIGHT_UNIT, GraspRCNNTransform

from .conftest import branch_pair, outputs_of
from .test_reach import tilted_table_depth

BLOCK = (10, 20, 70, 50)
"""The first scene's first object, raised 2 cm above the table in the depth image."""


def _with_depth(images: list[torch.Tensor], heights: tuple[float, ...]) -> list[torch.Tensor]:
    """Each image with depth as channel 3: a tilted table, the first object's box raised by ``heights[i]`` m."""
    return [torch.cat([im, tilted_table_depth(raised=BLOCK, height=h)[None]]) for im, h in zip(images, heights)]


def test_a_new_height_branch_leaves_every_output_as_it_was(scenes) -> None:
    images, _ = scenes
    plain, seeing = branch_pair("grasp_depth")
    assert any(k.startswith("grasp_head.height.") for k in seeing.state_dict())
    for a, b in zip(outputs_of(plain, images), outputs_of(seeing, _with_depth(images, (0.02, 0.02)))):
        for key in ("boxes", "labels", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(a[key], b[key])


@pytest.mark.parametrize("changes", [{}, {"grasp_test_flips": ("h", "v", "hv", "t")}, {"grasp_test_rois": 2},
                                     {"grasp_test_roi": "box"}])
def test_a_trained_branch_moves_the_grasps_with_the_height_and_only_them(scenes, changes) -> None:
    images, _ = scenes
    _, seeing = branch_pair("grasp_depth", **changes)
    with torch.no_grad():
        for p in seeing.grasp_head.height.parameters():
            p.normal_(0.0, 0.5)
    low, high = (outputs_of(seeing, _with_depth(images, (h, h))) for h in (0.003, 0.03))
    for a, b in zip(low, high):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(a[key], b[key])
    assert any(not torch.equal(a["grasp_scores"], b["grasp_scores"]) for a, b in zip(low, high))


def test_the_height_channel_is_the_height_above_the_table_and_leaves_the_backbone_its_own(make_config) -> None:
    config = make_config(grasp_depth=True)
    transform = GraspRCNNTransform(config).eval()
    image = torch.cat([torch.full((3, 128, 128), 0.5), tilted_table_depth(raised=BLOCK, height=0.02)[None]])
    image_list, _ = transform([image])
    assert image_list.tensors.shape[1] == 4
    rgb_only, heights = split_height(image_list, True)
    assert rgb_only.tensors.shape[1] == 3 and heights.batch.shape[1] == 1
    height = heights.batch[0, 0] * HEIGHT_UNIT
    x1, y1, x2, y2 = BLOCK
    assert float(height[y1 + 3:y2 - 3, x1 + 3:x2 - 3].mean()) == pytest.approx(0.02, abs=2e-3)
    assert float(height[100:, 100:].abs().max()) < 2e-3
    same, none = split_height(image_list, False)
    assert same is image_list and none is None
    with pytest.raises(UsageError, match="grasp head's depth needs 4 channels"):
        transform([torch.full((3, 128, 128), 0.5)])


@pytest.mark.parametrize("flip", ["h", "v", "hv", "t", "hvt"])
def test_the_height_pooled_in_a_view_is_the_view_of_the_height_pooled(flip) -> None:
    _, seeing = branch_pair("grasp_depth")
    y, x = torch.meshgrid(torch.arange(96.0), torch.arange(128.0), indexing="ij")
    maps = (0.5 + 0.5 * torch.sin(x / 20) * torch.cos(y / 25) + x / 400)[None, None]  # <= 0.03 per pixel
    heights = split_height(_image_list(maps), True)[1]
    extra = GraspInputs(heights, None, None, seeing.grid, seeing.config.roi_sampling_ratio)
    rois = [torch.tensor([[10.0, 20.0, 70.0, 50.0], [30.0, 5.0, 60.0, 90.0]])]
    size = [(96, 128)]
    plain = extra.pooled(rois, size, None)["height"]
    viewed = extra.pooled(rois, size, flip)["height"]
    direct = extra.pool_height({HEIGHT_NAME: flip_images(maps, flip)}, [flip_boxes(rois[0], flip, 96, 128)], size)
    torch.testing.assert_close(viewed, direct)
    # the grid of the mirrored ROI, mirrored back, is the ROI's own grid (to the pixel that the continuous
    # box mirror x -> W - x and the pixel mirror i -> W - 1 - i differ by)
    torch.testing.assert_close(flip_images(viewed, flip), plain, atol=0.03, rtol=0)
    assert float((viewed - plain).abs().max()) > 0.1


def _image_list(maps: torch.Tensor):
    from torchvision.models.detection.image_list import ImageList
    return ImageList(torch.cat([torch.zeros(1, 3, *maps.shape[-2:]), maps], dim=1), [tuple(maps.shape[-2:])])


def test_training_with_depth_gives_finite_losses_that_reach_the_branch(scenes) -> None:
    images, targets = scenes
    _, seeing = branch_pair("grasp_depth")
    seeing.train()
    losses = seeing(_with_depth(images, (0.02, 0.01)), targets)
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    last = seeing.grasp_head.height[2].weight.grad
    assert last is not None and float(last.abs().sum()) > 0


def test_only_roigd_takes_it_and_the_head_says_what_it_lacks(make_config) -> None:
    for kind in ("fcgn", "cascade", "faster-rcnn"):
        with pytest.raises(UsageError, match="ROI-GD's; this is a"):
            build_model(kind, 2, make_config(grasp_depth=True))
    _, seeing = branch_pair("grasp_depth")
    with pytest.raises(ValueError, match="takes a height map"):
        seeing.grasp_head(torch.zeros(1, 256, 7, 7))
    plain = build_model("roigd", 2, make_config())
    with pytest.raises(ValueError, match="takes no height map"):
        plain.grasp_head(torch.zeros(1, 256, 7, 7), torch.zeros(1, 1, 7, 7))
    assert make_config(grasp_depth=True).needs_depth and not make_config().needs_depth
