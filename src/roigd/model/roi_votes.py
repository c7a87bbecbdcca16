"""ROI votes: the grasp head's class scores averaged over several ROIs of one object.

Beyond the paper; off by default (``ModelConfig.grasp_test_rois``; 1 = the
paper: each kept detection's grasps come from the one proposal it came from).
With ``M > 1`` the grasp head also runs on up to ``M - 1`` other ROIs of the
same object: the detection's own refined box first (its proposal, when the
head's own ROI is the box: ``grasp_test_roi``), then the image's other
proposals whose IoU with that box is at least ``grasp_vote_iou``, closest
first. Each of them sees the object through another crop of C4, so each says
of the same place on the object whether a grasp is there. Every anchor of the
detection's own ROI then takes the mean of its class logits and those that
each other ROI gives at the same place: the anchor of the same angle in the
cell of that ROI that holds the own anchor's centre (an ROI that does not
cover the centre abstains). The anchors, and so the grasps' positions, sizes
and the regression deltas, stay those of the own ROI; only which grasps
rank first changes. Composes with ``grasp_test_flips`` (each ROI's outputs
are averaged over the views first).

Shape shorthand: N detections, M' = M - 1 other ROIs per detection, gh x gw
cells, k angles, A = gh * gw * k anchors, R proposals of an image.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchvision.ops import box_iou


def vote_rois(boxes: Tensor, roi_index: Tensor, proposals: Tensor, others: int,
              min_iou: float, box_is_own: bool = False) -> tuple[Tensor, Tensor]:
    """The other ROIs (N, M', 4) of each of an image's N detections, and which are real (N, M') bool.

    boxes (N, 4) the detections' refined boxes; roi_index (N,) the proposal
    each came from; proposals (R, 4); all px of the network input. Per
    detection: its box (its proposal when ``box_is_own``: the grasp head's
    own ROI is then the box, ``ModelConfig.grasp_test_roi``), then the
    proposals other than its own with IoU >= ``min_iou`` with the box,
    highest IoU first; padded with the own proposal, marked not real.
    """
    n = boxes.shape[0]
    if others < 1:
        return boxes.new_zeros((n, 0, 4)), torch.zeros((n, 0), dtype=torch.bool, device=boxes.device)
    iou = box_iou(boxes, proposals)  # (N, R)
    iou[torch.arange(n, device=boxes.device), roi_index] = -1.0
    best, order = iou.topk(min(others - 1, proposals.shape[0]), dim=1)
    first = proposals[roi_index] if box_is_own else boxes
    chosen = torch.cat([first[:, None], proposals[order]], dim=1)
    real = torch.cat([torch.ones(n, 1, dtype=torch.bool, device=boxes.device), best >= min_iou], dim=1)
    own = proposals[roi_index][:, None].expand_as(chosen)
    chosen = torch.where(real[..., None], chosen, own)
    if chosen.shape[1] < others:  # fewer proposals than asked for
        pad = others - chosen.shape[1]
        chosen = torch.cat([chosen, own[:, :1].expand(-1, pad, -1)], dim=1)
        real = torch.cat([real, real.new_zeros(n, pad)], dim=1)
    return chosen, real


def voted_logits(logits: Tensor, anchors: Tensor, other_logits: Tensor, other_rois: Tensor, real: Tensor,
                 grid: tuple[int, int]) -> Tensor:
    """The own ROIs' class logits (N, A, 2) averaged with the other ROIs' at the same places (module docstring).

    logits (N, A, 2) and anchors (N, A, 5): each detection's own ROI's, the
    anchors :meth:`roigd.model.grasp_coder.GraspCoder.anchors` gives (cell
    row, cell column, angle order); other_logits (N, M', A, 2) and other_rois
    (N, M', 4): its other ROIs, ``real`` (N, M') those to use.
    """
    n, count, _ = logits.shape
    if other_logits.shape[1] == 0 or n == 0:
        return logits
    gh, gw = grid
    k = count // (gh * gw)
    angle = torch.arange(count, device=logits.device) % k
    x, y = anchors[..., 0], anchors[..., 1]  # (N, A) each
    x1, y1, x2, y2 = (other_rois[..., i, None] for i in range(4))  # (N, M', 1) each
    other_col = torch.floor((x[:, None] - x1) / ((x2 - x1) / gw).clamp(min=1e-6))  # (N, M', A)
    other_row = torch.floor((y[:, None] - y1) / ((y2 - y1) / gh).clamp(min=1e-6))
    inside = (other_col >= 0) & (other_col < gw) & (other_row >= 0) & (other_row < gh) & real[..., None]
    other_index = ((other_row.clamp(0, gh - 1) * gw + other_col.clamp(0, gw - 1)).long() * k + angle[None, None])
    votes = torch.gather(other_logits, 2, other_index[..., None].expand(-1, -1, -1, logits.shape[-1]))
    weight = inside[..., None].to(logits.dtype)
    return (logits + (votes * weight).sum(1)) / (1.0 + weight.sum(1))
