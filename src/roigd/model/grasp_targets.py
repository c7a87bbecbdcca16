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
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from roigd.model.grasp_coder import GraspCoder, normalize_angle


@dataclass
class GraspTargets:
    """Per-anchor targets of R ROIs.

    positive: (R, A) bool, anchors with at least one matched grasp.
    deltas: (R, A, 5) mean encoded targets (zero where not positive).
    """

    positive: Tensor
    deltas: Tensor


def assign_grasp_targets(coder: GraspCoder, rois: Tensor, grid: tuple[int, int], grasps: Tensor,
                         pair_roi: Tensor, positive_angle: float) -> GraspTargets:
    """Targets for ROIs (R, 4) px from grasps (P, 5) paired to ROIs by ``pair_roi`` (P,)."""
    gh, gw = grid
    k = coder.num_angles
    num_rois, num_anchors = rois.shape[0], gh * gw * k
    deltas = rois.new_zeros((num_rois * num_anchors, 5))
    counts = rois.new_zeros((num_rois * num_anchors,))
    if grasps.shape[0] > 0:
        anchor_index, pair_index = _matching_anchors(coder, rois, grid, grasps, pair_roi, positive_angle)
        flat_anchors = coder.anchors(rois, grid).reshape(-1, 5)[anchor_index]
        clamped = clamp_centres(grasps, rois[pair_roi])[pair_index]
        deltas = deltas.index_add(0, anchor_index, coder.encode(clamped, flat_anchors))
        counts = counts.index_add(0, anchor_index, torch.ones_like(anchor_index, dtype=counts.dtype))
    positive = counts > 0
    mean = deltas / counts.clamp(min=1.0)[:, None]
    return GraspTargets(positive=positive.view(num_rois, num_anchors),
                        deltas=mean.view(num_rois, num_anchors, 5))


def clamp_centres(grasps: Tensor, boxes: Tensor) -> Tensor:
    """Grasps (P, 5) with centres clamped into boxes (P, 4) x1y1x2y2."""
    x = torch.maximum(torch.minimum(grasps[:, 0], boxes[:, 2]), boxes[:, 0])
    y = torch.maximum(torch.minimum(grasps[:, 1], boxes[:, 3]), boxes[:, 1])
    return torch.cat([x[:, None], y[:, None], grasps[:, 2:]], dim=1)


def _matching_anchors(coder: GraspCoder, rois: Tensor, grid: tuple[int, int], grasps: Tensor,
                      pair_roi: Tensor, positive_angle: float) -> tuple[Tensor, Tensor]:
    """Flat anchor indices (M,) into (R * A) and the pair index (M,) of each match."""
    gh, gw = grid
    k = coder.num_angles
    boxes = rois[pair_roi]
    centres = clamp_centres(grasps, boxes)
    cells = coder.cell_sizes(boxes, grid).clamp(min=1e-6)
    col = ((centres[:, 0] - boxes[:, 0]) / cells[:, 0]).floor().long().clamp(0, gw - 1)
    row = ((centres[:, 1] - boxes[:, 1]) / cells[:, 1]).floor().long().clamp(0, gh - 1)
    angle_gap = normalize_angle(grasps[:, 4, None] - coder.anchor_angles(grasps.device)[None, :]).abs()
    pair_index, angle_index = torch.nonzero(angle_gap <= positive_angle + 1e-6, as_tuple=True)
    cell = (row * gw + col)[pair_index]
    anchor_index = (pair_roi[pair_index] * (gh * gw) + cell) * k + angle_index
    return anchor_index, pair_index


def mine_hard_negatives(losses: Tensor, positive: Tensor, ratio: float) -> Tensor:
    """(R, A) bool: per ROI the ``ratio * positives`` highest-loss non-positive anchors."""
    ranked = torch.where(positive, torch.full_like(losses, -float("inf")), losses.detach())
    order = ranked.argsort(dim=1, descending=True)
    rank = torch.empty_like(order).scatter_(1, order, torch.arange(order.shape[1], device=order.device)
                                            .expand_as(order).contiguous())
    quota = (positive.sum(dim=1, keepdim=True).to(losses.dtype) * ratio).floor()
    return (rank < quota) & ~positive


def grasp_losses(class_logits: Tensor, deltas: Tensor, targets: GraspTargets,
                 negative_ratio: float, reg_weight: float) -> dict[str, Tensor]:
    """ROI-averaged grasp losses ``loss_grasp_cls`` and ``loss_grasp_reg`` (unweighted by lambda).

    class_logits (R, A, 2), deltas (R, A, 5). Per ROI with positives,
    L_G = (CE over positives and mined negatives + reg_weight * smooth-L1 over
    positives) / N_G with N_G the number of anchors in the loss; averaged over
    those ROIs. With no such ROI both losses are exact zeros that still
    depend on the inputs (so every parameter gets a gradient, as DDP needs).
    """
    positive = targets.positive
    labels = positive.long()
    ce = F.cross_entropy(class_logits.reshape(-1, 2), labels.reshape(-1), reduction="none").view_as(positive)
    mined = mine_hard_negatives(ce, positive, negative_ratio)
    used = positive | mined
    n_g = used.sum(dim=1).clamp(min=1).to(ce.dtype)
    has_pos = positive.any(dim=1)
    if not bool(has_pos.any()):
        zero = class_logits.sum() * 0.0 + deltas.sum() * 0.0
        return {"loss_grasp_cls": zero, "loss_grasp_reg": zero.clone()}
    cls_per_roi = (ce * used).sum(dim=1) / n_g
    reg = F.smooth_l1_loss(deltas, targets.deltas, beta=1.0, reduction="none").sum(dim=-1)
    reg_per_roi = reg_weight * (reg * positive).sum(dim=1) / n_g
    return {"loss_grasp_cls": cls_per_roi[has_pos].mean(), "loss_grasp_reg": reg_per_roi[has_pos].mean()}
