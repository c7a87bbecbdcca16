"""Grasp targets: anchor positive rule, clamping, means, own-object pairs, hard negatives, losses."""

from __future__ import annotations

import numpy as np
import torch

from roigd.model.grasp_coder import GraspCoder
from roigd.model.grasp_targets import assign_grasp_targets, grasp_losses, mine_hard_negatives, ranking_loss
from roigd.model.roigd_net import foreground_grasp_pairs

CODER = GraspCoder(anchor_size=12, num_angles=4, target_std=0.4)
ROI = torch.tensor([[0.0, 0.0, 70.0, 70.0]])  # 7 x 7 cells of 10 px
GRID = (7, 7)


def _index(row: int, col: int, angle: int) -> int:
    return (row * 7 + col) * 4 + angle


def _assign(grasps: list[list[float]], rois: torch.Tensor = ROI, pair_roi: list[int] | None = None):
    g = torch.tensor(grasps, dtype=torch.float32).reshape(-1, 5)
    pairs = torch.tensor(pair_roi if pair_roi is not None else [0] * g.shape[0], dtype=torch.long)
    return assign_grasp_targets(CODER, rois, GRID, g, pairs, positive_angle=22.5)


def test_positive_is_the_cell_of_the_centre_and_the_close_angle() -> None:
    t = _assign([[25.0, 35.0, 20.0, 8.0, 30.0]])
    assert t.positive.shape == (1, 196)
    assert torch.nonzero(t.positive[0]).flatten().tolist() == [_index(3, 2, 2)]
    anchor = CODER.anchors(ROI, GRID)[0, _index(3, 2, 2)]
    expected = CODER.encode(torch.tensor([25.0, 35.0, 20.0, 8.0, 30.0]), anchor)
    torch.testing.assert_close(t.deltas[0, _index(3, 2, 2)], expected)
    assert torch.all(t.deltas[0, ~t.positive[0]] == 0)


def test_angle_rule_wraps_at_90() -> None:
    t = _assign([[5.0, 5.0, 20.0, 8.0, -90.0]])
    # -90 is 22.5 degrees from both -67.5 and 67.5 (mod 180)
    assert sorted(torch.nonzero(t.positive[0]).flatten().tolist()) == [_index(0, 0, 0), _index(0, 0, 3)]


def test_centres_outside_the_roi_are_clamped_into_it() -> None:
    t = _assign([[100.0, 35.0, 20.0, 8.0, 0.0]])
    positives = torch.nonzero(t.positive[0]).flatten().tolist()
    assert positives == [_index(3, 6, 1), _index(3, 6, 2)]  # last column; 0 is 22.5 from -22.5 and 22.5
    anchor = CODER.anchors(ROI, GRID)[0, _index(3, 6, 1)]
    clamped = torch.tensor([70.0, 35.0, 20.0, 8.0, 0.0])
    torch.testing.assert_close(t.deltas[0, _index(3, 6, 1)], CODER.encode(clamped, anchor))


def test_several_matches_regress_to_the_mean() -> None:
    a, b = [22.0, 31.0, 20.0, 8.0, 10.0], [28.0, 38.0, 30.0, 6.0, 40.0]
    t = _assign([a, b])
    i = _index(3, 2, 2)
    anchor = CODER.anchors(ROI, GRID)[0, i]
    mean = (CODER.encode(torch.tensor(a), anchor) + CODER.encode(torch.tensor(b), anchor)) / 2
    torch.testing.assert_close(t.deltas[0, i], mean)


def test_pairs_are_per_roi() -> None:
    rois = torch.tensor([[0.0, 0.0, 70.0, 70.0], [100.0, 0.0, 170.0, 70.0]])
    t = _assign([[25.0, 35.0, 20.0, 8.0, 30.0]], rois=rois, pair_roi=[1])
    assert not t.positive[0].any()
    # clamped into ROI 1: x = 100 -> first column
    assert torch.nonzero(t.positive[1]).flatten().tolist() == [_index(3, 0, 2)]


def test_neighbouring_objects_grasps_are_not_targets_of_an_roi() -> None:
    boxes = torch.tensor([[0.0, 0.0, 70.0, 70.0], [40.0, 40.0, 90.0, 90.0]])
    # object 1's grasp lies inside object 0's box (and ROI)
    grasps = torch.tensor([[20.0, 20.0, 20.0, 8.0, 0.0], [50.0, 50.0, 20.0, 8.0, 45.0]])
    target = {"boxes": boxes, "labels": torch.tensor([1, 1]), "grasps": grasps, "grasp_owner": torch.tensor([0, 1])}
    proposals = [torch.tensor([[0.0, 0.0, 70.0, 70.0], [1.0, 1.0, 69.0, 69.0], [40.0, 40.0, 90.0, 90.0],
                               [120.0, 0.0, 150.0, 30.0]])]
    matched = [torch.tensor([0, 0, 1, 0])]
    labels = [torch.tensor([1, 1, 1, 0])]  # the last ROI is background
    rois, pos, pair_roi, pair_grasps = foreground_grasp_pairs(proposals, matched, labels, [target])
    assert pos.tolist() == [0, 1, 2]
    assert pair_roi.tolist() == [0, 1, 2]
    torch.testing.assert_close(pair_grasps, grasps[[0, 0, 1]])
    t = assign_grasp_targets(CODER, rois, GRID, pair_grasps, pair_roi, 22.5)
    # ROI 0 has exactly the anchors of object 0's grasp: (2, 2) cell, nothing at object 1's (5, 5)
    assert set(torch.nonzero(t.positive[0]).flatten().tolist()) == {_index(2, 2, 1), _index(2, 2, 2)}


def test_pairs_use_each_images_own_objects() -> None:
    boxes = torch.tensor([[0.0, 0.0, 50.0, 50.0]])
    t0 = {"boxes": boxes, "labels": torch.tensor([1]), "grasps": torch.tensor([[10.0, 10, 10, 5, 0]]),
          "grasp_owner": torch.tensor([0])}
    t1 = {"boxes": boxes, "labels": torch.tensor([1]), "grasps": torch.tensor([[30.0, 30, 10, 5, 0]]),
          "grasp_owner": torch.tensor([0])}
    proposals = [boxes.clone(), boxes.clone()]
    _, _, pair_roi, pair_grasps = foreground_grasp_pairs(proposals, [torch.tensor([0])] * 2,
                                                         [torch.tensor([1])] * 2, [t0, t1])
    assert pair_roi.tolist() == [0, 1]
    torch.testing.assert_close(pair_grasps[:, 0], torch.tensor([10.0, 30.0]))


def test_hard_negative_mining_takes_three_per_positive_by_loss() -> None:
    losses = torch.tensor([[0.1, 5.0, 0.3, 0.9, 0.8, 0.7, 0.2, 0.6, 0.05, 0.4]])
    positive = torch.zeros(1, 10, dtype=torch.bool)
    positive[0, 1] = True  # the highest loss is a positive: not a negative
    mined = mine_hard_negatives(losses, positive, ratio=3.0)
    assert torch.nonzero(mined[0]).flatten().tolist() == [3, 4, 5]


def test_no_positive_gives_exact_zero_loss_with_gradients() -> None:
    logits = torch.randn(2, 196, 2, requires_grad=True)
    deltas = torch.randn(2, 196, 5, requires_grad=True)
    t = _assign([], rois=ROI.repeat(2, 1))
    losses = grasp_losses(logits, deltas, t, negative_ratio=3.0, reg_weight=10.0)
    assert losses["loss_grasp_cls"].item() == 0.0 and losses["loss_grasp_reg"].item() == 0.0
    (losses["loss_grasp_cls"] + losses["loss_grasp_reg"]).backward()
    assert logits.grad is not None and torch.all(logits.grad == 0)


def test_loss_averages_only_rois_with_positives() -> None:
    logits = torch.zeros(2, 196, 2)
    deltas = torch.zeros(2, 196, 5)
    t = _assign([[25.0, 35.0, 20.0, 8.0, 30.0]], rois=ROI.repeat(2, 1), pair_roi=[0])
    losses = grasp_losses(logits, deltas, t, negative_ratio=3.0, reg_weight=10.0)
    # one positive + 3 negatives, all with CE log(2): the ROI without grasps does not dilute it
    torch.testing.assert_close(losses["loss_grasp_cls"], torch.log(torch.tensor(2.0)))
    target = t.deltas[0, _index(3, 2, 2)]
    reg = torch.nn.functional.smooth_l1_loss(torch.zeros(5), target, reduction="sum")
    torch.testing.assert_close(losses["loss_grasp_reg"], 10.0 * reg / 4)


def _assign_near(grasps: list[list[float]], rois: torch.Tensor = ROI, pair_roi: list[int] | None = None):
    g = torch.tensor(grasps, dtype=torch.float32).reshape(-1, 5)
    pairs = torch.tensor(pair_roi if pair_roi is not None else [0] * g.shape[0], dtype=torch.long)
    return assign_grasp_targets(CODER, rois, GRID, g, pairs, positive_angle=22.5, near_correct=True)


def test_without_the_ignore_zone_nothing_is_ignored() -> None:
    assert not _assign([[35.0, 35.0, 30.0, 15.0, 0.0]]).ignore.any()


def test_ignore_zone_reaches_along_the_opening_not_across_it() -> None:
    t = _assign_near([[35.0, 35.0, 30.0, 15.0, 0.0]])
    # 10 px along w (30 px): overlap 2/3 > 0.4; 10 px along h (15 px): 1/3 < 0.4
    ignored = sorted(torch.nonzero(t.ignore[0]).flatten().tolist())
    assert ignored == sorted([_index(3, 2, 1), _index(3, 2, 2), _index(3, 4, 1), _index(3, 4, 2)])
    assert not (t.ignore & t.positive).any()
    turned = _assign_near([[35.0, 35.0, 30.0, 15.0, 90.0]])
    ignored = sorted(torch.nonzero(turned.ignore[0]).flatten().tolist())
    assert ignored == sorted([_index(2, 3, 0), _index(2, 3, 3), _index(4, 3, 0), _index(4, 3, 3)])


def test_ignore_zone_is_the_rectangle_metric_at_the_anchor() -> None:
    """Cross-check against the exact polygon IoU of roigd.geometry on random grasps."""
    from roigd.geometry import RECT_METRIC_ANGLE, angle_difference, rotated_iou

    gen = torch.Generator().manual_seed(0)
    anchors = CODER.anchors(ROI, GRID)[0].double().numpy()
    for _ in range(20):
        x, y = (torch.rand(2, generator=gen) * 70).tolist()
        w, h = (10 + torch.rand(2, generator=gen) * 30).tolist()
        theta = float(torch.rand(1, generator=gen) * 180 - 90)
        t = _assign_near([[x, y, w, h, theta]])
        moved = anchors.copy()
        moved[:, 2:5] = [w, h, theta]
        iou = rotated_iou(moved, np.array([[x, y, w, h, theta]])).ravel()
        expected = (iou > 0.25) & (angle_difference(anchors[:, 4], theta) < RECT_METRIC_ANGLE)
        positive = t.positive[0].numpy()
        assert expected.any()
        np.testing.assert_array_equal(t.ignore[0].numpy(), expected & ~positive)


def test_ignore_zone_belongs_to_the_roi_of_the_grasp() -> None:
    rois = torch.cat([ROI, ROI])
    t = _assign_near([[35.0, 35.0, 30.0, 15.0, 0.0]], rois=rois, pair_roi=[1])
    assert not t.ignore[0].any() and t.ignore[1].any()


def test_ignored_anchors_are_never_mined() -> None:
    t = _assign_near([[35.0, 35.0, 30.0, 15.0, 0.0]])
    losses = torch.zeros(1, 196)
    losses[t.ignore] = 10.0
    losses[0, _index(0, 0, 0)] = 1.0
    mined = mine_hard_negatives(losses, t.positive, 3.0, t.ignore)
    assert int(mined.sum()) == 6 and not (mined & t.ignore).any()
    assert bool(mined[0, _index(0, 0, 0)])


def _assign_zone(grasps: list[list[float]], rois: torch.Tensor = ROI, pair_roi: list[int] | None = None,
                 positive_iou: float = 0.4, near_correct: bool = False):
    g = torch.tensor(grasps, dtype=torch.float32).reshape(-1, 5)
    pairs = torch.tensor(pair_roi if pair_roi is not None else [0] * g.shape[0], dtype=torch.long)
    return assign_grasp_targets(CODER, rois, GRID, g, pairs, positive_angle=22.5, near_correct=near_correct,
                                positive_iou=positive_iou)


def test_positive_zone_adds_the_cells_along_the_opening() -> None:
    grasp = [35.0, 35.0, 40.0, 10.0, 10.0]
    paper = _assign([grasp])
    zoned = _assign_zone([grasp])
    assert torch.nonzero(paper.positive[0]).flatten().tolist() == [_index(3, 3, 2)]
    # the cells 10 px left and right: overlap (1 - 10 cos10 / 40)(1 - 10 sin10 / 10) = 0.62 >= 0.571 (IoU 0.4);
    # 20 px away: (1 - 0.49)(1 - 0.35) = 0.33; 10 px up or down: (1 - 0.04)(1 - 0.98) = 0.01
    added = sorted(torch.nonzero(zoned.positive[0] & ~paper.positive[0]).flatten().tolist())
    assert added == [_index(3, 2, 2), _index(3, 4, 2)]
    anchors = CODER.anchors(ROI, GRID)[0]
    for i in added:
        torch.testing.assert_close(zoned.deltas[0, i], CODER.encode(torch.tensor(grasp), anchors[i]))
    # the cell-rule positive keeps the paper's target
    torch.testing.assert_close(zoned.deltas[0, _index(3, 3, 2)], paper.deltas[0, _index(3, 3, 2)])


def test_positive_zone_is_the_rectangle_iou_at_the_anchor() -> None:
    """Cross-check against the exact polygon IoU of roigd.geometry on random grasps."""
    from roigd.geometry import angle_difference, rotated_iou

    gen = torch.Generator().manual_seed(1)
    anchors = CODER.anchors(ROI, GRID)[0].double().numpy()
    checked = 0
    for _ in range(20):
        x, y = (5 + torch.rand(2, generator=gen) * 60).tolist()
        w, h = (10 + torch.rand(2, generator=gen) * 40).tolist()
        theta = float(torch.rand(1, generator=gen) * 180 - 90)
        grasp = [x, y, w, h, theta]
        paper, zoned = _assign([grasp]), _assign_zone([grasp], positive_iou=0.4)
        moved = anchors.copy()
        moved[:, 2:5] = [w, h, theta]
        iou = rotated_iou(moved, np.array([grasp])).ravel()
        in_zone = (iou >= 0.4 - 1e-6) & (angle_difference(anchors[:, 4], theta) <= 22.5 + 1e-6)
        cell = paper.positive[0].numpy()
        np.testing.assert_array_equal(zoned.positive[0].numpy(), cell | in_zone)
        checked += int((in_zone & ~cell).sum())
    assert checked > 0


def test_positive_zone_takes_the_grasp_of_the_largest_overlap() -> None:
    near, far = [33.0, 35.0, 40.0, 10.0, 0.0], [52.0, 35.0, 40.0, 10.0, 0.0]
    t = _assign_zone([near, far])
    anchors = CODER.anchors(ROI, GRID)[0]
    i = _index(3, 4, 1)  # centre x = 45: overlap 0.70 with near (12 px), 0.825 with far (7 px, its cell is column 5)
    assert t.positive[0, i]
    torch.testing.assert_close(t.deltas[0, i], CODER.encode(torch.tensor(far), anchors[i]))


def test_positive_zone_belongs_to_the_roi_of_the_grasp_and_leaves_the_rest_ignored() -> None:
    rois = torch.cat([ROI, ROI])
    t = _assign_zone([[35.0, 35.0, 40.0, 10.0, 0.0]], rois=rois, pair_roi=[1], near_correct=True)
    assert not t.positive[0].any() and t.positive[1].sum() > 2
    assert not (t.ignore & t.positive).any() and t.ignore[1].any()
    strict = _assign_zone([[35.0, 35.0, 40.0, 10.0, 0.0]], rois=rois, pair_roi=[1], positive_iou=1.0)
    assert torch.equal(strict.positive, _assign([[35.0, 35.0, 40.0, 10.0, 0.0]], rois=rois, pair_roi=[1]).positive)


def test_ranking_loss_is_the_softmax_share_of_the_positives() -> None:
    logits = torch.zeros(2, 4, 2)
    logits[0, :, 1] = torch.tensor([2.0, 0.0, 1.0, 5.0])  # log-odds 2, 0, 1, 5
    logits[1, :, 1] = torch.tensor([9.0, 0.0, 0.0, 0.0])
    positive = torch.tensor([[True, False, False, False], [True, False, False, False]])
    ignore = torch.tensor([[False, False, False, True], [False, False, False, False]])
    loss = ranking_loss(logits, positive, ignore)
    # ROI 0: the ignored anchor (log-odds 5) takes no part: -log(e^2 / (e^2 + e^0 + e^1))
    expected = -np.log(np.exp(2) / (np.exp(2) + 1 + np.exp(1)))
    assert abs(loss[0].item() - expected) < 1e-5
    assert 0.0 < loss[1].item() < 1e-3  # a positive far above the rest costs almost nothing


def test_rank_weight_adds_a_named_loss_only_when_asked_and_is_zero_without_positives() -> None:
    t = _assign([[25.0, 35.0, 20.0, 8.0, 30.0]])
    logits = torch.randn(1, 196, 2, requires_grad=True)
    deltas = torch.randn(1, 196, 5)
    assert set(grasp_losses(logits, deltas, t, 3.0, 10.0)) == {"loss_grasp_cls", "loss_grasp_reg"}
    ranked = grasp_losses(logits, deltas, t, 3.0, 10.0, rank_weight=0.5)
    expected = 0.5 * ranking_loss(logits, t.positive, t.ignore).mean()
    torch.testing.assert_close(ranked["loss_grasp_rank"], expected)
    ranked["loss_grasp_rank"].backward()
    assert logits.grad[0, _index(3, 2, 2), 1] < 0  # raising the positive's score lowers the loss
    empty = grasp_losses(logits, deltas, _assign([]), 3.0, 10.0, rank_weight=0.5)
    assert empty["loss_grasp_rank"].item() == 0.0


def test_the_distillation_loss_is_zero_only_for_the_teacher_outputs():
    from roigd.model.distill import distillation_loss
    torch.manual_seed(0)
    logits, deltas = torch.randn(3, 8, 2), torch.randn(3, 8, 5)
    same = distillation_loss(logits, deltas, logits, deltas, reg_weight=10.0)
    entropy = -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1).mean()
    torch.testing.assert_close(same, entropy)  # soft cross-entropy of p with itself: p's entropy, no reg term
    student = logits.clone().requires_grad_(True)
    moved = distillation_loss(student, deltas + 1.0, logits, deltas, reg_weight=10.0)
    assert float(moved.detach()) > float(same)
    moved.backward()
    assert torch.isfinite(student.grad).all()
    empty = distillation_loss(torch.zeros(0, 8, 2), torch.zeros(0, 8, 5), torch.zeros(0, 8, 2),
                              torch.zeros(0, 8, 5), reg_weight=10.0)
    assert float(empty) == 0.0
