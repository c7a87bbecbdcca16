"""Drawing objects and their grasps on images.

Each object gets its own colour, and its grasps are drawn in that colour. A
grasp's two opening edges (the sides of length h, where the fingers are) are
drawn thick; its two jaw edges (the sides of length w, along which the fingers
close) thin, so that a reader sees at once where the fingers go.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from roigd.fileio import atomic_open
from roigd.geometry import as_grasps, grasps_to_corners
from roigd.records import Annotation

_PALETTE = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
    (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212),
    (0, 128, 128), (220, 190, 255), (170, 110, 40), (255, 250, 200), (128, 0, 0),
    (170, 255, 195), (128, 128, 0), (255, 215, 180), (0, 0, 128), (128, 128, 128),
)


def object_colour(position: int) -> tuple[int, int, int]:
    """The colour (RGB 0-255) of the object at ``position``."""
    return _PALETTE[position % len(_PALETTE)]


@dataclass(frozen=True)
class DrawnObject:
    """What :func:`draw_objects` draws for one object.

    box: (4,) x1 y1 x2 y2 in pixels, or None for no box.
    label: text beside the box (class name, score), or "".
    grasps: (K, 5) grasps of this object, best first.
    """

    box: np.ndarray | None
    label: str
    grasps: np.ndarray


def _line_width(image_size: tuple[int, int]) -> int:
    return max(1, round(max(image_size) / 400))


def draw_grasps(draw: ImageDraw.ImageDraw, grasps: np.ndarray, colour: tuple[int, int, int],
                width: int = 1) -> None:
    """Draw (K, 5) grasps: opening edges (length h) thick, jaw edges (length w) thin."""
    for p0, p1, p2, p3 in grasps_to_corners(as_grasps(grasps)):
        pts = [tuple(map(float, p)) for p in (p0, p1, p2, p3)]
        draw.line([pts[0], pts[1]], fill=colour, width=width)
        draw.line([pts[2], pts[3]], fill=colour, width=width)
        draw.line([pts[1], pts[2]], fill=(0, 0, 0), width=3 * width + 2)
        draw.line([pts[3], pts[0]], fill=(0, 0, 0), width=3 * width + 2)
        draw.line([pts[1], pts[2]], fill=colour, width=3 * width)
        draw.line([pts[3], pts[0]], fill=colour, width=3 * width)


def draw_objects(image: np.ndarray | Image.Image, objects: Sequence[DrawnObject]) -> Image.Image:
    """A copy of ``image`` (H, W, 3 uint8 or PIL) with boxes, labels and grasps drawn."""
    canvas = (image.copy() if isinstance(image, Image.Image) else Image.fromarray(np.asarray(image))).convert("RGB")
    draw = ImageDraw.Draw(canvas)
    width = _line_width(canvas.size)
    font = ImageFont.load_default(size=max(10, 6 * width + 6))
    for position, obj in enumerate(objects):
        colour = object_colour(position)
        if obj.box is not None:
            x1, y1, x2, y2 = (float(v) for v in obj.box)
            draw.rectangle([x1, y1, x2, y2], outline=colour, width=width)
        draw_grasps(draw, obj.grasps, colour, width)
        if obj.label and obj.box is not None:
            left, top, right, bottom = draw.textbbox((x1, y1), obj.label, font=font)
            lift = bottom - top + 2
            draw.rectangle([left, top - lift, right + 2, bottom - lift], fill=colour)
            draw.text((x1 + 1, y1 - lift), obj.label, fill=(0, 0, 0), font=font)
    return canvas


def save_png(path: str | Path, image: Image.Image) -> None:
    """Write a picture as PNG, atomically (a crash leaves no half-written file)."""
    with atomic_open(path, "wb") as handle:
        image.save(handle, format="PNG")


def annotation_objects(annotation: Annotation) -> list[DrawnObject]:
    """Ground-truth objects of an annotation as :class:`DrawnObject` (class name as label)."""
    return [DrawnObject(box=obj.box, label=f"{obj.index}:{obj.name}", grasps=annotation.grasps_of(i))
            for i, obj in enumerate(annotation.objects)]
