"""Oriented grasp anchors and the grasp box coder (torch).

Angle convention: exactly :mod:`roigd.geometry`'s (theta in degrees, the
direction of the w side, counter-clockwise on screen, period 180, normalised
to ``[-90, 90)``). :func:`normalize_angle` and :func:`scale_grasps` below are
the torch twins of ``geometry.normalize_angle`` and ``geometry.scale_grasps``
and the only torch code in roigd that folds angles.

Shape shorthand: R ROIs, gh x gw grid cells per ROI, k angles per cell,
A = gh * gw * k anchors per ROI, ordered (cell row, cell column, angle) so
that a head's ``(R, 5k, gh, gw)`` output maps to ``(R, A, 5)`` by
:func:`flatten_head_output`.

Encoding of a grasp g against an anchor a = (xa, ya, wa, ha, theta_a)::

    tx = (x - xa) / wa,  ty = (y - ya) / ha,  tw = log(w / wa),  th = log(h / ha),
    t_theta = wrap(theta - theta_a) / (90 / k)

all five divided by ``target_std`` (0.4, as in the authors' code).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from roigd.geometry import ANGLE_PERIOD

#: Smallest grasp side (px) used when encoding, so log() stays finite.
MIN_GRASP_SIDE = 1e-2
#: Largest log-scale a decoded side may take (like torchvision's bbox_xform_clip).
MAX_LOG_SCALE = math.log(1000.0 / 16)


def normalize_angle(theta: Tensor) -> Tensor:
    """Angles (degrees) folded into ``[-90, 90)``; torch twin of ``geometry.normalize_angle``."""
    half = ANGLE_PERIOD / 2.0
    out = torch.remainder(theta + half, ANGLE_PERIOD) - half
    return torch.where(out >= half, out - ANGLE_PERIOD, out)


def scale_grasps(grasps: Tensor, sx: float, sy: float) -> Tensor:
    """Grasps (G, 5) of an image resized by ``sx`` (x) and ``sy`` (y).

    Same semantics as ``geometry.scale_grasps``: pixel centres map as
    ``x' = (x + 0.5) sx - 0.5``; under unequal scales the rectangle becomes a
    parallelogram and the result is the rectangle ``corners_to_grasps`` fits
    to it (w along the image of the w side, h the image of the h side).
    """
    x, y, w, h, theta = grasps.unbind(-1)
    t = torch.deg2rad(theta)
    cos, sin = torch.cos(t), torch.sin(t)
    new_w = w * torch.hypot(sx * cos, sy * sin)
    new_h = h * torch.hypot(sx * sin, sy * cos)
    new_theta = torch.rad2deg(torch.atan2(sy * sin, sx * cos))
    return torch.stack([(x + 0.5) * sx - 0.5, (y + 0.5) * sy - 0.5, new_w, new_h,
                        normalize_angle(new_theta)], dim=-1)


def flatten_head_output(output: Tensor, fields: int) -> Tensor:
    """``(R, fields * k, gh, gw)`` head output -> ``(R, A, fields)`` in anchor order."""
    rois, channels, gh, gw = output.shape
    k = channels // fields
    return output.view(rois, k, fields, gh, gw).permute(0, 3, 4, 1, 2).reshape(rois, gh * gw * k, fields)


class GraspCoder:
    """Oriented square anchors in ROI grid cells, and encode/decode against them.

    anchor_size: side of the square anchors in px (12 in the paper).
    num_angles: k; anchor angles are ``-90 + (i + 0.5) * 180 / k`` degrees
        (k = 4: -67.5, -22.5, 22.5, 67.5).
    target_std: the five targets are divided by it (0.4).
    """

    def __init__(self, anchor_size: float, num_angles: int, target_std: float) -> None:
        self.anchor_size = float(anchor_size)
        self.num_angles = int(num_angles)
        self.target_std = float(target_std)
        self.angle_step = ANGLE_PERIOD / self.num_angles

    def anchor_angles(self, device: torch.device | None = None) -> Tensor:
        """(k,) anchor angles in degrees."""
        i = torch.arange(self.num_angles, dtype=torch.float32, device=device)
        return -ANGLE_PERIOD / 2.0 + (i + 0.5) * self.angle_step

    def cell_sizes(self, rois: Tensor, grid: tuple[int, int]) -> Tensor:
        """(R, 2) cell width and height in px of ROIs (R, 4) split into ``grid`` (gh, gw)."""
        gh, gw = grid
        return torch.stack([(rois[:, 2] - rois[:, 0]) / gw, (rois[:, 3] - rois[:, 1]) / gh], dim=1)

    def anchors(self, rois: Tensor, grid: tuple[int, int]) -> Tensor:
        """(R, A, 5) anchors of ROIs (R, 4) x1y1x2y2 px, one per cell and angle."""
        gh, gw = grid
        device, dtype = rois.device, rois.dtype
        cells = self.cell_sizes(rois, grid)
        cols = (torch.arange(gw, device=device, dtype=dtype) + 0.5)
        rows = (torch.arange(gh, device=device, dtype=dtype) + 0.5)
        xa = rois[:, 0, None] + cols[None, :] * cells[:, 0, None]  # (R, gw)
        ya = rois[:, 1, None] + rows[None, :] * cells[:, 1, None]  # (R, gh)
        k = self.num_angles
        shape = (rois.shape[0], gh, gw, k)
        x = xa[:, None, :, None].expand(shape)
        y = ya[:, :, None, None].expand(shape)
        theta = self.anchor_angles(device).to(dtype)[None, None, None, :].expand(shape)
        side = torch.full(shape, self.anchor_size, device=device, dtype=dtype)
        return torch.stack([x, y, side, side, theta], dim=-1).reshape(rois.shape[0], gh * gw * k, 5)

    def encode(self, grasps: Tensor, anchors: Tensor) -> Tensor:
        """Targets (..., 5) of grasps against anchors (broadcastable, (..., 5) each)."""
        wa, ha = anchors[..., 2], anchors[..., 3]
        tx = (grasps[..., 0] - anchors[..., 0]) / wa
        ty = (grasps[..., 1] - anchors[..., 1]) / ha
        tw = torch.log(grasps[..., 2].clamp(min=MIN_GRASP_SIDE) / wa)
        th = torch.log(grasps[..., 3].clamp(min=MIN_GRASP_SIDE) / ha)
        tt = normalize_angle(grasps[..., 4] - anchors[..., 4]) / (self.angle_step / 2.0)
        return torch.stack([tx, ty, tw, th, tt], dim=-1) / self.target_std

    def decode(self, deltas: Tensor, anchors: Tensor) -> Tensor:
        """Grasps (..., 5) in px / degrees from deltas and anchors (..., 5)."""
        d = deltas * self.target_std
        x = anchors[..., 0] + d[..., 0] * anchors[..., 2]
        y = anchors[..., 1] + d[..., 1] * anchors[..., 3]
        w = anchors[..., 2] * torch.exp(d[..., 2].clamp(max=MAX_LOG_SCALE))
        h = anchors[..., 3] * torch.exp(d[..., 3].clamp(max=MAX_LOG_SCALE))
        theta = normalize_angle(anchors[..., 4] + d[..., 4] * (self.angle_step / 2.0))
        return torch.stack([x, y, w, h, theta], dim=-1)
