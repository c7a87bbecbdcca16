"""Input transform: RGB / RGD / RGB-D channels, normalisation, resizing of images, boxes and grasps.

:class:`GraspRCNNTransform` is torchvision's ``GeneralizedRCNNTransform``
(resize so the shorter side is ``min_size`` px, at most ``max_size``; pad the
batch to a multiple of ``size_divisible``) plus:

- channels: input images are (C, H, W) float, channels 0-2 RGB in [0, 1] and,
  for ``rgd`` / ``rgbd``, channel 3 depth in metres (0 or non-finite where
  missing). The network sees RGB (``rgb``), R, G, depth (``rgd``) or R, G, B,
  depth (``rgbd``); RGB channels are normalised with the config's
  ``resolved_mean_std``; depth is standardised per image over its valid pixels
  (zero mean, unit variance; missing pixels become 0).
- targets: ``grasps`` (G, 5) are resized with ``geometry.scale_grasps``
  semantics (torch twin in :mod:`roigd.model.grasp_coder`).
- outputs: ``grasps`` (N, K, 5) are mapped back to the original image's pixels
  alongside the boxes.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchvision.models.detection.transform import GeneralizedRCNNTransform

from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.grasp_coder import scale_grasps

MIN_DEPTH_STD = 1e-3
"""Metres; depth spread below this is treated as flat (avoids dividing by ~0)."""


class GraspRCNNTransform(GeneralizedRCNNTransform):
    """torchvision's detection transform extended to depth channels and grasps."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(min_size=config.min_size, max_size=config.max_size,
                         image_mean=list(config.resolved_mean_std[0]), image_std=list(config.resolved_mean_std[1]),
                         size_divisible=config.size_divisible)
        self.input_mode = config.input_mode

    def normalize(self, image: Tensor) -> Tensor:
        """Network channels of one (C, H, W) image (see the module docstring)."""
        if not image.is_floating_point():
            raise UsageError(f"images must be float tensors in [0, 1], got {image.dtype}")
        need = 3 if self.input_mode == "rgb" else 4
        if image.shape[0] < need:
            raise UsageError(f"input mode {self.input_mode!r} needs {need} channels "
                             f"(RGB{' + depth' if need == 4 else ''}), got {image.shape[0]}")
        mean = torch.as_tensor(self.image_mean, dtype=image.dtype, device=image.device)[:, None, None]
        std = torch.as_tensor(self.image_std, dtype=image.dtype, device=image.device)[:, None, None]
        rgb = (image[:3] - mean) / std
        if self.input_mode == "rgb":
            return rgb
        depth = standardise_depth(image[3])[None]
        if self.input_mode == "rgd":
            return torch.cat([rgb[:2], depth], dim=0)
        return torch.cat([rgb, depth], dim=0)

    def resize(self, image: Tensor, target: dict[str, Tensor] | None = None
               ) -> tuple[Tensor, dict[str, Tensor] | None]:
        """torchvision's resize, plus the target's grasps."""
        height, width = image.shape[-2:]
        image, target = super().resize(image, target)
        if target is not None and "grasps" in target:
            new_h, new_w = image.shape[-2:]
            target["grasps"] = scale_grasps(target["grasps"], new_w / width, new_h / height)
        return image, target

    def postprocess(self, result: list[dict[str, Tensor]], image_shapes: list[tuple[int, int]],
                    original_image_sizes: list[tuple[int, int]]) -> list[dict[str, Any]]:
        """Boxes (torchvision) and grasps (N, K, 5) back to original image pixels."""
        if self.training:
            return result
        grasps_in = [r.get("grasps") for r in result]
        result = super().postprocess(result, image_shapes, original_image_sizes)
        for r, grasps, (h, w), (oh, ow) in zip(result, grasps_in, image_shapes, original_image_sizes):
            if grasps is not None:
                flat = scale_grasps(grasps.reshape(-1, 5), ow / w, oh / h)
                r["grasps"] = flat.reshape(grasps.shape)
        return result


def standardise_depth(depth: Tensor) -> Tensor:
    """(H, W) depth in metres -> zero mean, unit variance over valid (> 0, finite) pixels; 0 elsewhere."""
    valid = torch.isfinite(depth) & (depth > 0)
    if not bool(valid.any()):
        return torch.zeros_like(depth)
    values = depth[valid]
    std = values.std(unbiased=False).clamp(min=MIN_DEPTH_STD)
    return torch.where(valid, (depth - values.mean()) / std, torch.zeros_like(depth))
