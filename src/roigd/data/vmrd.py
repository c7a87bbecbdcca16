"""VMRD layout (Visual Manipulation Relationship Dataset, with grasps): reader and writer.

Layout under ``root`` (see ``docs/formats.md``)::

    JPEGImages/<id>.jpg        RGB image
    Annotations/<id>.xml       VOC-style objects: name, index, 1-based bndbox, father, children
    Grasps/<id>.txt            per line: x1 y1 ... x4 y4 (Cornell corner order) owner-index [extra]
    ImageSets/Main/<name>.txt  one id per line (trainval, test, train, val, ...)
    Depth/<id>.png             optional: uint16 millimetres, 0 = missing
    Masks/<id>.png             optional: instance mask of object indices, 0 = background

Our synthetic scenes are written in this layout by :func:`write_sample` and
:func:`write_image_sets`. Boxes in the XML are VOC's 1-based pixels, so our box
(pixel centres from 0) is ``bndbox - 1``. Grasp lines name their owner by the
object's ``index``; the reader turns it into the position in ``objects``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.data.io import (
    MIN_GRASP_SIDE,
    TextLine,
    check_grasp,
    check_same_size,
    image_size,
    parse_index,
    parse_numbers,
    read_depth_png_mm,
    read_mask,
    read_rgb,
    read_text_lines,
    write_depth_png_mm,
    write_mask_png,
    write_rgb_jpeg,
)
from roigd.errors import DataError
from roigd.fileio import atomic_write_text
from roigd.geometry import corners_to_grasps, grasps_to_corners
from roigd.records import Annotation, GraspObject, Sample

IMAGES_DIR = "JPEGImages"
ANNOTATIONS_DIR = "Annotations"
GRASPS_DIR = "Grasps"
DEPTH_DIR = "Depth"
MASKS_DIR = "Masks"
IMAGE_SETS_DIR = Path("ImageSets") / "Main"

GRASP_DECIMALS = 4
"""Decimals of the corner coordinates written in grasp files (pixels)."""

_SPLIT_ORDER = ("trainval", "train", "val", "test")


# ----------------------------------------------------------------------------
# Writer
# ----------------------------------------------------------------------------

def _fmt(value: float, decimals: int = GRASP_DECIMALS) -> str:
    """A number with up to ``decimals`` decimals, trailing zeros dropped ('12', '3.25')."""
    text = f"{float(value):.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
    element = ET.SubElement(parent, tag)
    if text is not None:
        element.text = text
    return element


def annotation_xml(annotation: Annotation, filename: str) -> str:
    """The VOC-style XML text of an annotation (boxes written 1-based: our box + 1)."""
    height, width = annotation.size
    root = ET.Element("annotation")
    _sub(root, "filename", filename)
    size = _sub(root, "size")
    _sub(size, "width", str(int(width)))
    _sub(size, "height", str(int(height)))
    _sub(size, "depth", "3")
    for obj in annotation.objects:
        node = _sub(root, "object")
        _sub(node, "name", obj.name)
        _sub(node, "index", str(int(obj.index)))
        box = _sub(node, "bndbox")
        for tag, value in zip(("xmin", "ymin", "xmax", "ymax"), np.asarray(obj.box, dtype=np.float64)):
            _sub(box, tag, _fmt(value + 1.0))
        father = _sub(node, "father")
        for index in obj.parents:
            _sub(father, "num", str(int(index)))
        children = _sub(node, "children")
        for index in obj.children:
            _sub(children, "num", str(int(index)))
        _sub(node, "difficult", "0")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def grasp_lines(annotation: Annotation) -> str:
    """Grasp file text: 8 corner coordinates (Cornell order) then the owner's index, per line."""
    corners = grasps_to_corners(annotation.grasps).reshape(-1, 8)
    lines = []
    for row, owner in zip(corners, annotation.grasp_owner):
        coords = " ".join(f"{v:.{GRASP_DECIMALS}f}" for v in row)
        lines.append(f"{coords} {int(annotation.objects[int(owner)].index)}\n")
    return "".join(lines)


def write_sample(root: Path, sample: Sample, jpeg_quality: int = 95) -> None:
    """Write one sample into the VMRD layout under ``root``, every file atomically.

    Writes ``JPEGImages/<id>.jpg``, ``Grasps/<id>.txt``, ``Depth/<id>.png``
    (uint16 mm, when ``sample.depth`` is set), ``Masks/<id>.png`` (when
    ``sample.mask`` is set) and last ``Annotations/<id>.xml``, so an
    annotation on disk means the image's other files are complete. Grasp
    corners are written with :data:`GRASP_DECIMALS` decimals, depth to the
    millimetre. ValueError for duplicate object indices, an index 0 with a
    mask, or an image whose size is not ``annotation.size``.
    """
    root = Path(root)
    ann = sample.annotation
    image_id = ann.image_id
    indices = [obj.index for obj in ann.objects]
    if len(set(indices)) != len(indices):
        raise ValueError(f"{image_id}: object indices must be unique, got {indices}")
    if sample.mask is not None and 0 in indices:
        raise ValueError(f"{image_id}: object index 0 cannot appear in an instance mask (0 is background)")
    if tuple(sample.image.shape[:2]) != tuple(ann.size):
        raise ValueError(f"{image_id}: image {sample.image.shape[:2]} does not match annotation size {ann.size}")
    depth_path = root / DEPTH_DIR / f"{image_id}.png"
    mask_path = root / MASKS_DIR / f"{image_id}.png"
    if sample.depth is not None:
        check_same_size(sample.image, sample.depth, depth_path, "depth")
    if sample.mask is not None:
        check_same_size(sample.image, sample.mask, mask_path, "mask")
    filename = f"{image_id}.jpg"
    write_rgb_jpeg(root / IMAGES_DIR / filename, sample.image, quality=jpeg_quality)
    if sample.depth is not None:
        write_depth_png_mm(depth_path, sample.depth)
    if sample.mask is not None:
        write_mask_png(mask_path, sample.mask)
    atomic_write_text(root / GRASPS_DIR / f"{image_id}.txt", grasp_lines(ann))
    atomic_write_text(root / ANNOTATIONS_DIR / f"{image_id}.xml", annotation_xml(ann, filename))


def write_image_sets(root: Path, splits: dict[str, list[str]]) -> None:
    """Write ``ImageSets/Main/<name>.txt`` (one id a line) for each named split."""
    for name, ids in splits.items():
        atomic_write_text(Path(root) / IMAGE_SETS_DIR / f"{name}.txt", "".join(f"{i}\n" for i in ids))


# ----------------------------------------------------------------------------
# Reader
# ----------------------------------------------------------------------------

def _text_of(node: ET.Element, tag: str, path: Path, required: bool = True) -> str | None:
    child = node.find(tag)
    if child is None or child.text is None or not child.text.strip():
        if required:
            raise DataError(path, f"<{node.tag}> has no <{tag}>")
        return None
    return child.text.strip()


def _xml_number(node: ET.Element, tag: str, path: Path) -> float:
    text = _text_of(node, tag, path)
    try:
        return float(text)
    except ValueError:
        raise DataError(path, f"<{tag}> {text!r} is not a number") from None


def _xml_int(text: str, tag: str, path: Path) -> int:
    try:
        value = float(text)
    except ValueError:
        raise DataError(path, f"<{tag}> {text!r} is not an integer") from None
    if not np.isfinite(value) or value != int(value):
        raise DataError(path, f"<{tag}> {text!r} is not an integer")
    return int(value)


def _relation(node: ET.Element, tag: str, path: Path) -> tuple[int, ...]:
    """Indices listed under ``<father>`` / ``<children>``: ``<num>`` children or plain text."""
    holder = node.find(tag)
    if holder is None:
        return ()
    texts = [n.text.strip() for n in holder.findall("num") if n.text and n.text.strip()]
    if not texts and holder.text and holder.text.strip():
        texts = holder.text.split()
    return tuple(_xml_int(t, tag, path) for t in texts)


def _parse_object(node: ET.Element, path: Path) -> GraspObject:
    index = _xml_int(_text_of(node, "index", path), "index", path)
    bndbox = node.find("bndbox")
    if bndbox is None:
        raise DataError(path, f"object {index} has no <bndbox>")
    box = np.array([_xml_number(bndbox, t, path) for t in ("xmin", "ymin", "xmax", "ymax")]) - 1.0
    if not np.all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
        raise DataError(path, f"object {index} has an invalid box {(box + 1.0).tolist()}")
    return GraspObject(
        index=index,
        name=_text_of(node, "name", path),
        box=box,
        parents=_relation(node, "father", path),
        children=_relation(node, "children", path),
    )


def _parse_size(root: ET.Element, path: Path) -> tuple[int, int] | None:
    size = root.find("size")
    if size is None:
        return None
    width, height = _text_of(size, "width", path, False), _text_of(size, "height", path, False)
    if width is None or height is None:
        return None
    h, w = _xml_int(height, "height", path), _xml_int(width, "width", path)
    return (h, w) if h > 0 and w > 0 else None


def _grasps_from_lines(lines: Iterable[TextLine], path: Path,
                       positions: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Grasps (G, 5) and owner positions (G,) from grasp-file lines; owners map index -> position.

    All lines are converted at once; only when something is wrong does the
    line-by-line check run, to name the line.
    """
    lines = list(lines)
    if not lines:
        return np.zeros((0, 5), dtype=np.float64), np.zeros(0, dtype=np.int64)
    try:
        table = np.array([line.tokens[:9] for line in lines], dtype=np.float64)
    except ValueError:
        table = None
    if table is not None and table.shape == (len(lines), 9):
        owner_index = table[:, 8]
        lookup = {float(k): v for k, v in positions.items()}
        owners = np.array([lookup.get(o, -1) for o in owner_index], dtype=np.int64)
        grasps = corners_to_grasps(table[:, :8].reshape(-1, 4, 2))
        if (owners >= 0).all() and np.isfinite(grasps).all() and (grasps[:, 2:4] > MIN_GRASP_SIDE).all():
            return grasps, owners
    return _grasps_line_by_line(lines, path, positions)


def _grasps_line_by_line(lines: list[TextLine], path: Path,
                         positions: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`_grasps_from_lines`, one line at a time: raises DataError at the first bad line."""
    grasps, owners = [], []
    for line in lines:
        values = parse_numbers(line, path, 9, allow_extra=True)[:8]
        owner = parse_index(line.tokens[8], path, line.number)
        if owner not in positions:
            raise DataError(path, f"owner index {owner} names no object (indices: {sorted(positions)})",
                            line=line.number)
        if not np.all(np.isfinite(values)):
            raise DataError(path, "grasp corners hold a non-finite value", line=line.number)
        grasp = corners_to_grasps(values.reshape(1, 4, 2))[0]
        check_grasp(grasp, path, line.number)
        grasps.append(grasp)
        owners.append(positions[owner])
    return np.array(grasps, dtype=np.float64).reshape(-1, 5), np.array(owners, dtype=np.int64)


class VMRDDataset(GraspDataset):
    """Reader of the VMRD layout (the real data set and our synthetic scenes).

    ``split``: the name of an ``ImageSets/Main/<split>.txt`` file; None lists
    the ids of every such file (union, in the order trainval, train, val,
    test, then the others by name), or every ``Annotations/*.xml`` when there
    is no ``ImageSets/Main`` folder.
    """

    format_name = "vmrd"

    def __init__(self, root: str | Path, split: str | None = None) -> None:
        root = Path(root)
        if not (root / ANNOTATIONS_DIR).is_dir():
            raise DataError(root / ANNOTATIONS_DIR, "no such folder (not a VMRD-layout data set)")
        self.root = root
        ids = self._all_ids() if split is None else self._split_file_ids(split)
        super().__init__(root, ids)

    # -- ids and splits -------------------------------------------------------

    def _split_files(self) -> dict[str, Path]:
        folder = self.root / IMAGE_SETS_DIR
        if not folder.is_dir():
            return {}
        files = {p.stem: p for p in sorted(folder.glob("*.txt"))}
        order = [n for n in _SPLIT_ORDER if n in files] + [n for n in files if n not in _SPLIT_ORDER]
        return {name: files[name] for name in order}

    def _read_id_file(self, path: Path) -> list[str]:
        ids = []
        for line in read_text_lines(path):
            image_id = line.tokens[0]
            if not (self.root / ANNOTATIONS_DIR / f"{image_id}.xml").is_file():
                raise DataError(path, f"image {image_id!r} has no {ANNOTATIONS_DIR}/{image_id}.xml", line=line.number)
            ids.append(image_id)
        return ids

    def _all_ids(self) -> list[str]:
        files = self._split_files()
        if not files:
            return sorted(p.stem for p in (self.root / ANNOTATIONS_DIR).glob("*.xml"))
        seen: dict[str, None] = {}
        for path in files.values():
            seen.update((i, None) for i in self._read_id_file(path))
        return list(seen)

    def _split_file_ids(self, name: str) -> list[str]:
        files = self._split_files()
        if name in files:
            return self._read_id_file(files[name])
        if name == "trainval" and "train" in files and "val" in files:
            return list(dict.fromkeys(self._read_id_file(files["train"]) + self._read_id_file(files["val"])))
        known = ", ".join(["all", *files])
        raise DataError(self.root / IMAGE_SETS_DIR, f"unknown split {name!r} for vmrd (known: {known})")

    def split_ids(self, name: str) -> list[str]:
        """Ids of ``'all'`` (this reader's ids) or of an ``ImageSets/Main/<name>.txt`` file."""
        if name == "all":
            return list(self.ids)
        return self._split_file_ids(name)

    # -- reading --------------------------------------------------------------

    def _parse_xml(self, image_id: str) -> tuple[ET.Element, Path]:
        path = self.root / ANNOTATIONS_DIR / f"{image_id}.xml"
        if not path.is_file():
            raise DataError(path, "no such file")
        try:
            return ET.parse(path).getroot(), path
        except ET.ParseError as exc:
            raise DataError(path, f"malformed XML ({exc})") from None

    def image_path(self, image_id: str, xml_root: ET.Element | None = None) -> Path:
        """The image file of ``image_id``: the XML's ``<filename>`` if present there, else ``<id>.jpg``."""
        folder = self.root / IMAGES_DIR
        names = []
        if xml_root is not None and xml_root.findtext("filename"):
            names.append(xml_root.findtext("filename").strip())
        names += [f"{image_id}.jpg", f"{image_id}.jpeg", f"{image_id}.png"]
        for name in names:
            if (folder / name).is_file():
                return folder / name
        return folder / f"{image_id}.jpg"

    def check_files(self, image_id: str) -> None:
        """Read the annotation of ``image_id``; DataError naming ``JPEGImages/<file>`` when its image is missing.

        An annotation with a ``<size>`` is read without its image, so a missing
        image would otherwise be found only when its pixels are wanted.
        """
        _, path = self._load(image_id)
        if not path.is_file():
            raise DataError(path, "no such file (the image of this annotation)")

    def _load(self, image_id: str) -> tuple[Annotation, Path]:
        """The annotation of one image and the path of its image file."""
        xml_root, xml_path = self._parse_xml(image_id)
        objects = tuple(_parse_object(node, xml_path) for node in xml_root.findall("object"))
        positions: dict[int, int] = {}
        for position, obj in enumerate(objects):
            if obj.index in positions:
                raise DataError(xml_path, f"object index {obj.index} appears twice")
            positions[obj.index] = position
        image_path = self.image_path(image_id, xml_root)
        size = _parse_size(xml_root, xml_path) or image_size(image_path)
        grasps, owners = np.zeros((0, 5)), np.zeros(0, dtype=np.int64)
        if (self.root / GRASPS_DIR).is_dir():
            grasp_path = self.root / GRASPS_DIR / f"{image_id}.txt"
            grasps, owners = _grasps_from_lines(read_text_lines(grasp_path), grasp_path, positions)
        annotation = Annotation(image_id=image_id, size=size, objects=objects, grasps=grasps, grasp_owner=owners)
        return annotation, image_path

    def load_annotation(self, image_id: str) -> Annotation:
        """Objects (XML order), grasps with owners, and size of one image; no pixels read."""
        return self._load(image_id)[0]

    def has_masks(self) -> bool:
        """True when the set has a ``Masks`` folder (then every image needs its mask file)."""
        return (self.root / MASKS_DIR).is_dir()

    def load_mask(self, image_id: str) -> np.ndarray | None:
        """``Masks/<id>.png`` as (H, W) int32 when the ``Masks`` folder exists, else None.

        DataError naming the file when it is missing, unreadable or not the annotation's size.
        """
        if not self.has_masks():
            self.position(image_id)
            return None
        size = tuple(self.load_annotation(image_id).size)
        mask_path = self.root / MASKS_DIR / f"{image_id}.png"
        mask = read_mask(mask_path)
        if mask.shape != size:
            raise DataError(mask_path, f"mask {mask.shape[0]}x{mask.shape[1]} does not match annotation size "
                                       f"{size[0]}x{size[1]}")
        return mask

    def load_sample(self, image_id: str) -> Sample:
        """Image, annotation, and depth / mask when the ``Depth`` / ``Masks`` folders exist."""
        annotation, path = self._load(image_id)
        image = read_rgb(path)
        if image.shape[:2] != tuple(annotation.size):
            h, w = annotation.size
            raise DataError(path, f"image {image.shape[0]}x{image.shape[1]} does not match annotation size {h}x{w}")
        depth = mask = None
        if (self.root / DEPTH_DIR).is_dir():
            depth_path = self.root / DEPTH_DIR / f"{image_id}.png"
            depth = read_depth_png_mm(depth_path)
            check_same_size(image, depth, depth_path, "depth")
        if (self.root / MASKS_DIR).is_dir():
            mask_path = self.root / MASKS_DIR / f"{image_id}.png"
            mask = read_mask(mask_path)
            check_same_size(image, mask, mask_path, "mask")
        return Sample(annotation=annotation, image=image, depth=depth, mask=mask, path=path)
