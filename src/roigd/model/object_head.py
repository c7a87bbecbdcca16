"""Object heads on pooled ROI features, for torchvision's ``RoIHeads``.

Shape shorthand: R ROIs, C channels of C4, S = ``roi_size``.

- :class:`Res5Head` (``object_head="res5"``): the ResNet stage after C4
  (``layer4``, 3 residual blocks, stride 2, initialised from C5 where weights
  exist), then global average pooling: (R, C, S, S) -> (R, 2C).
- :class:`LightHead` (``object_head="light"``): a 1x1 convolution to
  ``light_channels`` and torchvision's ``TwoMLPHead``: (R, C, S, S) ->
  (R, light_representation). About 100x cheaper than res5 on a CPU.

Both feed torchvision's ``FastRCNNPredictor`` (class scores and
class-specific box refinement).
"""

from __future__ import annotations

from torch import Tensor, nn
from torchvision.models.detection.faster_rcnn import TwoMLPHead

from roigd.model.backbone import BackboneParts
from roigd.model.config import ModelConfig


class Res5Head(nn.Module):
    """ResNet ``layer4`` then global average pooling: (R, C, S, S) -> (R, 2C)."""

    def __init__(self, res5: nn.Sequential) -> None:
        super().__init__()
        self.res5 = res5
        self.pool = nn.AdaptiveAvgPool2d(1)

    def forward(self, features: Tensor) -> Tensor:
        return self.pool(self.res5(features)).flatten(1)


class LightHead(nn.Module):
    """1x1 conv + ReLU, then two fully connected layers: (R, C, S, S) -> (R, representation)."""

    def __init__(self, in_channels: int, roi_size: int, channels: int, representation: int) -> None:
        super().__init__()
        self.reduce = nn.Sequential(nn.Conv2d(in_channels, channels, kernel_size=1), nn.ReLU(inplace=True))
        self.mlp = TwoMLPHead(channels * roi_size * roi_size, representation)

    def forward(self, features: Tensor) -> Tensor:
        return self.mlp(self.reduce(features))


def build_object_head(config: ModelConfig, parts: BackboneParts) -> tuple[nn.Module, int]:
    """The configured object head and the width of its output features."""
    if config.object_head == "res5":
        return Res5Head(parts.res5), parts.c5_channels
    head = LightHead(parts.c4_channels, config.roi_size, config.light_channels, config.light_representation)
    return head, config.light_representation
