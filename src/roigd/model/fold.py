"""Folding frozen batch norm into the convolution before it, for inference.

A ``FrozenBatchNorm2d`` after a convolution computes ``y = x * s + t`` per
channel with fixed ``s = weight / sqrt(running_var + eps)`` and
``t = bias - running_mean * s``: two more passes over the feature map. The
same map comes out of one convolution with weights ``w * s`` (per output
channel) and bias ``b * s + t``. On this project's 2-core CPU those passes
are about a third of EfficientNet-Lite0's time to C4 (its expanded
feature maps are wide and the depthwise convolutions cheap).

Folding changes the module tree (the norm becomes ``nn.Identity``, the
convolution gets a bias), so a folded network is for inference only: its
state dict no longer loads into a network of the same config, and training
it would train a different parametrisation. Checkpoints stay unfolded.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.ops.misc import FrozenBatchNorm2d


def fold_frozen_batch_norm(model: nn.Module) -> int:
    """Fold, in place, every ``FrozenBatchNorm2d`` registered right after a ``Conv2d`` of the same parent.

    Registration order is forward order in the backbones built here
    (torchvision's ResNets, :mod:`roigd.model.efficientnet`): each norm is
    registered after the convolution whose output it takes. Returns the
    number of norms folded (others, and every trainable norm, stay). Raises
    ValueError for a model in training mode.
    """
    if model.training:
        raise ValueError("fold_frozen_batch_norm is for inference: call model.eval() first")
    folded = 0
    for parent in list(model.modules()):
        children = list(parent.named_children())
        for (_, conv), (norm_name, norm) in zip(children, children[1:]):
            if not (isinstance(conv, nn.Conv2d) and isinstance(norm, FrozenBatchNorm2d)):
                continue
            if conv.out_channels != norm.weight.shape[0]:
                continue
            _fold_into(conv, norm)
            setattr(parent, norm_name, nn.Identity())
            folded += 1
    return folded


@torch.no_grad()
def _fold_into(conv: nn.Conv2d, norm: FrozenBatchNorm2d) -> None:
    """``conv`` followed by ``norm`` as one convolution (weights scaled in place, memory layout kept)."""
    scale = norm.weight * (norm.running_var + norm.eps).rsqrt()
    shift = norm.bias - norm.running_mean * scale
    conv.weight.mul_(scale.to(conv.weight.dtype)[:, None, None, None])
    bias = shift if conv.bias is None else conv.bias * scale + shift
    conv.bias = nn.Parameter(bias.to(conv.weight.dtype), requires_grad=False)
