"""Test-time flips: the anchor mapping is exact, and the networks average only their grasps."""

from __future__ import annotations

from functools import partial

import pytest
import torch
from torchvision.models.detection._utils import BoxCoder

from roigd.errors import UsageError
from roigd.geometry import normalize_angle
from roigd.model.detector import FEATURE_NAME, Detections
from roigd.model.factory import build_model
from roigd.model.grasp_coder import GraspCoder
from roigd.model.test_flips import (
    FLIPS,
    MIRRORS,
    MirrorViews,
    flip_averaged,
    flip_boxes,
    flip_images,
    unflip_box_output,
    unflip_head_output,
)

HEIGHT, WIDTH = 96.0, 128.0


def unviewed_grasps(grasps: torch.Tensor, flip: str) -> torch.Tensor:
    """Grasps (..., 5) seen in the view ``flip`` of an input HEIGHT x WIDTH, in the input (continuous coordinates)."""
    x, y, w, h, theta = grasps.unbind(-1)
    if flip.endswith("t"):  # the view transposes last, so its inverse swaps first
        x, y, theta = y, x, 90.0 - theta
    if "h" in flip:
        x = WIDTH - x
    if "v" in flip:
        y = HEIGHT - y
    if flip.replace("t", "") in ("h", "v"):
        theta = -theta
    return torch.stack([x, y, w, h, torch.from_numpy(normalize_angle(theta.numpy())).to(x.dtype)], dim=-1)


def unviewed_boxes(boxes: torch.Tensor, flip: str) -> torch.Tensor:
    """Boxes (N, 4) seen in the view ``flip`` of an input HEIGHT x WIDTH, in the input."""
    if flip.endswith("t"):
        boxes = boxes[:, [1, 0, 3, 2]]
    mirror = flip.replace("t", "")
    return flip_boxes(boxes, mirror, HEIGHT, WIDTH) if mirror else boxes


def view_grid(grid: tuple[int, int], flip: str) -> tuple[int, int]:
    return (grid[1], grid[0]) if flip.endswith("t") else grid


def test_the_views_are_the_seven_symmetries_of_the_rectangle_besides_the_input() -> None:
    image = torch.arange(12.0).reshape(1, 1, 3, 4)
    views = [flip_images(image, flip) for flip in FLIPS]
    turned = [torch.rot90(image, k, dims=(-2, -1)) for k in (1, 2, 3)]
    assert MIRRORS == ("h", "v", "hv") and set(MIRRORS) < set(FLIPS) and len(FLIPS) == 7
    for expected in turned + [image.transpose(-2, -1), image.flip(-1), image.flip(-2)]:
        assert sum(v.shape == expected.shape and torch.equal(v, expected) for v in views) == 1
    assert not any(v.shape == image.shape and torch.equal(v, image) for v in views)


@pytest.mark.parametrize("flip", FLIPS)
@pytest.mark.parametrize("num_angles", [4, 6])
def test_unflipped_outputs_decode_to_the_mirror_of_the_flipped_decode(flip: str, num_angles: int) -> None:
    coder = GraspCoder(12.0, num_angles, 0.4)
    grid = (3, 5)  # not square: a transposed view's grid is (5, 3), as FCGN's of a transposed image
    rois = torch.tensor([[10.0, 20.0, 70.0, 50.0], [0.0, 0.0, WIDTH, HEIGHT]])
    mirror = flip_boxes(rois, flip, HEIGHT, WIDTH)
    anchors_count = grid[0] * grid[1] * num_angles
    generator = torch.Generator().manual_seed(0)
    logits = torch.randn(2, anchors_count, 2, generator=generator)
    deltas = 0.5 * torch.randn(2, anchors_count, 5, generator=generator)
    back_logits, back_deltas = unflip_head_output(logits, deltas, grid, flip)

    in_mirror = coder.decode(deltas, coder.anchors(mirror, view_grid(grid, flip)))
    unflipped = coder.decode(back_deltas, coder.anchors(rois, grid))
    # every anchor of the unflipped ROI decodes to the mirror image of its partner's grasp
    partner = unflip_head_output(torch.arange(anchors_count).float()[None, :, None].expand(2, -1, 2),
                                 torch.zeros_like(deltas), grid, flip)[0][..., 0].long()
    expected = unviewed_grasps(torch.gather(in_mirror, 1, partner[..., None].expand(-1, -1, 5)), flip)
    torch.testing.assert_close(unflipped[..., :4], expected[..., :4], rtol=1e-5, atol=1e-4)
    angle_gap = normalize_angle((unflipped[..., 4] - expected[..., 4]).numpy())
    assert abs(angle_gap).max() < 1e-3
    torch.testing.assert_close(back_logits, torch.gather(logits, 1, partner[..., None].expand(-1, -1, 2)))
    # every anchor has one partner
    assert torch.equal(partner.sort(dim=1).values, torch.arange(anchors_count).expand(2, -1))
    if not flip.endswith("t"):  # a mirror is its own inverse: the mapping twice gives the outputs back
        twice = unflip_head_output(back_logits, back_deltas, grid, flip)
        torch.testing.assert_close(twice[0], logits)
        torch.testing.assert_close(twice[1], deltas)


@pytest.mark.parametrize("flip", FLIPS)
def test_unflipped_box_deltas_decode_to_the_mirror_of_the_flipped_decode(flip: str) -> None:
    coder = BoxCoder((10.0, 10.0, 5.0, 5.0))
    proposals = torch.tensor([[10.0, 20.0, 70.0, 50.0], [3.0, 4.0, 30.0, 90.0]])
    logits = torch.randn(2, 3)
    regression = 0.3 * torch.randn(2, 12, generator=torch.Generator().manual_seed(1))
    in_mirror = coder.decode(regression, [flip_boxes(proposals, flip, HEIGHT, WIDTH)]).reshape(2, 3, 4)
    back_logits, back = unflip_box_output(logits, regression, flip)
    unflipped = coder.decode(back, [proposals]).reshape(2, 3, 4)
    assert back_logits is logits
    torch.testing.assert_close(unflipped, unviewed_boxes(in_mirror.reshape(-1, 4), flip).reshape(2, 3, 4))


def test_mirror_views_compute_each_flip_once() -> None:
    calls = []
    views = MirrorViews(lambda batch: calls.append(batch) or batch.sum(), torch.arange(6.0).reshape(1, 1, 2, 3))
    assert views.features("h") == views.features("h") == 15.0 and len(calls) == 1
    torch.testing.assert_close(calls[0], torch.tensor([[[[2.0, 1.0, 0.0], [5.0, 4.0, 3.0]]]]))
    assert torch.equal(views.mirrored([torch.tensor([[0.0, 0.0, 1.0, 2.0]])], "h")[0],
                       torch.tensor([[2.0, 0.0, 3.0, 2.0]]))


def test_flip_boxes_and_images_mirror_each_other() -> None:
    image = torch.zeros(1, 1, int(HEIGHT), int(WIDTH))
    image[..., 10:20, 30:50] = 1.0  # a box (30, 10, 50, 20) in continuous coordinates
    box = torch.tensor([[30.0, 10.0, 50.0, 20.0]])
    for flip in FLIPS:
        x1, y1, x2, y2 = (int(v) for v in flip_boxes(box, flip, HEIGHT, WIDTH)[0])
        mirrored = flip_images(image, flip)
        assert mirrored[..., y1:y2, x1:x2].min() == 1.0 and mirrored.sum() == image.sum()
        assert torch.equal(unviewed_boxes(flip_boxes(box, flip, HEIGHT, WIDTH), flip), box)


def test_flip_averaged_is_the_mean_of_the_views() -> None:
    grid = (1, 2)
    views = {None: (torch.ones(1, 4, 2), torch.zeros(1, 4, 5)), "hv": (3 * torch.ones(1, 4, 2), torch.ones(1, 4, 5))}
    unflip = partial(unflip_head_output, grid=grid)
    logits, deltas = flip_averaged(lambda flip: views[flip], unflip, ["hv"])
    torch.testing.assert_close(logits, 2 * torch.ones(1, 4, 2))
    torch.testing.assert_close(deltas[0, 0], torch.tensor([-0.5, -0.5, 0.5, 0.5, 0.5]))
    same = flip_averaged(lambda flip: views[flip], unflip, [])
    assert same[0] is views[None][0]


@pytest.mark.parametrize("kind", ["roigd", "cascade"])
def test_grasp_flips_change_only_the_grasps(kind: str, make_config, scenes) -> None:
    images, _ = scenes
    torch.manual_seed(0)
    plain = build_model(kind, 2, make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.0)).eval()
    flipped = build_model(kind, 2, make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.0,
                                               grasp_test_flips=("h", "v", "hv"))).eval()
    flipped.load_state_dict(plain.state_dict())
    with torch.no_grad():
        before, after = plain(images), flipped(images)
    moved = 0
    for a, b in zip(before, after):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(a[key], b[key])
        assert b["grasps"].shape[0] == a["grasps"].shape[0] and b["grasps"].shape[-1] == 5
        assert torch.isfinite(b["grasps"]).all() and ((b["grasp_scores"] >= 0) & (b["grasp_scores"] <= 1)).all()
        moved += int(a["grasps"].shape != b["grasps"].shape or not torch.equal(a["grasps"], b["grasps"]))
    assert moved > 0


@pytest.mark.parametrize("kind", ["roigd", "faster-rcnn", "cascade"])
def test_box_flips_move_the_objects_through_the_same_path(kind: str, make_config, scenes) -> None:
    images, _ = scenes
    torch.manual_seed(0)
    config = make_config(box_score_thresh=0.0, cascade_grasp_thresh=0.0)
    plain = build_model(kind, 2, config).eval()
    flipped = build_model(kind, 2, config.replace(box_test_flips=("h", "v"))).eval()
    flipped.load_state_dict(plain.state_dict())
    with torch.no_grad():
        before, after = plain(images), flipped(images)
        detector = plain.detector if kind == "cascade" else plain
        if kind != "roigd":  # the flip path with no flips is torchvision's own eval forward
            detector.config = config.replace(box_test_flips=())
            same = detector._flip_averaged(images)
            for a, b in zip(before, same):
                for key in ("boxes", "labels", "scores"):
                    torch.testing.assert_close(a[key], b[key])
    assert any(a["scores"].shape != b["scores"].shape or not torch.equal(a["scores"], b["scores"])
               for a, b in zip(before, after))
    for b in after:
        assert b["grasps"].shape[:1] == b["boxes"].shape[:1] and torch.isfinite(b["boxes"]).all()


def test_bad_flips_are_refused(make_config) -> None:
    for name in ("grasp_test_flips", "box_test_flips"):
        for bad in (("x",), ("h", "h"), "h"):
            with pytest.raises(UsageError, match=name):
                make_config(**{name: bad})
    config = make_config(grasp_test_flips=("v", "hv"))
    assert type(config).from_dict(config.to_dict()) == config


def _view_image(image: torch.Tensor, flip: str) -> torch.Tensor:
    return flip_images(image[None], flip)[0]


def _assert_same_grasps(seen: torch.Tensor, expected: torch.Tensor) -> None:
    torch.testing.assert_close(seen[..., :4], expected[..., :4], rtol=1e-4, atol=1e-3)
    assert abs(normalize_angle((seen[..., 4] - expected[..., 4]).numpy())).max() < 1e-2


def test_fcgn_averaged_over_all_views_is_exactly_symmetric(make_config) -> None:
    # averaging over the whole group of views makes the result equivariant by construction, whatever the
    # weights: FCGN on any view of an image finds that view of its grasps (a 96 x 128 input, not resized or padded)
    torch.manual_seed(0)
    model = build_model("fcgn", 1, make_config(grasp_test_flips=FLIPS, fcgn_top_k=5)).eval()
    image = torch.rand(3, int(HEIGHT), int(WIDTH), generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        base = model.all_grasps([image])[0]
        for flip in FLIPS:
            seen = model.all_grasps([_view_image(image, flip)])[0]
            torch.testing.assert_close(seen.scores, base.scores, rtol=1e-4, atol=1e-5)
            _assert_same_grasps(unviewed_grasps(seen.grasps, flip), base.grasps)


@pytest.mark.parametrize("grid", [None, 10])
def test_roigd_grasps_averaged_over_all_views_are_exactly_symmetric(make_config, grid: int | None) -> None:
    # the same for ROI-GD's grasp head on given object boxes (its objects come from the input alone), also on a
    # grid of its own (grasp_grid)
    torch.manual_seed(0)
    model = build_model("roigd", 3, make_config(grasp_test_flips=FLIPS, grasp_grid=grid)).eval()
    image = torch.rand(3, int(HEIGHT), int(WIDTH), generator=torch.Generator().manual_seed(4))
    boxes = torch.tensor([[10.0, 20.0, 70.0, 50.0], [60.0, 8.0, 120.0, 90.0]])

    def grasps(img: torch.Tensor, objects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        image_list, _ = model.transform([img])
        batch = image_list.tensors
        assert tuple(batch.shape[-2:]) == tuple(img.shape[-2:])  # neither resized nor padded
        features = {FEATURE_NAME: model.backbone(batch)}
        pooled = model.roi_heads.box_roi_pool(features, [objects], image_list.image_sizes)
        found = Detections(boxes=objects, labels=torch.ones(2, dtype=torch.int64), scores=torch.ones(2),
                           roi_index=torch.arange(2))
        out = model._attach_grasps(features, MirrorViews(model.backbone, batch), pooled, [objects], [found],
                                   image_list.image_sizes)[0]
        return out["grasps"], out["grasp_scores"]

    with torch.no_grad():
        base, base_scores = grasps(image, boxes)
        for flip in FLIPS:
            seen, scores = grasps(_view_image(image, flip), flip_boxes(boxes, flip, HEIGHT, WIDTH))
            torch.testing.assert_close(scores, base_scores, rtol=1e-4, atol=1e-5)
            _assert_same_grasps(unviewed_grasps(seen, flip), base)


def test_transposed_views_need_an_even_number_of_angles(make_config) -> None:
    with pytest.raises(UsageError, match="even grasp_angles"):
        make_config(grasp_angles=3, grasp_test_flips=("h", "t"))
    assert make_config(grasp_angles=3, grasp_test_flips=MIRRORS).grasp_test_flips == MIRRORS
