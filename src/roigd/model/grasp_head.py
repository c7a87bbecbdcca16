"""The grasp head: residual blocks, then a 5k-channel regressor and a 2k-channel classifier.

Shape shorthand: R ROIs (FCGN: images), C channels of C4, gh x gw cells,
k angles, A = gh * gw * k anchors, K grasps kept per ROI.

Input (R, C, gh, gw) pooled ROI features (or the whole C4 map for FCGN), and
for ROI-GD with ``grasp_depth`` the ROIs' height maps (R, 1, gh, gw) in
``roigd.model.transform.HEIGHT_UNIT`` (2 cm) above the table, with
``grasp_fine`` their stride-8 features (R, Cf, 2 gh, 2 gw), with
``grasp_finer`` their stride-4 features (R, Cf4, 4 gh, 4 gw); output class
logits (R, A, 2) (index 1 = graspable) and deltas (R, A, 5), anchor order as in :mod:`roigd.model.grasp_coder`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torchvision.models.resnet import BasicBlock, Bottleneck

from roigd.model.grasp_coder import GraspCoder, flatten_head_output

HEIGHT_FEATURES = 16
"""Channels of the first layer of the height branch (``height_input``)."""


class GraspHead(nn.Module):
    """``num_blocks`` residual blocks of width ``channels``, then two 3x3 convolutions.

    in_channels: channels of the input features (C4).
    channels: width of the residual blocks; when it differs from
        ``in_channels`` a 1x1 convolution (+ norm, ReLU) maps to it first.
    block: torchvision's BasicBlock (ResNet-18/34) or Bottleneck (50/101,
        inner width ``channels / 4``), so the head matches its backbone.
    num_angles: k anchors per cell.
    height_input: also take a height map (R, 1, gh, gw) (``ModelConfig.grasp_depth``):
        ``height`` maps it through two 1x1 convolutions (1 -> 16 -> channels,
        ReLU between) and adds it to the blocks' input; its last layer starts
        at zero, so the head starts as it would be without it.
    fine_channels: > 0: also take stride-8 features (R, fine_channels, 2 gh, 2 gw)
        (``ModelConfig.grasp_fine``): ``fine`` maps them through a 3x3
        stride-2 convolution to ``channels``, ReLU and a 1x1 convolution that
        starts at zero, and adds them to the blocks' input as the height branch does.
    finer_channels: > 0: also take stride-4 features (R, finer_channels, 4 gh, 4 gw)
        (``ModelConfig.grasp_finer``): ``finer`` maps them through two 3x3
        stride-2 convolutions (ReLU after each) and a 1x1 convolution that
        starts at zero, added likewise.
    """

    def __init__(self, in_channels: int, channels: int, block: type[nn.Module], num_blocks: int,
                 num_angles: int, norm_layer: Callable[[int], nn.Module], height_input: bool = False,
                 fine_channels: int = 0, finer_channels: int = 0) -> None:
        super().__init__()
        self.reduce: nn.Module = nn.Identity()
        if channels != in_channels:
            self.reduce = nn.Sequential(nn.Conv2d(in_channels, channels, kernel_size=1, bias=False),
                                        norm_layer(channels), nn.ReLU(inplace=True))
        self.height: nn.Module | None = None
        if height_input:
            self.height = _starting_at_zero(nn.Conv2d(1, HEIGHT_FEATURES, kernel_size=1), nn.ReLU(inplace=True),
                                            nn.Conv2d(HEIGHT_FEATURES, channels, kernel_size=1))
        self.fine: nn.Module | None = None
        if fine_channels > 0:
            self.fine = _starting_at_zero(nn.Conv2d(fine_channels, channels, kernel_size=3, stride=2, padding=1),
                                          nn.ReLU(inplace=True), nn.Conv2d(channels, channels, kernel_size=1))
        self.finer: nn.Module | None = None
        if finer_channels > 0:
            self.finer = _starting_at_zero(nn.Conv2d(finer_channels, channels, kernel_size=3, stride=2, padding=1),
                                           nn.ReLU(inplace=True),
                                           nn.Conv2d(channels, channels, kernel_size=3, stride=2, padding=1),
                                           nn.ReLU(inplace=True), nn.Conv2d(channels, channels, kernel_size=1))
        if block is Bottleneck:
            blocks = [Bottleneck(channels, channels // Bottleneck.expansion, norm_layer=norm_layer)
                      for _ in range(num_blocks)]
        else:
            blocks = [BasicBlock(channels, channels, norm_layer=norm_layer) for _ in range(num_blocks)]
        self.blocks = nn.Sequential(*blocks)
        self.regressor = nn.Conv2d(channels, 5 * num_angles, kernel_size=3, padding=1)
        self.classifier = nn.Conv2d(channels, 2 * num_angles, kernel_size=3, padding=1)
        for conv in (self.regressor, self.classifier):
            nn.init.normal_(conv.weight, std=0.01)
            nn.init.zeros_(conv.bias)

    def forward(self, features: Tensor, height: Tensor | None = None,
                fine: Tensor | None = None, finer: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Class logits (R, A, 2) and deltas (R, A, 5) for features (R, C, gh, gw).

        height: (R, 1, gh, gw), needed by a head with ``height_input`` and
        refused by one without (ValueError); fine: (R, Cf, 2 gh, 2 gw), the
        same for ``fine_channels``; finer: (R, Cf4, 4 gh, 4 gw), for ``finer_channels``.
        """
        extras = (("a ", "height map", height, self.height), ("", "stride-8 features", fine, self.fine),
                  ("", "stride-4 features", finer, self.finer))
        for article, name, given, branch in extras:
            if (given is None) != (branch is None):
                raise ValueError(f"this grasp head takes {article}{name}" if given is None
                                 else f"this grasp head takes no {name}")
        x = self.reduce(features)
        for _, _, given, branch in extras:
            if branch is not None:
                x = x + branch(given)
        x = self.blocks(x)
        return flatten_head_output(self.classifier(x), 2), flatten_head_output(self.regressor(x), 5)


def _starting_at_zero(*layers: nn.Module) -> nn.Sequential:
    """``layers`` as one branch whose last layer (a convolution) starts with zero weights and bias, so that the
    branch adds exactly zero until it learns."""
    branch = nn.Sequential(*layers)
    nn.init.zeros_(branch[-1].weight)
    nn.init.zeros_(branch[-1].bias)
    return branch


@dataclass
class TopGrasps:
    """The K best grasps of each of R ROIs: grasps (R, K, 5) px, scores (R, K)."""

    grasps: Tensor
    scores: Tensor


def decode_top_grasps(coder: GraspCoder, class_logits: Tensor, deltas: Tensor, anchors: Tensor,
                      top_k: int) -> TopGrasps:
    """Decode the ``top_k`` highest-scoring anchors of each ROI, best first.

    class_logits (R, A, 2), deltas (R, A, 5), anchors (R, A, 5). K is
    ``min(top_k, A)``; scores are softmax probabilities of "graspable".
    """
    scores = torch.softmax(class_logits, dim=-1)[..., 1]
    k = min(int(top_k), scores.shape[1])
    best, index = scores.topk(k, dim=1)
    chosen_deltas = torch.gather(deltas, 1, index[..., None].expand(-1, -1, 5))
    chosen_anchors = torch.gather(anchors, 1, index[..., None].expand(-1, -1, 5))
    return TopGrasps(grasps=coder.decode(chosen_deltas, chosen_anchors), scores=best)


def calibrate_scores(scores: Tensor, calibration: tuple[float, float] | None) -> Tensor:
    """``sigmoid(a * logit(scores) + b)`` for ``calibration = (a, b)``; the scores themselves for None.

    Order-preserving for a > 0 (see ``ModelConfig.grasp_score_calibration``).
    """
    if calibration is None:
        return scores
    a, b = (float(v) for v in calibration)
    return torch.sigmoid(a * torch.logit(scores, eps=1e-7) + b)
