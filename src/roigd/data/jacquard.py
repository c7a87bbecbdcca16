"""Jacquard grasp data set reader.

Under ``root`` (searched recursively), one folder per object (a ShapeNet id)
holding per view ``k``:

- ``<k>_<id>_RGB.png`` (1024 x 1024); the image id is ``<k>_<id>``;
- ``<k>_<id>_mask.png`` (0 / 255): the object; its box is the bounding box of
  the nonzero pixels and ``Sample.mask`` holds 1 there;
- ``<k>_<id>_perfect_depth.tiff`` / ``<k>_<id>_stereo_depth.tiff``: float32
  metres (stereo uses -1 for missing, read as NaN);
- ``<k>_<id>_grasps.txt``: lines ``x;y;theta;w;h`` (pixels, degrees). The
  file's theta turns clockwise on screen, so ours is ``-theta`` (normalised).
  The lines that repeat a grasp with other jaw sizes ``h`` are kept as
  separate ground-truth rectangles.

One object per image (index 1, class ``"object"``). Splits: ``'all'``,
image-wise ``'iw-<k>-train|test'`` and object-wise ``'ow-<k>-train|test'``
5-fold, the object being the folder (see :mod:`roigd.data.splits`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.data.io import (
    check_grasp,
    check_same_size,
    image_size,
    parse_table,
    read_depth_tiff,
    read_mask,
    read_rgb,
    read_text_lines,
)
from roigd.data.splits import fold_split_ids
from roigd.errors import DataError, UsageError
from roigd.geometry import normalize_angle
from roigd.records import Annotation, GraspObject, Sample

DEPTH_KINDS = ("perfect", "stereo")
STEREO_MISSING = -1.0
DEFAULT_CLASS = "object"
_RGB_SUFFIX = "_RGB.png"


def read_jacquard_grasps(path: str | Path) -> np.ndarray:
    """Grasps (N, 5) in roigd's convention from a ``_grasps.txt`` file (theta sign flipped)."""
    lines = read_text_lines(path, separator=";")
    table = parse_table(lines, path, 5)  # x; y; theta; w; h
    grasps = table[:, [0, 1, 3, 4, 2]]
    grasps[:, 4] = normalize_angle(-grasps[:, 4])
    for grasp, line in zip(grasps, lines):
        check_grasp(grasp, path, line.number)
    return grasps.reshape(-1, 5)


def box_from_mask(mask: np.ndarray, path: str | Path) -> np.ndarray:
    """Box (x1, y1, x2, y2) in pixels of the nonzero pixels of an (H, W) mask; DataError if empty."""
    rows = np.nonzero(mask.any(axis=1))[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    if rows.size == 0:
        raise DataError(path, "mask is empty (no object pixel)")
    return np.array([cols[0], rows[0], cols[-1], rows[-1]], dtype=np.float64)


class JacquardDataset(GraspDataset):
    """Reader of the Jacquard data set.

    root: folder of object folders (searched recursively for ``*_RGB.png``).
    depth: which depth to load, ``'perfect'`` (rendered) or ``'stereo'``
        (simulated stereo, NaN where missing), or None for no depth.
    """

    format_name = "jacquard"
    single_object = True

    def __init__(self, root: str | Path, depth: str | None = "perfect") -> None:
        root = Path(root)
        if not root.is_dir():
            raise DataError(root, "no such folder")
        if depth is not None and depth not in DEPTH_KINDS:
            raise UsageError(f"Jacquard depth must be one of {', '.join(DEPTH_KINDS)} or None, got {depth!r}")
        self.depth_kind = depth
        self._prefix: dict[str, Path] = {}
        self._object: dict[str, str] = {}
        for path in sorted(root.rglob(f"*{_RGB_SUFFIX}")):
            image_id = path.name[: -len(_RGB_SUFFIX)]
            if image_id in self._prefix:
                raise DataError(path, f"image {image_id} appears twice (also {self._prefix[image_id]}{_RGB_SUFFIX})")
            self._prefix[image_id] = path.with_name(image_id)
            self._object[image_id] = path.parent.name
        if not self._prefix:
            raise DataError(root, "no Jacquard images (*_RGB.png) in this folder")
        super().__init__(root, sorted(self._prefix))

    def file_path(self, image_id: str, suffix: str) -> Path:
        """Path of one of an image's files, e.g. ``file_path(i, '_mask.png')``."""
        self.position(image_id)
        prefix = self._prefix[image_id]
        return prefix.with_name(prefix.name + suffix)

    def object_of(self, image_id: str) -> str:
        """The object (folder name) an image shows."""
        self.position(image_id)
        return self._object[image_id]

    def _mask(self, image_id: str, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Binary (H, W) int32 mask (1 on the object) and its box."""
        path = self.file_path(image_id, "_mask.png")
        mask = (read_mask(path) > 0).astype(np.int32)
        if mask.shape != tuple(size):
            raise DataError(path, f"mask {mask.shape[0]}x{mask.shape[1]} does not match image {size[0]}x{size[1]}")
        return mask, box_from_mask(mask, path)

    def _annotation(self, image_id: str, size: tuple[int, int], box: np.ndarray) -> Annotation:
        grasps = read_jacquard_grasps(self.file_path(image_id, "_grasps.txt"))
        obj = GraspObject(index=1, name=DEFAULT_CLASS, box=box)
        return Annotation(image_id=image_id, size=tuple(size), objects=(obj,), grasps=grasps,
                          grasp_owner=np.zeros(grasps.shape[0], dtype=np.int64))

    def load_annotation(self, image_id: str) -> Annotation:
        """The object (box from the mask) and its grasps; reads the mask, not the image."""
        size = image_size(self.file_path(image_id, _RGB_SUFFIX))
        _, box = self._mask(image_id, size)
        return self._annotation(image_id, size, box)

    def load_sample(self, image_id: str) -> Sample:
        """Image, mask (1 on the object), chosen depth and annotation of one image."""
        path = self.file_path(image_id, _RGB_SUFFIX)
        image = read_rgb(path)
        mask, box = self._mask(image_id, image.shape[:2])
        depth = None
        if self.depth_kind is not None:
            depth_path = self.file_path(image_id, f"_{self.depth_kind}_depth.tiff")
            missing = STEREO_MISSING if self.depth_kind == "stereo" else None
            depth = read_depth_tiff(depth_path, missing_value=missing)
            check_same_size(image, depth, depth_path, "depth")
        return Sample(annotation=self._annotation(image_id, image.shape[:2], box), image=image,
                      depth=depth, mask=mask, path=path)

    def split_ids(self, name: str) -> list[str]:
        """Ids of ``'all'``, ``'iw-<k>-train|test'`` or ``'ow-<k>-train|test'`` (k in 0..4, object = folder).

        Folds are drawn over every image of ``root``, so a subset's folds are
        the full set's folds restricted to the subset.
        """
        if name == "all":
            return list(self.ids)
        return fold_split_ids(name, list(self._prefix), self._position, self._object.__getitem__, "jacquard",
                              self.root)
