"""Object makers: everyday table-top things built from pybullet shapes.

Every object is an :class:`ObjectSpec`: a list of rigid parts (boxes,
cylinders, spheres, capsules, or meshes bundled with ``pybullet_data``) in the
object's own frame, a mass, surface friction, one colour per instance and the
orientation in which it is dropped. Specs are plain data (``to_dict`` /
``from_dict``) so that a scene can be written to JSON and rebuilt.

Sizes are metres, masses kilograms, angles radians inside quaternions
(``x, y, z, w`` as pybullet uses them). Colours are drawn at random for every
instance, independently of the category, so that the class cannot be read
from the colour.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

#: The fixed, ordered class list of synthetic scenes (a model's label map uses it).
CATEGORIES: tuple[str, ...] = (
    "box", "book", "plate", "mug", "can", "ball", "pen", "screwdriver",
    "knife", "tape", "duck", "block", "bottle", "remote", "teddy",
)

_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_LIE = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))  # 90 degrees about x
_LIE_Y = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))  # 90 degrees about y


@dataclass(frozen=True)
class PartSpec:
    """One rigid part of an object, in the object's frame.

    shape: "box", "cylinder", "sphere", "capsule" or "mesh".
    half_extents: box half sizes (x, y, z) in metres.
    radius, length: cylinder / capsule / sphere sizes in metres (axis along z).
    mesh: file name inside ``pybullet_data`` (visual and collision), for "mesh".
    collision_mesh: a separate collision mesh file (for example a convex decomposition).
    mesh_scale: scale of the mesh file's units to metres.
    position, orientation: the part's pose in the object frame (metres, quaternion).
    """

    shape: str
    half_extents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0
    mesh: str = ""
    collision_mesh: str = ""
    mesh_scale: float = 1.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = _IDENTITY


@dataclass(frozen=True)
class ObjectSpec:
    """A complete, rebuildable description of one object instance.

    category: one of :data:`CATEGORIES`.
    parts: the rigid parts.
    mass: kilograms.
    rgba: colour, four floats in [0, 1].
    lateral_friction, rolling_friction, spinning_friction: pybullet's coefficients.
    drop_orientation: quaternion in which the object is dropped (before the
        random yaw the scene adds).
    """

    category: str
    parts: tuple[PartSpec, ...]
    mass: float
    rgba: tuple[float, float, float, float]
    lateral_friction: float = 0.9
    rolling_friction: float = 0.001
    spinning_friction: float = 0.001
    drop_orientation: tuple[float, float, float, float] = _IDENTITY
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ObjectSpec":
        """Inverse of :meth:`to_dict`."""
        parts = tuple(PartSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in part.items()})
                      for part in data["parts"])
        rest = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k != "parts"}
        return cls(parts=parts, **rest)


# ----------------------------------------------------------------------------
# Random helpers
# ----------------------------------------------------------------------------

def random_colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A colour with any hue, mostly saturated, never too dark to see."""
    hue = rng.uniform(0.0, 1.0)
    sat = rng.uniform(0.05, 1.0) if rng.uniform() < 0.8 else rng.uniform(0.0, 0.15)
    val = rng.uniform(0.35, 1.0)
    r, g, b = colorsys.hsv_to_rgb(hue, sat, val)
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return round(float(rng.uniform(low, high)), 5)


def _tilted(rng: np.random.Generator, base: tuple[float, float, float, float], degrees: float) -> tuple:
    """``base`` turned by a small random tilt (up to ``degrees``) about a horizontal axis."""
    angle = math.radians(rng.uniform(0.0, degrees))
    axis_angle = rng.uniform(0.0, 2.0 * math.pi)
    axis = (math.cos(axis_angle), math.sin(axis_angle), 0.0)
    s = math.sin(angle / 2.0)
    tilt = (axis[0] * s, axis[1] * s, 0.0, math.cos(angle / 2.0))
    return _quat_mul(tilt, base)


def _quat_mul(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    """Hamilton product a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


# ----------------------------------------------------------------------------
# Makers, one per category
# ----------------------------------------------------------------------------

def _box(rng):
    he = (_u(rng, 0.025, 0.06), _u(rng, 0.018, 0.04), _u(rng, 0.02, 0.045))
    return [PartSpec("box", half_extents=he)], _u(rng, 0.08, 0.3), _tilted(rng, _IDENTITY, 3)


def _book(rng):
    he = (_u(rng, 0.07, 0.115), _u(rng, 0.05, 0.08), _u(rng, 0.008, 0.02))
    return [PartSpec("box", half_extents=he)], _u(rng, 0.2, 0.5), _IDENTITY


def _plate(rng):
    part = PartSpec("cylinder", radius=_u(rng, 0.08, 0.115), length=_u(rng, 0.012, 0.02))
    return [part], _u(rng, 0.2, 0.4), _IDENTITY


def _mug(rng):
    r, ln = _u(rng, 0.03, 0.04), _u(rng, 0.08, 0.105)
    handle = PartSpec("box", half_extents=(0.008, 0.006, round(ln * 0.3, 5)), position=(r + 0.006, 0.0, 0.0))
    return [PartSpec("cylinder", radius=r, length=ln), handle], _u(rng, 0.2, 0.35), _tilted(rng, _IDENTITY, 3)


def _can(rng):
    part = PartSpec("cylinder", radius=_u(rng, 0.026, 0.034), length=_u(rng, 0.09, 0.125))
    orientation = _IDENTITY if rng.uniform() < 0.7 else _LIE
    return [part], _u(rng, 0.2, 0.35), _tilted(rng, orientation, 3)


def _ball(rng):
    return [PartSpec("sphere", radius=_u(rng, 0.03, 0.042))], _u(rng, 0.05, 0.2), _IDENTITY


def _pen(rng):
    part = PartSpec("capsule", radius=_u(rng, 0.006, 0.0085), length=_u(rng, 0.11, 0.14))
    return [part], _u(rng, 0.01, 0.03), _LIE


def _screwdriver(rng):
    handle_len, shaft_len = _u(rng, 0.07, 0.1), _u(rng, 0.06, 0.1)
    handle = PartSpec("cylinder", radius=_u(rng, 0.011, 0.015), length=handle_len)
    shaft = PartSpec("cylinder", radius=_u(rng, 0.0025, 0.004), length=shaft_len,
                     position=(0.0, 0.0, round((handle_len + shaft_len) / 2, 5)))
    return [handle, shaft], _u(rng, 0.05, 0.12), _LIE


def _knife(rng):
    hx, hy, hz = _u(rng, 0.04, 0.055), _u(rng, 0.009, 0.012), _u(rng, 0.006, 0.009)
    bx, by, bz = _u(rng, 0.05, 0.08), _u(rng, 0.009, 0.014), 0.0015
    blade = PartSpec("box", half_extents=(bx, by, bz), position=(hx + bx, 0.0, round(bz - hz, 5)))
    return [PartSpec("box", half_extents=(hx, hy, hz)), blade], _u(rng, 0.04, 0.1), _IDENTITY


def _tape(rng):
    outer, wall, height = _u(rng, 0.04, 0.055), _u(rng, 0.01, 0.018), _u(rng, 0.02, 0.045)
    mid = outer - wall / 2
    n = 12
    tangential = mid * math.tan(math.pi / n) * 1.08
    parts = []
    for k in range(n):
        a = 2 * math.pi * k / n
        parts.append(PartSpec("box", half_extents=(wall / 2, round(tangential, 5), height / 2),
                              position=(round(mid * math.cos(a), 5), round(mid * math.sin(a), 5), 0.0),
                              orientation=(0.0, 0.0, round(math.sin(a / 2), 6), round(math.cos(a / 2), 6))))
    return parts, _u(rng, 0.05, 0.15), _IDENTITY


def _duck(rng):
    scale = _u(rng, 0.035, 0.055)
    part = PartSpec("mesh", mesh="duck.obj", collision_mesh="duck_vhacd.obj", mesh_scale=scale)
    return [part], _u(rng, 0.05, 0.15), _LIE


def _block(rng):
    s = _u(rng, 0.014, 0.028)
    he = (s, round(s * rng.uniform(0.8, 1.6), 5), round(s * rng.uniform(0.8, 1.3), 5))
    return [PartSpec("box", half_extents=he)], _u(rng, 0.03, 0.12), _IDENTITY


def _bottle(rng):
    r, body_len = _u(rng, 0.028, 0.037), _u(rng, 0.12, 0.17)
    neck_len = _u(rng, 0.03, 0.05)
    neck = PartSpec("cylinder", radius=_u(rng, 0.011, 0.015), length=neck_len,
                    position=(0.0, 0.0, round((body_len + neck_len) / 2, 5)))
    orientation = _LIE if rng.uniform() < 0.7 else _IDENTITY
    return [PartSpec("cylinder", radius=r, length=body_len), neck], _u(rng, 0.15, 0.35), orientation


def _remote(rng):
    he = (_u(rng, 0.065, 0.095), _u(rng, 0.02, 0.027), _u(rng, 0.008, 0.013))
    return [PartSpec("box", half_extents=he)], _u(rng, 0.08, 0.18), _IDENTITY


def _teddy(rng):
    scale = _u(rng, 0.1, 0.15)
    part = PartSpec("mesh", mesh="teddy2_VHACD_CHs.obj", mesh_scale=scale)
    return [part], _u(rng, 0.05, 0.15), _LIE


_MAKERS: dict[str, Callable] = {
    "box": _box, "book": _book, "plate": _plate, "mug": _mug, "can": _can, "ball": _ball,
    "pen": _pen, "screwdriver": _screwdriver, "knife": _knife, "tape": _tape, "duck": _duck,
    "block": _block, "bottle": _bottle, "remote": _remote, "teddy": _teddy,
}
assert tuple(_MAKERS) == CATEGORIES

_ROLLERS = {"ball": 0.01, "can": 0.005, "bottle": 0.005, "pen": 0.005, "screwdriver": 0.005}


def make_object(category: str, rng: np.random.Generator) -> ObjectSpec:
    """A random instance of ``category`` (size, mass, colour drawn from ``rng``)."""
    if category not in _MAKERS:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}")
    parts, mass, orientation = _MAKERS[category](rng)
    return ObjectSpec(category=category, parts=tuple(parts), mass=mass, rgba=random_colour(rng),
                      lateral_friction=_u(rng, 0.8, 1.0), rolling_friction=_ROLLERS.get(category, 0.001),
                      spinning_friction=0.002, drop_orientation=tuple(round(q, 6) for q in orientation))


def random_object(rng: np.random.Generator) -> ObjectSpec:
    """An instance of a category drawn uniformly from :data:`CATEGORIES`."""
    return make_object(CATEGORIES[int(rng.integers(len(CATEGORIES)))], rng)


# ----------------------------------------------------------------------------
# Building in pybullet
# ----------------------------------------------------------------------------

def _data_path(name: str) -> str:
    import pybullet_data

    return str(Path(pybullet_data.getDataPath()) / name)


def _shape_arrays(p, parts: tuple[PartSpec, ...], collision: bool) -> dict:
    """Keyword arguments of ``createCollisionShapeArray`` / ``createVisualShapeArray``."""
    kinds = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE,
             "capsule": p.GEOM_CAPSULE, "mesh": p.GEOM_MESH}
    prefix = "collision" if collision else "visual"
    files = [_data_path(pt.collision_mesh if (collision and pt.collision_mesh) else pt.mesh) if pt.shape == "mesh"
             else "" for pt in parts]
    return {
        "shapeTypes": [kinds[pt.shape] for pt in parts],
        "radii": [pt.radius for pt in parts],
        "halfExtents": [list(pt.half_extents) for pt in parts],
        "lengths": [pt.length for pt in parts],
        "fileNames": files,
        "meshScales": [[pt.mesh_scale] * 3 for pt in parts],
        f"{prefix}FramePositions": [list(pt.position) for pt in parts],
        f"{prefix}FrameOrientations": [list(pt.orientation) for pt in parts],
    }


def spawn_object(client: int, spec: ObjectSpec, position: tuple, orientation: tuple) -> int:
    """Create ``spec`` as one dynamic rigid body at ``position`` (metres) / ``orientation``; returns its id."""
    import pybullet as p

    collision = p.createCollisionShapeArray(physicsClientId=client, **_shape_arrays(p, spec.parts, True))
    visual = p.createVisualShapeArray(physicsClientId=client, **_shape_arrays(p, spec.parts, False))
    body = p.createMultiBody(baseMass=spec.mass, baseCollisionShapeIndex=collision, baseVisualShapeIndex=visual,
                             basePosition=list(position), baseOrientation=list(orientation),
                             physicsClientId=client)
    p.changeVisualShape(body, -1, rgbaColor=list(spec.rgba), physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=spec.lateral_friction, rollingFriction=spec.rolling_friction,
                     spinningFriction=spec.spinning_friction, restitution=0.05, physicsClientId=client)
    return body
