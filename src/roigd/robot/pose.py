"""3-D grasp poses for real cameras: intrinsics files, checks, JSON-ready poses.

The geometry is :func:`roigd.synth.pose.grasp_to_pose` (one implementation for
the simulator and for real pictures). This module adds what a real camera
needs around it:

- :func:`load_intrinsics` reads ``{"fx", "fy", "cx", "cy", "width", "height"}``
  or ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "width", "height"}``
  (pixels; our pixel convention: the top-left pixel's centre is (0, 0));
- :func:`load_extrinsics` reads ``{"cam_to_world": 4x4}``: the camera's pose in
  a robot frame (metres; camera frame as below), for poses in that frame;
- :func:`camera_grasp_pose` checks depth and intrinsics against the image and
  defaults to the rule for pictures with no known world frame: poses in the
  camera frame (x right, y down, z forward, metres), the grasp point level
  with the point closest to the camera inside the rectangle (on the line
  through the rectangle's centre pixel; NaN / 0 depth ignored), the approach
  against the mean surface normal around it, or along the camera ray through
  the centre where too little depth is valid there. Pass ``cam_to_world`` to
  get poses in a robot frame instead.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roigd.errors import DataError
from roigd.synth.pose import GraspPose, PoseConfig, grasp_to_pose

CAMERA_FRAME_POSE = PoseConfig(approach="normal", fallback="ray")
"""Approach against the surface normal, else along the camera ray (works in the camera frame)."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, image size in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def check_fits(self, shape: tuple[int, ...], source: str | Path | None = None) -> None:
        """DataError naming ``source`` unless an image of ``shape`` (H, W, ...) is this camera's size."""
        if tuple(shape[:2]) != (self.height, self.width):
            raise DataError(source, f"intrinsics are for {self.width}x{self.height} images, "
                                    f"the image is {shape[1]}x{shape[0]}")


def _number(data: dict, key: str, path: Path) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(path, f"{key!r} must be a finite number, got {value!r}")
    return float(value)


def matrix_field(data: object, key: str, size: int, path: Path | None) -> np.ndarray:
    """``data[key]`` as a finite (size, size) float array (DataError naming ``path`` otherwise)."""
    if not isinstance(data, dict) or key not in data:
        raise DataError(path, f"{key!r} is needed (a {size}x{size} array of numbers)")
    try:
        matrix = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(path, f"{key!r} must be a {size}x{size} array of numbers") from None
    if matrix.shape != (size, size) or not np.all(np.isfinite(matrix)):
        raise DataError(path, f"{key!r} must be a {size}x{size} array of finite numbers, got shape {matrix.shape}")
    return matrix


def _from_matrix(data: dict, path: Path) -> tuple[float, float, float, float]:
    K = matrix_field(data, "K", 3, path)
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DataError(path, "'K' must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])


def intrinsics_from_dict(data: object, path: str | Path | None = None) -> Intrinsics:
    """Validated :class:`Intrinsics` from a parsed JSON object (DataError naming ``path``)."""
    path = Path(path) if path is not None else None
    if not isinstance(data, dict):
        raise DataError(path, "intrinsics must be a JSON object")
    fx, fy, cx, cy = _from_matrix(data, path) if "K" in data else (
        _number(data, "fx", path), _number(data, "fy", path), _number(data, "cx", path), _number(data, "cy", path))
    size = [data.get(key) for key in ("width", "height")]
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
        raise DataError(path, f"'width' and 'height' must be positive integers (pixels), got {size}")
    width, height = size
    if fx <= 0 or fy <= 0:
        raise DataError(path, f"focal lengths must be positive, got fx={fx}, fy={fy}")
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise DataError(path, f"principal point ({cx}, {cy}) lies outside the {width}x{height} image")
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)


def _read_json(path: Path, what: str) -> object:
    """The parsed JSON of a camera file (DataError naming it, and the line of a syntax error)."""
    if not path.is_file():
        raise DataError(path, f"no such {what} file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(path, f"malformed JSON ({exc.msg})", line=exc.lineno) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read {what} ({exc})") from None


def load_intrinsics(path: str | Path) -> Intrinsics:
    """Read and validate an intrinsics JSON file (see the module docstring)."""
    return intrinsics_from_dict(_read_json(Path(path), "intrinsics"), path)


def extrinsics_from_dict(data: object, path: str | Path | None = None) -> np.ndarray:
    """The validated (4, 4) camera-to-robot transform of a parsed ``{"cam_to_world": 4x4}`` (DataError naming
    ``path``): finite, a rotation (orthonormal to 1e-3, determinant +1) and a translation, last row 0 0 0 1."""
    path = Path(path) if path is not None else None
    if not isinstance(data, dict) or "cam_to_world" not in data:
        raise DataError(path, 'extrinsics must be a JSON object {"cam_to_world": 4x4 array}')
    T = matrix_field(data, "cam_to_world", 4, path)
    R = T[:3, :3]
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-3) \
            or np.linalg.det(R) <= 0:
        raise DataError(path, "'cam_to_world' must be a rigid transform: a rotation (orthonormal, determinant +1) "
                              "and a translation, last row 0 0 0 1")
    return T


def load_extrinsics(path: str | Path) -> np.ndarray:
    """Read and validate an extrinsics JSON file (:func:`extrinsics_from_dict`)."""
    return extrinsics_from_dict(_read_json(Path(path), "extrinsics"), path)


def camera_grasp_pose(grasp: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                      cam_to_world: np.ndarray | None = None, config: PoseConfig = CAMERA_FRAME_POSE,
                      source: str | Path | None = None) -> GraspPose:
    """The 3-D pose of one image grasp ``(x, y, w, h, theta)`` (pixels, degrees).

    depth: (H, W) z-depth in metres, NaN or <= 0 where missing.
    cam_to_world: (4, 4) camera-to-robot transform; None for poses in the camera frame.
    Raises DataError (naming ``source``) for depth that does not fit the
    intrinsics or holds no valid value inside the rectangle.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise DataError(source, f"depth must be (H, W), got shape {depth.shape}")
    intrinsics.check_fits(depth.shape, source)
    clean = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    transform = np.eye(4) if cam_to_world is None else np.asarray(cam_to_world, dtype=np.float64)
    if transform.shape != (4, 4):
        raise DataError(source, f"cam_to_world must be 4x4, got shape {transform.shape}")
    try:
        return grasp_to_pose(grasp, clean, intrinsics.K, transform, config)
    except DataError as exc:
        raise DataError(source, exc.message) from None


def pose_to_dict(pose: GraspPose) -> dict:
    """JSON-ready pose: ``position`` (m), unit ``approach`` and ``closing`` vectors,
    ``width`` and ``jaw`` (m), and the 4x4 gripper-to-camera (or -world) ``matrix``."""
    return {"position": pose.position.tolist(), "approach": pose.approach.tolist(),
            "closing": pose.closing.tolist(), "width": pose.width, "jaw": pose.jaw,
            "matrix": pose.matrix.tolist()}


def result_poses(objects: list, depth: np.ndarray, intrinsics: Intrinsics,
                 cam_to_world: np.ndarray | None = None, source: str | Path | None = None) -> list[list[dict | None]]:
    """For each detected object (:class:`roigd.api.DetectedObject`), for each of its grasps,
    :func:`pose_to_dict` of its pose, or None where the rectangle holds no valid depth."""
    return [[grasp_pose_dict(grasp, depth, intrinsics, cam_to_world, source) for grasp in obj.grasps]
            for obj in objects]


def grasp_pose_dict(grasp: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                    cam_to_world: np.ndarray | None = None, source: str | Path | None = None) -> dict | None:
    """:func:`pose_to_dict` of one grasp's pose, or None where its rectangle holds no valid depth.

    Other bad input (depth that does not fit the intrinsics) still raises DataError.
    """
    try:
        return pose_to_dict(camera_grasp_pose(grasp, depth, intrinsics, cam_to_world, source=source))
    except DataError as exc:
        if "no valid depth" not in exc.message:
            raise
        return None
