"""Distilling a trained grasp head into a new (e.g. narrower, cheaper) one.

A student grasp head learns, beside the paper's losses, to give the same
outputs as a frozen teacher head on the same ROI features: for every anchor
the teacher's graspable probability p (a soft label: binary cross-entropy of
the student's softmax against p) and, weighted by p, the teacher's deltas
(smooth-L1). The sparse labels name a few good grasps per object; the teacher,
trained on many more scenes than a short fine-tune sees, says something
about every anchor. ``roigd train --init C --grasp-head-channels N
--grasp-distill-weight W`` uses ``C``'s grasp head as the teacher. With
``--grasp-distill-flips F`` (``ModelConfig.grasp_distill_flips``) the
teacher's outputs are averaged over the training image and its views ``F``
as the test-time flips average them (:mod:`roigd.model.test_flips`), so the
student, in one pass, learns what the teacher says with the flips on.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def distillation_loss(class_logits: Tensor, deltas: Tensor, teacher_logits: Tensor,
                      teacher_deltas: Tensor, reg_weight: float) -> Tensor:
    """Mean over ROIs of (soft cross-entropy + reg_weight * p-weighted smooth-L1) / anchors.

    class_logits, teacher_logits (R, A, 2) (index 1 = graspable); deltas,
    teacher_deltas (R, A, 5). The regression term of a ROI is divided by
    the sum of its teacher probabilities (at least 1), the classification
    term by its A anchors. A scalar; an exact zero with gradients when R = 0.
    """
    if class_logits.shape[0] == 0:
        return class_logits.sum() * 0.0 + deltas.sum() * 0.0
    p = torch.softmax(teacher_logits, dim=-1)
    cls = -(p * F.log_softmax(class_logits, dim=-1)).sum(dim=-1).mean(dim=1)
    weight = p[..., 1]
    reg = F.smooth_l1_loss(deltas, teacher_deltas, beta=1.0, reduction="none").sum(dim=-1)
    reg = (reg * weight).sum(dim=1) / weight.sum(dim=1).clamp(min=1.0)
    return (cls + reg_weight * reg).mean()


def frozen_teacher(head: nn.Module) -> nn.Module:
    """``head`` in eval mode with no gradients (it is not trained)."""
    head.eval()
    head.requires_grad_(False)
    return head
