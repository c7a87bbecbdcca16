"""Cornell grasp data set reader.

Files (flat or in the distribution's numbered sub-folders) under ``root``:

- ``pcdXXXXr.png``: RGB, 640 x 480. Image id ``pcdXXXX``.
- ``pcdXXXXcpos.txt`` (required) / ``pcdXXXXcneg.txt`` (optional): four lines
  ``x y`` per rectangle, corners in Cornell order (p0 -> p1 the opening side).
  Rectangles holding NaN are skipped and counted in ``Annotation.skipped_grasps``.
- Depth: ``pcdXXXXd.tiff`` (float32 metres) if present, else the point cloud
  ``pcdXXXX.txt`` (PCD v0.7 ASCII, ``FIELDS x y z rgb index``, coordinates in
  millimetres, pixel ``row = index // width``, ``col = index % width``); the
  depth of a pixel is its distance ``sqrt(x^2 + y^2 + z^2) / 1000`` in metres,
  the conversion the common ``pcdXXXXd.tiff`` files were made with (the PCD's
  ``z`` axis is the robot base's vertical, not the viewing direction). NaN
  where the cloud has no point.

Each image shows one object (index 1). Its box, in order of preference:

1. a box file (``box_file``): lines ``pcdXXXX x1 y1 x2 y2`` in roigd pixels
   (pixel centres from 0, inclusive corners);
2. background subtraction (``background_dir`` holding the ``pcdbXXXXr.png``
   background images): the largest connected region where the image differs
   from its background by more than :attr:`BackgroundSubtraction.threshold`;
   used when the image's background is known (from the object map's last token
   or ``background_dir/backgroundMapping.txt``) and the region is big enough;
3. the extent of the grasp rectangles, clipped to the image.

Object map (``object_map``, the distribution's ``processedData/z.txt``): lines
``image_number object_id object_name ... [background.png]``, e.g.
``100 12 mug pcdb_0003r.png``; the image number may be written ``0100`` or
``pcd0100``; only the first three tokens and an optional last token ending in
``.png`` are read. It names the class (else ``"object"``) and groups images by
object for the object-wise splits (see :mod:`roigd.data.splits`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.data.io import (
    check_grasp,
    check_same_size,
    image_size,
    parse_number,
    parse_numbers,
    parse_table,
    read_depth_tiff,
    read_rgb,
    read_text_lines,
)
from roigd.data.splits import fold_split_ids
from roigd.errors import DataError
from roigd.geometry import corners_to_grasps, grasps_bounding_box
from roigd.records import Annotation, GraspObject, Sample

PCD_MM_PER_METRE = 1000.0
BACKGROUND_MAPPING_FILE = "backgroundMapping.txt"
DEFAULT_CLASS = "object"

_IMAGE_NAME = re.compile(r"^pcd(\d{4})r\.png$")
_IMAGE_NUMBER = re.compile(r"^(?:pcd)?(\d{1,4})(?:r\.png)?$")


@dataclass(frozen=True)
class BackgroundSubtraction:
    """Settings of the object box found by background subtraction.

    threshold: per-pixel difference (largest over R, G, B; 0..255) above which
        a pixel is foreground.
    opening: iterations of binary opening that remove speckle (pixels).
    min_area: smallest region (pixels) accepted as the object; smaller regions
        fall back to the grasps' extent.
    """

    threshold: int = 40
    opening: int = 2
    min_area: int = 200


@dataclass(frozen=True)
class ObjectInfo:
    """One image's entry of the object map."""

    object_id: str
    name: str
    background: str | None


def image_id_from_token(token: str) -> str | None:
    """``'pcd0100'`` from ``'100'``, ``'0100'``, ``'pcd0100'`` or ``'pcd0100r.png'``; None otherwise."""
    match = _IMAGE_NUMBER.match(token)
    return None if match is None else f"pcd{int(match.group(1)):04d}"


def read_object_map(path: str | Path) -> dict[str, ObjectInfo]:
    """Parse a ``z.txt``-style object map into ``{image id: ObjectInfo}``."""
    entries: dict[str, ObjectInfo] = {}
    for line in read_text_lines(path):
        if len(line.tokens) < 3:
            raise DataError(path, f"expected 'image_number object_id object_name ...', found {len(line.tokens)} values",
                            line=line.number)
        image_id = image_id_from_token(line.tokens[0])
        if image_id is None:
            raise DataError(path, f"{line.tokens[0]!r} is not an image number", line=line.number)
        last = line.tokens[-1]
        background = last if len(line.tokens) > 3 and last.lower().endswith(".png") else None
        info = ObjectInfo(object_id=line.tokens[1], name=line.tokens[2], background=background)
        if entries.get(image_id, info) != info:
            raise DataError(path, f"{image_id} is listed again with a different object", line=line.number)
        entries[image_id] = info
    return entries


def read_background_mapping(path: str | Path) -> dict[str, str]:
    """Parse ``backgroundMapping.txt`` (lines ``pcdXXXXr.png pcdb_XXXXr.png``) into ``{image id: file}``."""
    mapping = {}
    for line in read_text_lines(path):
        image_id = image_id_from_token(line.tokens[0])
        if image_id is None or len(line.tokens) < 2:
            raise DataError(path, "expected 'pcdXXXXr.png background.png'", line=line.number)
        mapping[image_id] = line.tokens[1]
    return mapping


def read_box_file(path: str | Path) -> dict[str, np.ndarray]:
    """Parse a box file (lines ``pcdXXXX x1 y1 x2 y2``, roigd pixels) into ``{image id: (4,) box}``."""
    boxes = {}
    for line in read_text_lines(path):
        if len(line.tokens) != 5:
            raise DataError(path, f"expected 'pcdXXXX x1 y1 x2 y2', found {len(line.tokens)} values", line=line.number)
        image_id = image_id_from_token(line.tokens[0])
        if image_id is None:
            raise DataError(path, f"{line.tokens[0]!r} is not an image id", line=line.number)
        box = np.array([parse_number(t, path, line.number) for t in line.tokens[1:]])
        if not np.all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
            raise DataError(path, f"invalid box {box.tolist()}", line=line.number)
        boxes[image_id] = box
    return boxes


def read_rectangles(path: str | Path) -> tuple[np.ndarray, int]:
    """Grasps (N, 5) from a ``cpos``/``cneg`` file and the number of rectangles skipped for NaN."""
    lines = read_text_lines(path)
    if len(lines) % 4:
        start = lines[len(lines) - len(lines) % 4]
        raise DataError(path, f"{len(lines)} corner lines is not a multiple of 4 (incomplete rectangle)",
                        line=start.number)
    grasps, skipped = [], 0
    for first in range(0, len(lines), 4):
        group = lines[first:first + 4]
        corners = np.stack([parse_numbers(line, path, 2) for line in group])
        if np.isnan(corners).any():
            skipped += 1
            continue
        grasp = corners_to_grasps(corners[None])[0]
        check_grasp(grasp, path, group[0].number)
        grasps.append(grasp)
    return np.array(grasps, dtype=np.float64).reshape(-1, 5), skipped


def read_pcd_depth(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Depth (H, W) float32 metres from a Cornell ASCII point cloud; NaN where no point."""
    lines = read_text_lines(path)
    fields: list[str] = []
    data_start = None
    for position, line in enumerate(lines):
        keyword = line.tokens[0].upper()
        if keyword == "FIELDS":
            fields = [t.lower() for t in line.tokens[1:]]
        elif keyword == "DATA":
            if len(line.tokens) < 2 or line.tokens[1].lower() != "ascii":
                raise DataError(path, "only ASCII point clouds are supported", line=line.number)
            data_start = position + 1
            break
    if data_start is None or not {"x", "y", "z", "index"} <= set(fields):
        raise DataError(path, "not a PCD point cloud with FIELDS x y z ... index and DATA ascii")
    height, width = shape
    data = lines[data_start:]
    table = parse_table(data, path, len(fields))
    x, y, z, index = (table[:, fields.index(f)] for f in ("x", "y", "z", "index"))
    bad = np.nonzero((index != np.round(index)) | (index < 0) | (index >= height * width))[0]
    if bad.size:
        raise DataError(path, f"pixel index {index[bad[0]]:g} outside a {height}x{width} image",
                        line=data[bad[0]].number)
    depth = np.full(height * width, np.nan, dtype=np.float32)
    depth[index.astype(np.int64)] = np.sqrt(x * x + y * y + z * z) / PCD_MM_PER_METRE
    return depth.reshape(height, width)


def object_box_from_background(image: np.ndarray, background: np.ndarray,
                               settings: BackgroundSubtraction) -> np.ndarray | None:
    """Box (x1, y1, x2, y2) of the largest region differing from ``background``; None if too small.

    ``image`` and ``background`` are (H, W, 3) uint8 of the same size.
    """
    from scipy import ndimage

    difference = np.abs(image.astype(np.int16) - background.astype(np.int16)).max(axis=2)
    foreground = difference > settings.threshold
    if settings.opening > 0:
        foreground = ndimage.binary_opening(foreground, iterations=settings.opening)
    labels, count = ndimage.label(foreground)
    if count == 0:
        return None
    areas = np.bincount(labels.ravel())[1:]
    largest = int(np.argmax(areas)) + 1
    if areas[largest - 1] < settings.min_area:
        return None
    rows, cols = np.nonzero(labels == largest)
    return np.array([cols.min(), rows.min(), cols.max(), rows.max()], dtype=np.float64)


def _grasp_extent_box(grasps: np.ndarray, size: tuple[int, int], path: Path) -> np.ndarray:
    if grasps.shape[0] == 0:
        raise DataError(path, "no valid rectangle to place the object box; give a box file or backgrounds")
    height, width = size
    box = grasps_bounding_box(grasps)
    return np.clip(box, 0.0, [width - 1, height - 1, width - 1, height - 1])


class CornellDataset(GraspDataset):
    """Reader of the Cornell grasp data set (one object per image, index 1).

    root: folder holding ``pcdXXXXr.png`` and their files (sub-folders are searched).
    background_dir: folder of background images, for boxes by background subtraction.
    box_file: a box file (see the module docstring), preferred over the others.
    object_map: a ``z.txt``-style object map: class names and object-wise splits.
    background: settings of the background subtraction.
    """

    format_name = "cornell"
    single_object = True

    def __init__(self, root: str | Path, background_dir: str | Path | None = None,
                 box_file: str | Path | None = None, object_map: str | Path | None = None,
                 background: BackgroundSubtraction = BackgroundSubtraction()) -> None:
        root = Path(root)
        if not root.is_dir():
            raise DataError(root, "no such folder")
        self._images: dict[str, Path] = {}
        for path in sorted(root.rglob("pcd*r.png")):
            match = _IMAGE_NAME.match(path.name)
            if match is None:
                continue
            image_id = f"pcd{match.group(1)}"
            if image_id in self._images:
                raise DataError(path, f"image {image_id} appears twice (also {self._images[image_id]})")
            self._images[image_id] = path
        if not self._images:
            raise DataError(root, "no Cornell images (pcdXXXXr.png) in this folder")
        self.object_map_path = None if object_map is None else Path(object_map)
        self.objects_by_image = {} if object_map is None else read_object_map(object_map)
        self.boxes = {} if box_file is None else read_box_file(box_file)
        self.background_dir = None if background_dir is None else Path(background_dir)
        self.background_settings = background
        self.background_files = self._background_files()
        super().__init__(root, sorted(self._images))

    def _background_files(self) -> dict[str, str]:
        if self.background_dir is None:
            return {}
        if not self.background_dir.is_dir():
            raise DataError(self.background_dir, "no such folder")
        mapping_path = self.background_dir / BACKGROUND_MAPPING_FILE
        files = read_background_mapping(mapping_path) if mapping_path.is_file() else {}
        files.update({i: o.background for i, o in self.objects_by_image.items() if o.background})
        return files

    # -- files ----------------------------------------------------------------

    def image_path(self, image_id: str) -> Path:
        """Path of ``pcdXXXXr.png``."""
        self.position(image_id)
        return self._images[image_id]

    def _sibling(self, image_id: str, suffix: str) -> Path:
        return self.image_path(image_id).with_name(f"{image_id}{suffix}")

    def _background_path(self, image_id: str) -> Path | None:
        name = self.background_files.get(image_id)
        if name is None or self.background_dir is None:
            return None
        for candidate in (name, name.replace("_", "")):
            if (self.background_dir / candidate).is_file():
                return self.background_dir / candidate
        raise DataError(self.background_dir / name, f"no such file (background of {image_id})")

    # -- reading --------------------------------------------------------------

    def _object_box(self, image_id: str, grasps: np.ndarray, size: tuple[int, int],
                    image: np.ndarray | None) -> np.ndarray:
        if image_id in self.boxes:
            return self.boxes[image_id]
        background_path = self._background_path(image_id)
        if background_path is not None:
            pixels = read_rgb(self.image_path(image_id)) if image is None else image
            background = read_rgb(background_path)
            check_same_size(pixels, background, background_path, "background")
            box = object_box_from_background(pixels, background, self.background_settings)
            if box is not None:
                return box
        return _grasp_extent_box(grasps, size, self._sibling(image_id, "cpos.txt"))

    def _annotation(self, image_id: str, image: np.ndarray | None) -> Annotation:
        path = self.image_path(image_id)
        size = image_size(path) if image is None else image.shape[:2]
        grasps, skipped = read_rectangles(self._sibling(image_id, "cpos.txt"))
        negatives = np.zeros((0, 5))
        neg_path = self._sibling(image_id, "cneg.txt")
        if neg_path.is_file():
            negatives, _ = read_rectangles(neg_path)
        info = self.objects_by_image.get(image_id)
        obj = GraspObject(index=1, name=DEFAULT_CLASS if info is None else info.name,
                          box=self._object_box(image_id, grasps, size, image))
        return Annotation(image_id=image_id, size=tuple(size), objects=(obj,), grasps=grasps,
                          grasp_owner=np.zeros(grasps.shape[0], dtype=np.int64),
                          negative_grasps=negatives, skipped_grasps=skipped)

    def load_annotation(self, image_id: str) -> Annotation:
        """The object, its positive grasps (cpos) and the negative rectangles (cneg) of one image."""
        return self._annotation(image_id, None)

    def load_depth(self, image_id: str, shape: tuple[int, int]) -> np.ndarray | None:
        """Depth (H, W) float32 metres from ``pcdXXXXd.tiff`` or the point cloud; None if neither exists."""
        tiff = self._sibling(image_id, "d.tiff")
        if tiff.is_file():
            depth = read_depth_tiff(tiff)
            check_same_size(np.empty(shape), depth, tiff, "depth")
            return depth
        cloud = self._sibling(image_id, ".txt")
        return read_pcd_depth(cloud, shape) if cloud.is_file() else None

    def load_sample(self, image_id: str) -> Sample:
        """Image, depth (if any file gives it) and annotation of one image."""
        path = self.image_path(image_id)
        image = read_rgb(path)
        depth = self.load_depth(image_id, image.shape[:2])
        return Sample(annotation=self._annotation(image_id, image), image=image, depth=depth, path=path)

    # -- splits ---------------------------------------------------------------

    def object_of(self, image_id: str) -> str:
        """Object id of an image from the object map; DataError without a map or an entry."""
        if self.object_map_path is None:
            raise DataError(self.root, "object-wise splits need an object map (object_map=z.txt)")
        info = self.objects_by_image.get(image_id)
        if info is None:
            raise DataError(self.object_map_path, f"no entry for image {image_id}")
        return info.object_id

    def split_ids(self, name: str) -> list[str]:
        """Ids of ``'all'``, ``'iw-<k>-train|test'`` or ``'ow-<k>-train|test'`` (k in 0..4).

        Folds are drawn over every image of ``root``, so a subset's folds are
        the full set's folds restricted to the subset.
        """
        if name == "all":
            return list(self.ids)
        return fold_split_ids(name, list(self._images), self._position, self.object_of, "cornell", self.root)
