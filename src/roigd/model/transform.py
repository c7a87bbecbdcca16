"""Input transform: RGB / RGD / RGB-D channels, normalisation, resizing of images, boxes and grasps.

:class:`GraspRCNNTransform` is torchvision's ``GeneralizedRCNNTransform``
(resize so the shorter side is ``min_size`` px, at most ``max_size``; pad the
batch to a multiple of ``size_divisible``) plus:

- channels: input images are (C, H, W) float, channels 0-2 RGB in [0, 1] and,
  for ``rgd`` / ``rgbd``, channel 3 depth in metres (0 or non-finite where
  missing). The network sees RGB (``rgb``), R, G, depth (``rgd``) or R, G, B,
  depth (``rgbd``); RGB channels are normalised with the config's
  ``resolved_mean_std``; depth is standardised per image over its valid pixels
  (zero mean, unit variance) or, with ``depth_encoding="height"``, becomes
  the height above the image's dominant plane (:func:`height_above_plane`);
  missing pixels become 0. With ``grasp_depth`` one more channel follows,
  last: the height above the table (:func:`height_above_plane`, whatever the
  input mode), which ROI-GD splits off for its grasp head before the backbone.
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
HEIGHT_UNIT = 0.02
"""Metres of height above the plane per unit of the ``height`` depth channel."""
HEIGHT_RANGE = (-1.0, 5.0)
"""The ``height`` channel is clipped to this range (units of ``HEIGHT_UNIT``)."""
PLANE_TOLERANCE = 0.005
"""Metres: pixels higher than this above the fitted plane are left out of the next fit."""


class GraspRCNNTransform(GeneralizedRCNNTransform):
    """torchvision's detection transform extended to depth channels and grasps."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(min_size=config.min_size, max_size=config.max_size,
                         image_mean=list(config.resolved_mean_std[0]), image_std=list(config.resolved_mean_std[1]),
                         size_divisible=config.size_divisible)
        self.input_mode = config.input_mode
        self.encode_depth = height_above_plane if config.depth_encoding == "height" else standardise_depth
        self.grasp_depth = config.grasp_depth

    def normalize(self, image: Tensor) -> Tensor:
        """Network channels of one (C, H, W) image (see the module docstring)."""
        if not image.is_floating_point():
            raise UsageError(f"images must be float tensors in [0, 1], got {image.dtype}")
        need = 3 if self.input_mode == "rgb" and not self.grasp_depth else 4
        if image.shape[0] < need:
            why = f"input mode {self.input_mode!r}" if self.input_mode != "rgb" else "the grasp head's depth"
            raise UsageError(f"{why} needs {need} channels (RGB{' + depth' if need == 4 else ''}), "
                             f"got {image.shape[0]}")
        mean = torch.as_tensor(self.image_mean, dtype=image.dtype, device=image.device)[:, None, None]
        std = torch.as_tensor(self.image_std, dtype=image.dtype, device=image.device)[:, None, None]
        rgb = (image[:3] - mean) / std
        if self.input_mode == "rgb":
            channels = [rgb]
        else:
            depth = self.encode_depth(image[3])[None]
            channels = [rgb[:2], depth] if self.input_mode == "rgd" else [rgb, depth]
        if self.grasp_depth:
            channels.append(height_above_plane(image[3])[None])
        return channels[0] if len(channels) == 1 else torch.cat(channels, dim=0)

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


def height_above_plane(depth: Tensor, rounds: int = 3, stride: int = 4) -> Tensor:
    """(H, W) depth in metres -> height above the dominant plane, in ``HEIGHT_UNIT``; 0 where missing.

    A plane seen by a pinhole camera has 1/depth affine in the pixel
    coordinates, so ``1/z = a u + b v + c`` is fitted by least squares on every
    ``stride``-th pixel, then again on the pixels on or behind that plane (the
    table lies behind what stands on it), then ``rounds - 2`` more times
    without the pixels more than ``PLANE_TOLERANCE`` above the last plane (the
    objects on the table). Objects covering up to about a third of the image
    leave the table's plane exact (a block over 31% of a tilted table: without
    the second step, 3 rounds left the plane 1 cm off). The height is
    the plane's depth minus the pixel's (along the optical axis), clipped to
    ``HEIGHT_RANGE``. Fewer than 3 valid pixels give zeros.
    """
    valid = torch.isfinite(depth) & (depth > 0)
    if int(valid.sum()) < 3:
        return torch.zeros_like(depth)
    z = torch.where(valid, depth, torch.ones_like(depth)).double()
    rows = torch.arange(depth.shape[0], dtype=torch.float64, device=depth.device)[:, None]
    cols = torch.arange(depth.shape[1], dtype=torch.float64, device=depth.device)[None, :]
    # the fit sees only every stride-th pixel: (N, 3) design rows u, v, 1 and their depths
    sub_z, sub_valid = z[::stride, ::stride].reshape(-1), valid[::stride, ::stride].reshape(-1)
    sub_rows, sub_cols = torch.broadcast_tensors(rows[::stride], cols[:, ::stride])
    design = torch.stack([sub_cols.reshape(-1), sub_rows.reshape(-1), torch.ones_like(sub_z)], dim=1)
    keep, coef = sub_valid, None
    for round_ in range(rounds):
        if int(keep.sum()) < 3:
            break
        coef = torch.linalg.lstsq(design[keep], (1.0 / sub_z[keep])[:, None]).solution[:, 0]
        sub_height = 1.0 / (design @ coef).clamp(min=1e-6) - sub_z
        keep = sub_valid & (sub_height < (0.0 if round_ == 0 else PLANE_TOLERANCE))
    if coef is None:
        height = torch.zeros_like(z)
    else:  # the last plane, once, at every pixel
        height = 1.0 / (coef[0] * cols + coef[1] * rows + coef[2]).clamp(min=1e-6) - z
    out = (height / HEIGHT_UNIT).clamp(*HEIGHT_RANGE).to(depth.dtype)
    return torch.where(valid, out, torch.zeros_like(depth))
