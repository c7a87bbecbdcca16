"""Grasp training targets, online hard-negative mining and the grasp loss.

Shape shorthand: R ROIs (or whole images for FCGN), gh x gw cells per ROI,
k angles, A = gh * gw * k anchors per ROI (order of
:mod:`roigd.model.grasp_coder`), P (ROI, grasp) pairs.

Rules (``docs/method.md``, Training targets):

- The caller pairs each ROI only with the grasps of the object it was matched
  to (``pair_roi``): grasps of other objects never become targets, even when
  they lie inside the ROI.
- Grasp centres are clamped into their ROI; the grasp is then a target of the
  anchors of the cell holding its centre (a centre on a cell border goes to
  the cell right of / below it) whose angle differs from it by at most
  ``positive_angle`` degrees modulo 180 (90/k by default).
- An anchor matched by several grasps regresses to the mean of their encoded
  targets.
- Negatives: per ROI, the ``negative_ratio`` x (number of positives)
  non-positive anchors with the highest classification loss; other anchors
  are ignored. An ROI with no positive anchor (an object without grasps) adds
  no grasp loss.
- Optional ignore zone (``near_correct``; not in the paper): a non-positive
  anchor that already stands where a correct grasp would be, is never a
  negative. "Correct" is the rectangle metric's: angle within
  ``RECT_METRIC_ANGLE`` of one of the ROI's own grasps g, and a rectangle of
  g's size at the anchor's centre overlapping g with IoU above
  ``RECT_METRIC_IOU`` (for a shift (u, v) along g's w and h sides that is
  (1 - |u|/w)(1 - |v|/h) > 2 t / (1 + t), t the IoU threshold). Without it
  the cell beside a positive, whose pooled features are nearly the same
  (a 60 px ROI spans 4 stride-16 feature pixels, 7 cells), is the hardest
  negative, and the classifier's scores cannot separate right from wrong.
- Optional positive zone (``positive_iou``; not in the paper): an anchor that
  is not positive by the cell rule becomes positive for one of its ROI's own
  grasps g when its angle is within ``positive_angle`` of g's and a rectangle
  of g's size at the anchor's centre overlaps g with IoU >= ``positive_iou``
  (the same closed form); among several such grasps it regresses to the one
  of the largest overlap. The paper's single positive cell per grasp leaves
  the regressor untrained on the anchors around it, whose scores are as high;
  the zone trains those anchors to score high *and* to regress onto the grasp
  (as centre sampling does for object detectors). Cell-rule positives keep
  the paper's targets.
- Optional ranking loss (``rank_weight`` > 0; not in the paper): at test time
  an object gets the grasp of its highest-scoring anchor, so per ROI with
  positives ``-log`` of the share of the softmax over the ROI's anchors (of
  the graspable log-odds) that falls on positives; ignore-zone anchors take
  no part. Zero when the positives outscore every other anchor by far.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from roigd.geometry import RECT_METRIC_ANGLE, RECT_METRIC_IOU
from roigd.model.grasp_coder import GraspCoder, normalize_angle


@dataclass
class GraspTargets:
    """Per-anchor targets of R ROIs.

    positive: (R, A) bool, anchors with at least one matched grasp.
    deltas: (R, A, 5) mean encoded targets (zero where not positive).
    ignore: (R, A) bool, non-positive anchors that may not be negatives
        (the ``near_correct`` zone; all False without it).
    """

    positive: Tensor
    deltas: Tensor
    ignore: Tensor


def assign_grasp_targets(coder: GraspCoder, rois: Tensor, grid: tuple[int, int], grasps: Tensor,
                         pair_roi: Tensor, positive_angle: float, near_correct: bool = False,
                         positive_iou: float | None = None) -> GraspTargets:
    """Targets for ROIs (R, 4) px from grasps (P, 5) paired to ROIs by ``pair_roi`` (P,).

    ``near_correct`` adds the ignore zone, ``positive_iou`` (in (0, 1]) the
    positive zone of the module docstring.
    """
    gh, gw = grid
    k = coder.num_angles
    num_rois, num_anchors = rois.shape[0], gh * gw * k
    deltas = rois.new_zeros((num_rois * num_anchors, 5))
    counts = rois.new_zeros((num_rois * num_anchors,))
    near = None
    if grasps.shape[0] > 0:
        anchors = coder.anchors(rois, grid)
        centres = clamp_centres(grasps, rois[pair_roi])
        anchor_index, pair_index = _matching_anchors(coder, rois, grid, centres, pair_roi, positive_angle)
        flat_anchors = anchors.reshape(-1, 5)[anchor_index]
        deltas = deltas.index_add(0, anchor_index, coder.encode(centres[pair_index], flat_anchors))
        counts = counts.index_add(0, anchor_index, torch.ones_like(anchor_index, dtype=counts.dtype))
        if near_correct or positive_iou is not None:
            overlap, angle_gap = anchor_overlaps(anchors, centres, pair_roi)
        if positive_iou is not None:
            zone_index, zone_pair = _zone_matches(overlap, angle_gap, pair_roi, counts.view(num_rois, num_anchors) > 0,
                                                  positive_angle, positive_iou)
            flat_zone = anchors.reshape(-1, 5)[zone_index]
            deltas = deltas.index_add(0, zone_index, coder.encode(centres[zone_pair], flat_zone))
            counts = counts.index_add(0, zone_index, torch.ones_like(zone_index, dtype=counts.dtype))
        if near_correct:
            near = _any_per_roi(_near_correct(overlap, angle_gap), pair_roi, num_rois)
    positive = (counts > 0).view(num_rois, num_anchors)
    mean = deltas / counts.clamp(min=1.0)[:, None]
    ignore = torch.zeros_like(positive) if near is None else near & ~positive
    return GraspTargets(positive=positive, deltas=mean.view(num_rois, num_anchors, 5), ignore=ignore)


def anchor_overlaps(anchors: Tensor, grasps: Tensor, pair_roi: Tensor) -> tuple[Tensor, Tensor]:
    """Closed-form overlap and angle gap (P, A) of each grasp with each anchor of its ROI.

    anchors (R, A, 5), grasps (P, 5) px of ROIs ``pair_roi`` (P,). overlap is
    ``(1 - |u|/w)(1 - |v|/h)`` clamped at 0 for the anchor centre's shift
    (u, v) along the grasp's w and h sides: the intersection over the area of
    a rectangle of the grasp's size at the anchor's centre (its IoU with the
    grasp is ``o / (2 - o)``). angle_gap: |anchor angle - grasp angle| in
    degrees modulo 180.
    """
    own = anchors[pair_roi]  # (P, A, 5)
    theta = torch.deg2rad(grasps[:, 4])[:, None]
    dx = own[..., 0] - grasps[:, 0, None]
    dy = own[..., 1] - grasps[:, 1, None]
    # theta is counter-clockwise on the screen (y down): the w side points along (cos, -sin).
    along_w = (dx * torch.cos(theta) - dy * torch.sin(theta)).abs() / grasps[:, 2, None].clamp(min=1e-6)
    along_h = (dx * torch.sin(theta) + dy * torch.cos(theta)).abs() / grasps[:, 3, None].clamp(min=1e-6)
    overlap = (1.0 - along_w).clamp(min=0.0) * (1.0 - along_h).clamp(min=0.0)
    return overlap, normalize_angle(own[..., 4] - grasps[:, 4, None]).abs()


def _iou_to_overlap(iou: float) -> float:
    """The overlap o of :func:`anchor_overlaps` at which the IoU o / (2 - o) equals ``iou``."""
    return 2.0 * iou / (1.0 + iou)


def _near_correct(overlap: Tensor, angle_gap: Tensor) -> Tensor:
    """(P, A) bool: a rectangle of the grasp's size at the anchor would pass the rectangle metric."""
    return (overlap > _iou_to_overlap(RECT_METRIC_IOU)) & (angle_gap < RECT_METRIC_ANGLE)


def _any_per_roi(hits: Tensor, pair_roi: Tensor, num_rois: int) -> Tensor:
    """(R, A) bool: per ROI, any of its pairs' rows of ``hits`` (P, A)."""
    total = hits.new_zeros((num_rois, hits.shape[1]), dtype=torch.float32)
    return total.index_add(0, pair_roi, hits.to(torch.float32)) > 0


def _zone_matches(overlap: Tensor, angle_gap: Tensor, pair_roi: Tensor, positive: Tensor,
                  positive_angle: float, positive_iou: float) -> tuple[Tensor, Tensor]:
    """Flat anchor indices (M,) into (R * A) and pair indices (M,) of the positive zone.

    overlap, angle_gap (P, A) from :func:`anchor_overlaps`; positive (R, A)
    the cell-rule positives, left out. Each zone anchor takes the pair(s) of
    the largest overlap among its ROI's qualifying pairs (ties: all of them).
    """
    num_rois, num_anchors = positive.shape
    score = torch.where((overlap >= _iou_to_overlap(positive_iou) - 1e-6) & (angle_gap <= positive_angle + 1e-6)
                        & ~positive[pair_roi], overlap, torch.zeros_like(overlap))
    flat = (pair_roi[:, None] * num_anchors + torch.arange(num_anchors, device=overlap.device)[None, :])
    best = score.new_zeros(num_rois * num_anchors).scatter_reduce(0, flat.reshape(-1), score.reshape(-1), "amax")
    winner = (score > 0) & (score == best[flat])
    pair_index, anchor = torch.nonzero(winner, as_tuple=True)
    return pair_roi[pair_index] * num_anchors + anchor, pair_index


def clamp_centres(grasps: Tensor, boxes: Tensor) -> Tensor:
    """Grasps (P, 5) with centres clamped into boxes (P, 4) x1y1x2y2."""
    x = torch.maximum(torch.minimum(grasps[:, 0], boxes[:, 2]), boxes[:, 0])
    y = torch.maximum(torch.minimum(grasps[:, 1], boxes[:, 3]), boxes[:, 1])
    return torch.cat([x[:, None], y[:, None], grasps[:, 2:]], dim=1)


def _matching_anchors(coder: GraspCoder, rois: Tensor, grid: tuple[int, int], centres: Tensor,
                      pair_roi: Tensor, positive_angle: float) -> tuple[Tensor, Tensor]:
    """Flat anchor indices (M,) into (R * A) and the pair index (M,) of each match.

    centres: the paired grasps (P, 5) with centres already clamped into their ROIs.
    """
    gh, gw = grid
    k = coder.num_angles
    boxes = rois[pair_roi]
    cells = coder.cell_sizes(boxes, grid).clamp(min=1e-6)
    col = ((centres[:, 0] - boxes[:, 0]) / cells[:, 0]).floor().long().clamp(0, gw - 1)
    row = ((centres[:, 1] - boxes[:, 1]) / cells[:, 1]).floor().long().clamp(0, gh - 1)
    angle_gap = normalize_angle(centres[:, 4, None] - coder.anchor_angles(centres.device)[None, :]).abs()
    pair_index, angle_index = torch.nonzero(angle_gap <= positive_angle + 1e-6, as_tuple=True)
    cell = (row * gw + col)[pair_index]
    anchor_index = (pair_roi[pair_index] * (gh * gw) + cell) * k + angle_index
    return anchor_index, pair_index


def mine_hard_negatives(losses: Tensor, positive: Tensor, ratio: float, ignore: Tensor | None = None) -> Tensor:
    """(R, A) bool: per ROI the ``ratio * positives`` highest-loss anchors that are neither positive nor ignored."""
    excluded = positive if ignore is None else positive | ignore
    ranked = torch.where(excluded, torch.full_like(losses, -float("inf")), losses.detach())
    order = ranked.argsort(dim=1, descending=True)
    rank = torch.empty_like(order).scatter_(1, order, torch.arange(order.shape[1], device=order.device)
                                            .expand_as(order).contiguous())
    quota = (positive.sum(dim=1, keepdim=True).to(losses.dtype) * ratio).floor()
    return (rank < quota) & ~excluded


def grasp_losses(class_logits: Tensor, deltas: Tensor, targets: GraspTargets,
                 negative_ratio: float, reg_weight: float, rank_weight: float = 0.0) -> dict[str, Tensor]:
    """ROI-averaged grasp losses ``loss_grasp_cls`` and ``loss_grasp_reg`` (unweighted by lambda).

    class_logits (R, A, 2), deltas (R, A, 5). Per ROI with positives,
    L_G = (CE over positives and mined negatives + reg_weight * smooth-L1 over
    positives) / N_G with N_G the number of anchors in the loss; averaged over
    those ROIs. With ``rank_weight`` > 0 also ``loss_grasp_rank``, rank_weight
    times the ranking loss of the module docstring, averaged over the same
    ROIs. With no such ROI the losses are exact zeros that still depend on
    the inputs (so every parameter gets a gradient, as DDP needs).
    """
    positive = targets.positive
    labels = positive.long()
    ce = F.cross_entropy(class_logits.reshape(-1, 2), labels.reshape(-1), reduction="none").view_as(positive)
    mined = mine_hard_negatives(ce, positive, negative_ratio, targets.ignore)
    used = positive | mined
    n_g = used.sum(dim=1).clamp(min=1).to(ce.dtype)
    has_pos = positive.any(dim=1)
    if not bool(has_pos.any()):
        zero = class_logits.sum() * 0.0 + deltas.sum() * 0.0
        losses = {"loss_grasp_cls": zero, "loss_grasp_reg": zero.clone()}
        return {**losses, "loss_grasp_rank": zero.clone()} if rank_weight > 0 else losses
    cls_per_roi = (ce * used).sum(dim=1) / n_g
    reg = F.smooth_l1_loss(deltas, targets.deltas, beta=1.0, reduction="none").sum(dim=-1)
    reg_per_roi = reg_weight * (reg * positive).sum(dim=1) / n_g
    losses = {"loss_grasp_cls": cls_per_roi[has_pos].mean(), "loss_grasp_reg": reg_per_roi[has_pos].mean()}
    if rank_weight > 0:
        rank = ranking_loss(class_logits[has_pos], positive[has_pos], targets.ignore[has_pos])
        losses["loss_grasp_rank"] = rank_weight * rank.mean()
    return losses


def ranking_loss(class_logits: Tensor, positive: Tensor, ignore: Tensor) -> Tensor:
    """Per ROI (R,): ``-log`` of the softmax mass of the positives among the non-ignored anchors.

    class_logits (R, A, 2), positive and ignore (R, A) bool; every ROI needs a
    positive (positives are never ignored). The softmax is over the log-odds
    ``logit[graspable] - logit[not]``, the order the test-time scores give.
    """
    odds = class_logits[..., 1] - class_logits[..., 0]
    odds = odds.masked_fill(ignore & ~positive, -float("inf"))
    return torch.logsumexp(odds, dim=1) - torch.logsumexp(odds.masked_fill(~positive, -float("inf")), dim=1)
