"""Table surfaces: procedural textures (wood, stone, cloth, plain) written as PNG.

A :class:`TableLook` is plain data (it goes into the scene record); the
texture image is a pure function of it, so a rebuilt scene looks the same.
"""

from __future__ import annotations

import colorsys
import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from roigd.viz import save_png

TABLE_KINDS = ("wood", "stone", "cloth", "plain")
TEXTURE_SIZE = 256


@dataclass(frozen=True)
class TableLook:
    """How the table looks and feels.

    kind: one of :data:`TABLE_KINDS`. rgb, rgb2: two colours in [0, 1].
    frequency: stripes / grain / weave per texture side. seed: pattern seed.
    friction: the table's lateral friction. floor_rgba: colour of the floor below.
    """

    kind: str
    rgb: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    frequency: float
    seed: int
    friction: float
    floor_rgba: tuple[float, float, float, float]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TableLook":
        return cls(kind=data["kind"], rgb=tuple(data["rgb"]), rgb2=tuple(data["rgb2"]),
                   frequency=float(data["frequency"]), seed=int(data["seed"]), friction=float(data["friction"]),
                   floor_rgba=tuple(data["floor_rgba"]))


def _hsv(rng: np.random.Generator, sat: tuple[float, float], val: tuple[float, float]) -> tuple[float, float, float]:
    rgb = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(*sat), rng.uniform(*val))
    return tuple(round(c, 4) for c in rgb)


def random_table_look(rng: np.random.Generator) -> TableLook:
    """A random table surface."""
    kind = TABLE_KINDS[int(rng.integers(len(TABLE_KINDS)))]
    rgb = _hsv(rng, (0.05, 0.6), (0.35, 0.95))
    rgb2 = tuple(round(float(np.clip(c * rng.uniform(0.6, 0.9), 0, 1)), 4) for c in rgb)
    floor = (*_hsv(rng, (0.0, 0.4), (0.15, 0.6)), 1.0)
    return TableLook(kind=kind, rgb=rgb, rgb2=rgb2, frequency=round(float(rng.uniform(4, 24)), 3),
                     seed=int(rng.integers(2**31)), friction=round(float(rng.uniform(0.5, 0.9)), 4),
                     floor_rgba=floor)


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) value noise in [0, 1] from a ``cells`` x ``cells`` grid, bilinear."""
    grid = rng.uniform(size=(cells + 1, cells + 1))
    t = np.linspace(0, cells, size, endpoint=False)
    i = t.astype(int)
    f = t - i
    rows = grid[i] * (1 - f)[:, None] + grid[i + 1] * f[:, None]
    return rows[:, i] * (1 - f)[None, :] + rows[:, i + 1] * f[None, :]


def texture_pattern(look: TableLook) -> np.ndarray:
    """(S, S) mix weights in [0, 1] between ``rgb`` and ``rgb2``."""
    rng = np.random.default_rng(look.seed)
    s = TEXTURE_SIZE
    yy, xx = np.mgrid[0:s, 0:s] / s
    if look.kind == "wood":
        warp = _smooth_noise(rng, s, 6) * 2.0
        pattern = 0.5 + 0.5 * np.sin(2 * np.pi * (look.frequency * yy + warp))
        pattern = 0.7 * pattern + 0.3 * _smooth_noise(rng, s, 64)
    elif look.kind == "stone":
        pattern = 0.5 * _smooth_noise(rng, s, 8) + 0.3 * _smooth_noise(rng, s, 32) + 0.2 * rng.uniform(size=(s, s))
    elif look.kind == "cloth":
        weave = (np.sin(2 * np.pi * look.frequency * 4 * xx) * np.sin(2 * np.pi * look.frequency * 4 * yy)) > 0
        pattern = 0.6 * weave + 0.4 * _smooth_noise(rng, s, 16)
    else:
        pattern = 0.15 * _smooth_noise(rng, s, 4)
    return np.clip(pattern, 0.0, 1.0)


def make_table_texture(look: TableLook, directory: Path) -> Path:
    """Write (or reuse) the PNG of ``look`` in ``directory``; returns its path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha1(repr(look).encode()).hexdigest()[:12]
    path = directory / f"table-{look.kind}-{digest}.png"
    if not path.exists():
        weight = texture_pattern(look)[..., None]
        rgb = (1 - weight) * np.asarray(look.rgb) + weight * np.asarray(look.rgb2)
        save_png(path, Image.fromarray((rgb * 255).round().astype(np.uint8)))
    return path
