"""ROI votes: each anchor's class logits averaged with other ROIs' at the same place; positions stay the own ROI's."""

from __future__ import annotations

import pytest
import torch

import roigd.model.roigd_net as roigd_net
from roigd.errors import UsageError
from roigd.model.factory import build_model
from roigd.model.grasp_coder import GraspCoder
from roigd.model.roi_votes import vote_rois, voted_logits

GRID = (3, 4)
K = 2
CODER = GraspCoder(12.0, K, 0.4)


def test_the_box_votes_first_then_the_proposals_closest_to_it() -> None:
    proposals = torch.tensor([[0.0, 0.0, 10.0, 10.0],   # own proposal of detection 0
                              [1.0, 0.0, 11.0, 10.0],   # IoU 0.82 with its box
                              [0.0, 0.0, 10.0, 12.0],   # IoU 0.83
                              [50.0, 50.0, 60.0, 60.0],  # far away: IoU 0
                              [48.0, 50.0, 60.0, 60.0]])
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0]])
    rois, real = vote_rois(boxes, torch.tensor([0, 4]), proposals, others=3, min_iou=0.5)
    assert rois.shape == (2, 3, 4)
    torch.testing.assert_close(rois[0], torch.stack([boxes[0], proposals[2], proposals[1]]))
    assert real[0].tolist() == [True, True, True]
    torch.testing.assert_close(rois[1, :2], torch.stack([boxes[1], proposals[3]]))
    assert real[1].tolist() == [True, True, False]  # the third best overlaps it by 0: padded, not real
    torch.testing.assert_close(rois[1, 2], proposals[4])
    many, real_many = vote_rois(boxes, torch.tensor([0, 4]), proposals, others=7, min_iou=0.0)
    assert many.shape == (2, 7, 4) and real_many.sum(1).tolist() == [5, 5]  # the box and the four other proposals
    # the grasp head's own ROI the box: its proposal votes first, the others as before
    own_box, real_own_box = vote_rois(boxes, torch.tensor([0, 4]), proposals, others=3, min_iou=0.5, box_is_own=True)
    torch.testing.assert_close(own_box[1, 0], proposals[4])
    torch.testing.assert_close(own_box[:, 1:], rois[:, 1:])
    assert torch.equal(real_own_box, real)


def _logits(rois: int, generator: torch.Generator) -> torch.Tensor:
    return torch.randn(rois, GRID[0] * GRID[1] * K, 2, generator=generator)


def test_the_same_roi_with_the_same_logits_changes_nothing_and_unreal_rois_abstain() -> None:
    gen = torch.Generator().manual_seed(0)
    own = _logits(2, gen)
    rois = torch.tensor([[0.0, 0.0, 40.0, 30.0], [10.0, 5.0, 30.0, 35.0]])
    anchors = CODER.anchors(rois, GRID)
    yes, no = torch.ones(2, 1, dtype=torch.bool), torch.zeros(2, 1, dtype=torch.bool)
    same = voted_logits(own, anchors, own[:, None], rois[:, None], yes, GRID)
    torch.testing.assert_close(same, own)
    other = _logits(2, gen)[:, None]
    unreal = voted_logits(own, anchors, other, rois[:, None], no, GRID)
    torch.testing.assert_close(unreal, own)
    far = voted_logits(own, anchors, other, rois[:, None] + 100.0, yes, GRID)
    torch.testing.assert_close(far, own)


def test_a_vote_comes_from_the_cell_that_holds_the_anchor_centre_at_the_same_angle() -> None:
    # the other ROI is the own one moved right by one cell: own cell (r, c) lies in its cell (r, c - 1);
    # the own first column lies outside it and keeps its logits
    gen = torch.Generator().manual_seed(1)
    gh, gw = GRID
    own, other = _logits(1, gen), _logits(1, gen)
    roi = torch.tensor([[0.0, 0.0, 40.0, 30.0]])
    moved = roi + torch.tensor([10.0, 0.0, 10.0, 0.0])
    real = torch.ones(1, 1, dtype=torch.bool)
    out = voted_logits(own, CODER.anchors(roi, GRID), other[:, None], moved[:, None], real, GRID)
    own_cells, other_cells, out_cells = (t.reshape(gh, gw, K, 2) for t in (own[0], other[0], out[0]))
    torch.testing.assert_close(out_cells[:, 0], own_cells[:, 0])
    torch.testing.assert_close(out_cells[:, 1:], (own_cells[:, 1:] + other_cells[:, :-1]) / 2)


def test_the_anchor_order_is_the_coders() -> None:
    # voted_logits finds each anchor's angle from its index: it must be GraspCoder's (cell row, column, angle) order
    roi = torch.tensor([[3.0, 7.0, 43.0, 37.0]])
    anchors = CODER.anchors(roi, GRID)[0]
    gen = torch.Generator().manual_seed(2)
    own = _logits(1, gen)
    for anchor in (0, 5, 13, anchors.shape[0] - 1):
        x, y = anchors[anchor, :2]
        tiny = torch.tensor([[x - 0.1, y - 0.1, x + 0.1, y + 0.1]])  # one ROI around this anchor's centre only
        other = torch.full((1, 1, anchors.shape[0], 2), 0.0)
        other[0, 0, :, 1] = 100.0
        out = voted_logits(own, anchors[None], other, tiny[:, None], torch.ones(1, 1, dtype=torch.bool), GRID)
        changed = (out != own).any(-1)[0]
        same_cell = torch.arange(anchors.shape[0]) // K == anchor // K
        assert changed.tolist() == same_cell.tolist()


def _run(model, image):
    with torch.no_grad():
        return model([image])[0]


def _plain_and_voted(make_config, rois: int, **config):
    """The same random network without and with ROI votes of ``rois`` ROIs, and a random image."""
    torch.manual_seed(0)
    base = make_config(box_score_thresh=0.0, **config)
    plain = build_model("roigd", 3, base).eval()
    voted = build_model("roigd", 3, base.replace(grasp_test_rois=rois)).eval()
    voted.load_state_dict(plain.state_dict())
    return plain, voted, torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(3))


def test_the_network_pools_each_detections_own_votes(make_config, monkeypatch) -> None:
    # every detection's votes are its own proposal again: the logits, so the grasps, must be exactly those
    # without votes (votes mixed up between detections or images would change them)
    plain, voted, image = _plain_and_voted(make_config, 3)
    expected = _run(plain, image)
    assert expected["boxes"].shape[0] >= 2

    def own_proposal(boxes, roi_index, proposals, others, min_iou, box_is_own):
        return proposals[roi_index][:, None].expand(-1, others, -1), torch.ones(len(boxes), others, dtype=torch.bool)

    monkeypatch.setattr(roigd_net, "vote_rois", own_proposal)
    same = _run(voted, image)
    for key in expected:
        torch.testing.assert_close(same[key], expected[key])
    monkeypatch.undo()
    real = _run(voted, image)
    torch.testing.assert_close(real["boxes"], expected["boxes"])
    assert not torch.equal(real["grasp_scores"], expected["grasp_scores"])


def test_padding_alone_changes_nothing_and_the_head_skips_it(make_config, monkeypatch) -> None:
    # a detection with no real other ROI keeps its own logits; the head runs on no ROI of the padding
    plain, voted, image = _plain_and_voted(make_config, 3)
    expected = _run(plain, image)

    def padding_only(boxes, roi_index, proposals, others, min_iou, box_is_own):
        return proposals[roi_index][:, None].expand(-1, others, -1), torch.zeros(len(boxes), others, dtype=torch.bool)

    monkeypatch.setattr(roigd_net, "vote_rois", padding_only)
    seen: list[int] = []
    voted.grasp_head.register_forward_hook(lambda module, args, out: seen.append(args[0].shape[0]))
    same = _run(voted, image)
    for key in expected:
        torch.testing.assert_close(same[key], expected[key])
    assert seen == [expected["boxes"].shape[0], 0]


@pytest.mark.parametrize("own_roi", ["proposal", "box"])
def test_votes_only_reorder_the_own_rois_grasps(make_config, own_roi: str) -> None:
    # with every anchor decoded, the grasps with votes are those without, in another order
    plain, voted, image = _plain_and_voted(make_config, 4, grasp_top_k=7 * 7 * 4, grasp_test_roi=own_roi)
    expected, got = _run(plain, image), _run(voted, image)
    key = lambda g: tuple(round(v, 3) for v in g.tolist())  # noqa: E731
    for a, b in zip(expected["grasps"], got["grasps"]):
        assert sorted(map(key, a)) == sorted(map(key, b))


def test_the_grasp_head_on_the_refined_box(make_config) -> None:
    # grasp_test_roi="box": the head sees each detection's refined box; with the object head's box deltas zero
    # that box is the proposal itself, so the grasps must be exactly the proposal's
    plain, boxed, image = _plain_and_voted(make_config, 1)
    boxed.config = boxed.config.replace(grasp_test_roi="box")
    expected, got = _run(plain, image), _run(boxed, image)
    torch.testing.assert_close(got["boxes"], expected["boxes"])
    assert not torch.allclose(got["grasps"], expected["grasps"])
    for model in (plain, boxed):
        torch.nn.init.zeros_(model.roi_heads.box_predictor.bbox_pred.weight)
        torch.nn.init.zeros_(model.roi_heads.box_predictor.bbox_pred.bias)
    expected, got = _run(plain, image), _run(boxed, image)
    assert expected["boxes"].shape[0] >= 2
    for key in expected:
        torch.testing.assert_close(got[key], expected[key])


def test_the_config_refuses_bad_votes(make_config) -> None:
    with pytest.raises(UsageError, match="grasp_test_rois must be >= 1"):
        make_config(grasp_test_rois=0)
    with pytest.raises(UsageError, match="grasp_vote_iou must be in"):
        make_config(grasp_vote_iou=1.5)
    with pytest.raises(UsageError, match="grasp_test_roi"):
        make_config(grasp_test_roi="image")
