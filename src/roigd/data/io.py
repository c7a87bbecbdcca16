"""Reading and writing the image, depth, mask and text files of grasp data sets.

Every reader raises :class:`roigd.errors.DataError` naming the file (and the
line, for text files) when a file is missing, unreadable, truncated or holds
something it should not. Writers go through :mod:`roigd.fileio`, so a file is
either the old one or the whole new one.

Shapes: images (H, W, 3) uint8 RGB; depth (H, W) float32 metres with NaN where
missing; masks (H, W) int32 of object indices (0 = background).
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageFile

from roigd.errors import DataError
from roigd.fileio import atomic_write_bytes

MM_PER_METRE = 1000.0
UINT16_MAX = 65535


@contextlib.contextmanager
def _strict_decoding() -> Iterator[None]:
    """Make Pillow refuse truncated files while the block runs, whatever the global says."""
    previous = ImageFile.LOAD_TRUNCATED_IMAGES
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        yield
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = previous


def _require_file(path: Path) -> None:
    if not path.is_file():
        raise DataError(path, "no such file")


def _open_decoded(path: str | Path) -> Image.Image:
    """Open and fully decode an image file; DataError if it is missing, unreadable or cut short."""
    path = Path(path)
    _require_file(path)
    try:
        with _strict_decoding():
            with Image.open(path) as img:
                img.load()
                return img.copy()
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        raise DataError(path, f"cannot read image ({exc})") from None


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB (grey, RGBA, palette and 16-bit converted)."""
    img = _open_decoded(path)
    if img.mode.startswith("I;16"):
        grey = (np.asarray(img).astype(np.uint16) >> 8).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=2)
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.asarray(img, dtype=np.uint8).copy()


def image_size(path: str | Path) -> tuple[int, int]:
    """(height, width) in pixels of an image file, from its header only."""
    path = Path(path)
    _require_file(path)
    try:
        with Image.open(path) as img:
            width, height = img.size
    except (OSError, ValueError, SyntaxError) as exc:
        raise DataError(path, f"cannot read image header ({exc})") from None
    return int(height), int(width)


def read_depth_tiff(path: str | Path, missing_value: float | None = None) -> np.ndarray:
    """Read a float depth TIFF (metres) as (H, W) float32; non-finite values become NaN.

    ``missing_value``: a value the file uses for "no reading" (Jacquard stereo
    uses -1); those pixels become NaN too.
    """
    img = _open_decoded(path)
    depth = np.asarray(img, dtype=np.float32).copy()
    if depth.ndim != 2:
        raise DataError(path, f"depth must be a single-channel image, got shape {depth.shape}")
    depth[~np.isfinite(depth)] = np.nan
    if missing_value is not None:
        depth[depth == np.float32(missing_value)] = np.nan
    return depth


def read_depth_png_mm(path: str | Path) -> np.ndarray:
    """Read a uint16 PNG of millimetres as (H, W) float32 metres, NaN where the file holds 0.

    An 8-bit PNG is refused: it holds at most 255 mm, nearer than any table-top
    camera sees, so it is a visualisation of depth rather than depth.
    """
    img = _open_decoded(path)
    raw = np.asarray(img)
    if raw.ndim != 2 or raw.dtype.kind not in "iu":
        raise DataError(path, f"depth PNG must be single-channel integers, got {raw.dtype} {raw.shape}")
    if raw.dtype.itemsize == 1:
        raise DataError(path, "depth PNG is 8-bit (at most 255 mm), most likely a picture of depth: give the 16-bit "
                              "PNG of millimetres, or a .tiff or .npy of metres")
    depth = raw.astype(np.float32) / np.float32(MM_PER_METRE)
    depth[raw == 0] = np.nan
    return depth


def read_mask(path: str | Path) -> np.ndarray:
    """Read an instance or object mask PNG as (H, W) int32 (0 = background)."""
    img = _open_decoded(path)
    if img.mode in ("RGB", "RGBA", "P", "LA"):
        img = img.convert("L")
    raw = np.asarray(img)
    if raw.ndim != 2 or raw.dtype.kind not in "iub":
        raise DataError(path, f"mask must be single-channel integers, got {raw.dtype} {raw.shape}")
    return raw.astype(np.int32)


def check_same_size(image: np.ndarray, other: np.ndarray, path: str | Path, what: str = "depth") -> None:
    """DataError naming ``path`` if ``other`` (depth or mask) is not the size of ``image``."""
    if image.shape[:2] != other.shape[:2]:
        oh, ow = other.shape[:2]
        ih, iw = image.shape[:2]
        raise DataError(path, f"{what} {oh}x{ow} does not match image {ih}x{iw}")


def _png_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def write_rgb_jpeg(path: str | Path, image: np.ndarray, quality: int = 95) -> None:
    """Write an (H, W, 3) uint8 RGB image as a JPEG, atomically."""
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buffer, format="JPEG", quality=int(quality))
    atomic_write_bytes(path, buffer.getvalue())


def write_depth_png_mm(path: str | Path, depth: np.ndarray) -> None:
    """Write (H, W) depth in metres as a uint16 PNG of millimetres (0 for NaN or <= 0), atomically."""
    metres = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(metres) & (metres > 0)
    mm = np.where(valid, np.round(metres * MM_PER_METRE), 0.0)
    if mm.max(initial=0.0) > UINT16_MAX:
        raise DataError(path, f"depth {metres[valid].max():.3f} m is beyond what a uint16 PNG of mm holds (65.535 m)")
    atomic_write_bytes(path, _png_bytes(mm.astype(np.uint16)))


def write_mask_png(path: str | Path, mask: np.ndarray) -> None:
    """Write an (H, W) instance mask as a PNG: uint8 if its maximum is below 256, else uint16."""
    values = np.asarray(mask)
    if values.size and (values.min() < 0 or values.max() > UINT16_MAX):
        raise DataError(path, "mask values must lie in 0..65535")
    dtype = np.uint8 if values.max(initial=0) < 256 else np.uint16
    atomic_write_bytes(path, _png_bytes(values.astype(dtype)))


# ----------------------------------------------------------------------------
# Numeric text files
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class TextLine:
    """One non-blank line of a text file: its 1-based number and its tokens."""

    number: int
    tokens: tuple[str, ...]


def read_text_lines(path: str | Path, separator: str | None = None) -> list[TextLine]:
    """Non-blank lines of a text file, split on ``separator`` (whitespace if None)."""
    path = Path(path)
    _require_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read text file ({exc})") from None
    lines = []
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if stripped:
            tokens = tuple(t.strip() for t in stripped.split(separator))
            lines.append(TextLine(number, tokens))
    return lines


def parse_number(token: str, path: str | Path, line: int) -> float:
    """A float from one token ('nan' allowed); DataError with file:line if it is not a number."""
    try:
        return float(token)
    except ValueError:
        raise DataError(path, f"{token!r} is not a number", line=line) from None


def parse_numbers(line: TextLine, path: str | Path, count: int, allow_extra: bool = False) -> np.ndarray:
    """The first ``count`` tokens of ``line`` as float64; DataError on a wrong token count.

    ``allow_extra``: accept (and ignore) tokens after the first ``count``.
    """
    n = len(line.tokens)
    if n < count or (n > count and not allow_extra):
        expected = f"at least {count}" if allow_extra else f"{count}"
        raise DataError(path, f"expected {expected} values, found {n}", line=line.number)
    return np.array([parse_number(t, path, line.number) for t in line.tokens[:count]], dtype=np.float64)


def parse_index(token: str, path: str | Path, line: int) -> int:
    """An integer from one token ('3' or '3.0'); DataError with file:line otherwise."""
    value = parse_number(token, path, line)
    if not math.isfinite(value) or value != int(value):
        raise DataError(path, f"{token!r} is not an integer", line=line)
    return int(value)


MIN_GRASP_SIDE = 0.5
"""Rectangles with a side at most this (pixels) are degenerate."""


def check_grasp(grasp: np.ndarray, path: str | Path, line: int) -> None:
    """DataError with file:line for a grasp (5,) that is non-finite or has a side <= 0.5 px."""
    if not np.all(np.isfinite(grasp)):
        raise DataError(path, "grasp holds a non-finite value", line=line)
    if grasp[2] <= MIN_GRASP_SIDE or grasp[3] <= MIN_GRASP_SIDE:
        raise DataError(path, f"degenerate grasp rectangle (w={grasp[2]:.3g}, h={grasp[3]:.3g} px)", line=line)


def parse_table(lines: list[TextLine], path: str | Path, count: int) -> np.ndarray:
    """(N, count) float64 from lines of exactly ``count`` numbers each; DataError naming the first bad line."""
    if not lines:
        return np.zeros((0, count), dtype=np.float64)
    if all(len(line.tokens) == count for line in lines):
        try:
            return np.array([line.tokens for line in lines], dtype=np.float64)
        except ValueError:
            pass
    for line in lines:
        parse_numbers(line, path, count)
    raise DataError(path, "unreadable numeric table")
