"""Augmentations applied to an image and everything drawn on it, alike.

A :class:`SceneArrays` holds one image with its depth, instance mask, object
boxes and grasps. Every geometric transform here moves all of them together,
using :mod:`roigd.geometry`'s grasp transforms (box corners are moved as
zero-size grasps, so boxes and grasps can never disagree). Photometric
transforms change the RGB image only. Nothing is modified in place; every
function returns a new :class:`SceneArrays`.

Shapes: ``H, W`` image size in pixels; ``N`` objects, ``G`` grasps.
Boxes ``(N, 4)`` are ``x1, y1, x2, y2`` in pixels (pixel-centre coordinates,
see :mod:`roigd.records`); grasps ``(G, 5)`` are ``x, y, w, h, theta``
(degrees) in roigd's convention.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable

import numpy as np
from PIL import Image

from roigd.geometry import hflip_grasps, rot90_grasps, scale_grasps

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class SceneArrays:
    """One image and its labels, as plain arrays.

    image: (H, W, 3) uint8 RGB.
    depth: (H, W) float32 metres (NaN where missing), or None.
    mask: (H, W) integer instance mask (0 background), or None.
    boxes: (N, 4) float64 object boxes in pixels.
    grasps: (G, 5) float64 grasps in pixels and degrees.
    """

    image: np.ndarray
    depth: np.ndarray | None
    mask: np.ndarray | None
    boxes: np.ndarray
    grasps: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return int(self.image.shape[0]), int(self.image.shape[1])


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run, and how strong.

    photometric: random brightness, contrast, saturation and hue.
    brightness / contrast / saturation: the factor is drawn uniformly from
        ``[1 - v, 1 + v]``.
    hue: the hue shift is drawn from ``[-hue, hue]`` (fraction of a turn, <= 0.5).
    hflip: flip left-right with probability 0.5.
    quarter_turns: the counter-clockwise quarter turns to pick from uniformly
        (``(0, 1, 2, 3)``: none, 90, 180, 270 degrees; ``(0,)``: no rotation).
    """

    photometric: bool = True
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25
    hue: float = 0.04
    hflip: bool = True
    quarter_turns: tuple[int, ...] = (0, 1, 2, 3)

    def to_dict(self) -> dict:
        return {"photometric": self.photometric, "brightness": self.brightness, "contrast": self.contrast,
                "saturation": self.saturation, "hue": self.hue, "hflip": self.hflip,
                "quarter_turns": list(self.quarter_turns)}

    @classmethod
    def from_dict(cls, data: dict) -> "AugmentConfig":
        values = dict(data)
        if "quarter_turns" in values:
            values["quarter_turns"] = tuple(int(k) for k in values["quarter_turns"])
        return cls(**values)


def _map_boxes(boxes: np.ndarray, move_points: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Boxes (N, 4) whose four corners are moved by ``move_points`` (grasp transform).

    The corners travel as zero-size grasps, so they follow exactly the same
    pixel mapping as the grasps; the new box is their axis-aligned hull.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if b.shape[0] == 0:
        return b.copy()
    xs = b[:, [0, 2, 2, 0]]
    ys = b[:, [1, 1, 3, 3]]
    points = np.zeros((b.shape[0] * 4, 5), dtype=np.float64)
    points[:, 0] = xs.ravel()
    points[:, 1] = ys.ravel()
    moved = move_points(points)[:, :2].reshape(-1, 4, 2)
    return np.concatenate([moved.min(axis=1), moved.max(axis=1)], axis=1)


def hflip(scene: SceneArrays) -> SceneArrays:
    """Flip image, depth, mask, boxes and grasps left-right (``img[:, ::-1]``)."""
    width = scene.shape[1]
    return SceneArrays(
        image=np.ascontiguousarray(scene.image[:, ::-1]),
        depth=None if scene.depth is None else np.ascontiguousarray(scene.depth[:, ::-1]),
        mask=None if scene.mask is None else np.ascontiguousarray(scene.mask[:, ::-1]),
        boxes=_map_boxes(scene.boxes, lambda g: hflip_grasps(g, width)),
        grasps=hflip_grasps(scene.grasps, width),
    )


def rot90(scene: SceneArrays, k: int) -> SceneArrays:
    """Turn everything ``k`` quarter turns counter-clockwise (``np.rot90(img, k)``).

    For odd ``k`` the result is (W, H).
    """
    shape = scene.shape

    def turn(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.ascontiguousarray(np.rot90(a, k, axes=(0, 1)))

    return SceneArrays(
        image=turn(scene.image),
        depth=turn(scene.depth),
        mask=turn(scene.mask),
        boxes=_map_boxes(scene.boxes, lambda g: rot90_grasps(g, shape, k)),
        grasps=rot90_grasps(scene.grasps, shape, k),
    )


def resize(scene: SceneArrays, scale: float) -> SceneArrays:
    """Resize by ``scale`` (same in x and y).

    The image is resampled bilinearly, depth and mask by nearest neighbour (no
    mixing of depths across edges or of object ids). Pixel centres map as
    ``x' = (x + 0.5) * s - 0.5`` (:func:`roigd.geometry.scale_grasps`), with
    ``s`` the exact ratio of the integer output size to the input size.
    """
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    height, width = scene.shape
    new_h, new_w = max(1, round(height * scale)), max(1, round(width * scale))
    sx, sy = new_w / width, new_h / height

    def nearest(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        rows = np.minimum(((np.arange(new_h) + 0.5) / sy).astype(np.int64), height - 1)
        cols = np.minimum(((np.arange(new_w) + 0.5) / sx).astype(np.int64), width - 1)
        return a[rows][:, cols].copy()

    image = np.asarray(Image.fromarray(scene.image).resize((new_w, new_h), Image.BILINEAR))
    return SceneArrays(
        image=image,
        depth=nearest(scene.depth),
        mask=nearest(scene.mask),
        boxes=_map_boxes(scene.boxes, lambda g: scale_grasps(g, sx, sy)),
        grasps=scale_grasps(scene.grasps, sx, sy),
    )


def rgb_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 RGB (H, W, 3) -> a float32 tensor (3, H, W) in [0, 1], always a copy (the array may be read-only,
    as ``np.asarray`` of a PIL image is, which torch would warn of wrapping)."""
    import torch  # here, so that importing this module (for AugmentConfig) stays light

    return torch.from_numpy(np.array(image, dtype=np.float32)).permute(2, 0, 1) / 255.0


def photometric(scene: SceneArrays, rng: np.random.Generator, config: AugmentConfig) -> SceneArrays:
    """Random brightness, contrast, saturation and hue of the RGB image only.

    Factors are drawn from ``rng`` in a fixed order, so the same generator
    state gives the same image.
    """
    import torch  # here, so that importing this module (for AugmentConfig) stays light
    from torchvision.transforms.v2 import functional as TF

    factors = rng.uniform(-1.0, 1.0, size=4)
    image = rgb_tensor(scene.image)
    image = TF.adjust_brightness(image, 1.0 + config.brightness * float(factors[0]))
    image = TF.adjust_contrast(image, 1.0 + config.contrast * float(factors[1]))
    image = TF.adjust_saturation(image, 1.0 + config.saturation * float(factors[2]))
    image = TF.adjust_hue(image, config.hue * float(factors[3]))
    out = (image.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()
    return replace(scene, image=np.ascontiguousarray(out))


def augment(scene: SceneArrays, rng: np.random.Generator, config: AugmentConfig) -> SceneArrays:
    """Photometric changes, then a random flip, then a random quarter turn.

    Draws from ``rng`` in a fixed order (photometric factors, flip, turn) and
    always draws all of them, so one switch does not shift the others' random
    numbers.
    """
    out = scene
    photo_rng = np.random.default_rng(rng.integers(0, 2**63))
    flip = bool(rng.random() < 0.5)
    turns = config.quarter_turns or (0,)
    k = int(turns[int(rng.integers(0, len(turns)))])
    if config.photometric:
        out = photometric(out, photo_rng, config)
    if config.hflip and flip:
        out = hflip(out)
    if k % 4:
        out = rot90(out, k)
    return out

