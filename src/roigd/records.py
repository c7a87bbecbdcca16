"""The one sample record that every reader returns.

Boxes are ``(x1, y1, x2, y2)`` in the pixel coordinates of
:mod:`roigd.geometry` (the top-left pixel's centre is ``(0, 0)``); a box spans
from the centre of its first pixel to the centre of its last (so VOC's 1-based
``xmin`` becomes ``xmin - 1``). Grasps are (G, 5) rows ``(x, y, w, h, theta)``
in the same pixels; ``grasp_owner[g]`` is the *position* in ``objects`` of the
object that grasp ``g`` picks up. Depth is float32 metres with NaN where
missing. An instance mask holds each object's ``index`` (0 is background).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roigd.geometry import as_grasps


@dataclass(frozen=True)
class GraspObject:
    """One object of a scene.

    index: the object's id within its image (VMRD ``<index>``; 1 for
        single-object data sets); also its value in the instance mask.
    name: class name.
    box: (4,) float64 ``x1, y1, x2, y2`` in pixels.
    parents: indices of the objects it lies on (VMRD ``father``).
    children: indices of the objects lying on it (VMRD ``children``).
    """

    index: int
    name: str
    box: np.ndarray
    parents: tuple[int, ...] = ()
    children: tuple[int, ...] = ()


@dataclass(frozen=True)
class Annotation:
    """Everything known about an image except its pixels.

    image_id: the id predictions files use (see ``docs/formats.md``).
    size: (height, width) of the image in pixels.
    objects: the objects, in file order.
    grasps: (G, 5) positive grasps.
    grasp_owner: (G,) int64 positions in ``objects``.
    negative_grasps: (Q, 5) rectangles labelled not graspable (Cornell
        ``cneg``), kept for display only.
    skipped_grasps: rectangles in the files that were left out (NaN).
    """

    image_id: str
    size: tuple[int, int]
    objects: tuple[GraspObject, ...]
    grasps: np.ndarray
    grasp_owner: np.ndarray
    negative_grasps: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    skipped_grasps: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "grasps", as_grasps(self.grasps))
        owner = np.asarray(self.grasp_owner, dtype=np.int64).reshape(-1)
        object.__setattr__(self, "grasp_owner", owner)
        if owner.shape[0] != self.grasps.shape[0]:
            raise ValueError(f"{self.grasps.shape[0]} grasps but {owner.shape[0]} owners")
        if owner.size and (owner.min() < 0 or owner.max() >= len(self.objects)):
            raise ValueError("grasp_owner names a position outside objects")

    @property
    def boxes(self) -> np.ndarray:
        """(N, 4) float64 object boxes."""
        if not self.objects:
            return np.zeros((0, 4), dtype=np.float64)
        return np.stack([np.asarray(o.box, dtype=np.float64) for o in self.objects])

    @property
    def class_names(self) -> list[str]:
        """Class name of each object, in order."""
        return [o.name for o in self.objects]

    def grasps_of(self, position: int) -> np.ndarray:
        """(G_i, 5) grasps owned by the object at ``position`` in ``objects``."""
        return self.grasps[self.grasp_owner == position]


@dataclass(frozen=True)
class Sample:
    """An image with its annotation.

    image: (H, W, 3) uint8 RGB.
    depth: (H, W) float32 metres, NaN where missing, or None.
    mask: (H, W) int32 instance mask of object indices (0 background), or None.
    path: the image file it was read from, if any.
    """

    annotation: Annotation
    image: np.ndarray
    depth: np.ndarray | None = None
    mask: np.ndarray | None = None
    path: Path | None = None

    @property
    def image_id(self) -> str:
        return self.annotation.image_id

    @property
    def objects(self) -> tuple[GraspObject, ...]:
        return self.annotation.objects

    @property
    def grasps(self) -> np.ndarray:
        return self.annotation.grasps

    @property
    def grasp_owner(self) -> np.ndarray:
        return self.annotation.grasp_owner


def mask_value_at(mask: np.ndarray, x: float, y: float) -> int:
    """The instance-mask value (an object's ``index``, 0 = none) at the pixel nearest (x, y) px.

    mask: (H, W) ints. Pixel centres sit at integers, so (x, y) rounds to
    column ``round(x)``, row ``round(y)``; 0 outside the image or for a non-finite point.
    """
    if not (np.isfinite(x) and np.isfinite(y)):
        return 0
    col, row = int(round(float(x))), int(round(float(y)))
    if 0 <= row < mask.shape[0] and 0 <= col < mask.shape[1]:
        return int(mask[row, col])
    return 0


def centre_covered(mask: np.ndarray, obj: GraspObject) -> bool:
    """Whether the pixel at the centre of ``obj.box`` shows another object (neither ``obj`` nor background).

    Then the grasp closest to the box centre may well be the other object's: the case the
    paper's cascade gets wrong (:mod:`roigd.evaluation.affiliation`).
    """
    x1, y1, x2, y2 = (float(v) for v in obj.box)
    return mask_value_at(mask, (x1 + x2) / 2.0, (y1 + y2) / 2.0) not in (0, obj.index)
