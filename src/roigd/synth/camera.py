"""A pinhole camera for pybullet renders: intrinsics, pose, pixel <-> 3-D.

Conventions
-----------
- Pixels follow :mod:`roigd.geometry`: ``u`` (column) to the right, ``v``
  (row) downwards, the centre of the top-left pixel at ``(0, 0)``.
- The camera frame is the computer-vision one: x to the right, y down, z
  forward (along the optical axis). Depth images hold z in metres.
- ``cam_to_world`` is a (4, 4) homogeneous transform taking camera-frame
  points to world points (metres). The world has z up.

OpenGL (pybullet) cameras look along -z with y up; ``GL_TO_CV`` flips them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """A perspective camera looking from ``eye`` at ``target`` (world metres).

    width, height: image size in pixels.
    fov: vertical field of view in degrees.
    near, far: clipping planes in metres (the depth buffer's range).
    up: world vector that appears upwards in the image.
    """

    width: int
    height: int
    fov: float
    near: float
    far: float
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    # -- pybullet matrices -------------------------------------------------
    def view_matrix(self) -> list[float]:
        """Column-major 4x4 world -> OpenGL camera matrix (pybullet's layout)."""
        return _look_at(np.asarray(self.eye), np.asarray(self.target), np.asarray(self.up)).T.reshape(-1).tolist()

    def projection_matrix(self) -> list[float]:
        """Column-major 4x4 OpenGL projection (as ``computeProjectionMatrixFOV``)."""
        aspect = self.width / self.height
        f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
        n, fa = self.near, self.far
        m = np.array([
            [f / aspect, 0.0, 0.0, 0.0],
            [0.0, f, 0.0, 0.0],
            [0.0, 0.0, (fa + n) / (n - fa), 2.0 * fa * n / (n - fa)],
            [0.0, 0.0, -1.0, 0.0],
        ])
        return m.T.reshape(-1).tolist()

    # -- intrinsics and pose ----------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics in pixels, from the projection matrix."""
        return intrinsics_from_projection(self.projection_matrix(), self.width, self.height)

    @property
    def cam_to_world(self) -> np.ndarray:
        """(4, 4) camera (CV frame) -> world transform."""
        view = np.asarray(self.view_matrix()).reshape(4, 4).T
        return np.linalg.inv(GL_TO_CV @ view)

    def depth_from_buffer(self, buffer: np.ndarray) -> np.ndarray:
        """(H, W) float32 z-depth in metres from an OpenGL depth buffer in [0, 1].

        Pixels at the far plane (nothing rendered) become NaN.
        """
        d = np.asarray(buffer, dtype=np.float64)
        z = self.far * self.near / (self.far - (self.far - self.near) * d)
        return np.where(d >= 1.0 - 1e-7, np.nan, z).astype(np.float32)

    def to_dict(self) -> dict:
        """JSON-ready description, with K and cam_to_world for readers."""
        out = asdict(self)
        out["K"] = self.K.tolist()
        out["cam_to_world"] = self.cam_to_world.tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Camera":
        """Inverse of :meth:`to_dict` (derived fields are ignored)."""
        return cls(width=int(data["width"]), height=int(data["height"]), fov=float(data["fov"]),
                   near=float(data["near"]), far=float(data["far"]), eye=tuple(data["eye"]),
                   target=tuple(data["target"]), up=tuple(data["up"]))


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) world -> OpenGL camera matrix (as ``computeViewMatrix``)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    side = np.cross(forward, up)
    side = side / np.linalg.norm(side)
    true_up = np.cross(side, forward)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = side, true_up, -forward
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def intrinsics_from_projection(projection: list[float] | np.ndarray, width: int, height: int) -> np.ndarray:
    """(3, 3) K for our pixel convention from a column-major OpenGL projection."""
    p = np.asarray(projection, dtype=np.float64).reshape(4, 4).T
    fx = 0.5 * width * p[0, 0]
    fy = 0.5 * height * p[1, 1]
    cx = 0.5 * (width - 1) - 0.5 * width * p[0, 2]
    cy = 0.5 * (height - 1) + 0.5 * height * p[1, 2]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def pixels_to_camera(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) in metres from pixels (N, 2) and z-depths (N,)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def pixels_to_world(uv: np.ndarray, depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) in metres from pixels (N, 2) and z-depths (N,)."""
    cam = pixels_to_camera(uv, depth, K)
    return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def depth_to_world(depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points of every pixel of an (H, W) depth image (NaN stays NaN)."""
    height, width = depth.shape
    vs, us = np.mgrid[0:height, 0:width]
    uv = np.stack([us.ravel(), vs.ravel()], axis=1)
    return pixels_to_world(uv, depth.ravel(), K, cam_to_world).reshape(height, width, 3)


def world_to_pixels(points: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) to pixels (N, 2); also returns their z-depths (N,)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    world_to_cam = np.linalg.inv(cam_to_world)
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    z = cam[:, 2]
    u = K[0, 0] * cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    return np.stack([u, v], axis=1), z


def pixel_rays(uv: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins (N, 3) and unit directions (N, 3) through pixels (N, 2)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    cam_dirs = pixels_to_camera(uv, np.ones(uv.shape[0]), K)
    dirs = cam_dirs @ cam_to_world[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(cam_to_world[:3, 3], dirs.shape).copy()
    return origins, dirs


def intersect_horizontal_plane(uv: np.ndarray, height: float, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) where the rays through pixels (N, 2) meet the plane z = ``height``."""
    origins, dirs = pixel_rays(uv, K, cam_to_world)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height - origins[:, 2]) / dirs[:, 2]
    return origins + t[:, None] * dirs


def look_down_camera(target: np.ndarray, height: float, depression: float, yaw: float,
                     width: int, height_px: int, fov: float, near: float = 0.1, far: float = 2.5) -> Camera:
    """Camera ``height`` metres above ``target``'s plane looking at it.

    depression: angle in degrees between the optical axis and the horizontal
    (90 looks straight down). yaw: direction (degrees about world z) from the
    target towards the camera.
    """
    dep, yw = math.radians(depression), math.radians(yaw)
    horizontal = height / math.tan(dep)
    eye = (float(target[0] + horizontal * math.cos(yw)), float(target[1] + horizontal * math.sin(yw)),
           float(target[2] + height))
    return Camera(width=width, height=height_px, fov=fov, near=near, far=far, eye=eye,
                  target=(float(target[0]), float(target[1]), float(target[2])))
