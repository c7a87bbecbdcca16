"""From a 5-D image grasp, a depth image and a camera to a gripper pose in the world.

Following the paper (after Lenz et al.): the grasp point is the point of the
smallest depth inside the rectangle, and the gripper approaches it. Here
"depth" is measured along the approach direction, so that for the default
top-down approach the grasp point is the highest surface point inside the
rectangle (with an oblique camera the smallest camera depth can be the table
in front of a low object). NaN depths are ignored.

The gripper frame (columns of ``GraspPose.rotation``): x is the closing
direction (from one finger towards the other), z the approach direction (from
the gripper towards the object), y = z cross x (along the jaws). Metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roigd.errors import DataError
from roigd.geometry import as_grasps, grasp_pixels, grasps_to_corners
from roigd.synth.camera import pixel_rays, pixels_to_world

APPROACH_MODES = ("vertical", "ray", "normal")


@dataclass(frozen=True)
class PoseConfig:
    """How an image grasp becomes a pose.

    approach: "vertical" (straight down the world's -z, the default),
        "ray" (along the camera ray through the grasp centre) or "normal"
        (against the mean surface normal around the grasp point).
    normal_radius: half size in pixels of the window for surface normals.
    fallback: the mode ("vertical" or "ray") used when "normal" finds no
        normal (too little valid depth around the grasp point).
    """

    approach: str = "vertical"
    normal_radius: int = 3
    fallback: str = "vertical"


@dataclass(frozen=True)
class GraspPose:
    """A parallel-jaw grasp in the world.

    position: (3,) the grasp point (metres): on the approach line through the
        surface point seen at the rectangle's centre pixel, level with the
        highest surface point inside the rectangle.
    rotation: (3, 3) columns = closing direction, jaw direction, approach direction.
    width: opening between the fingers (metres), from the rectangle's w.
    jaw: the rectangle's h in metres.
    """

    position: np.ndarray
    rotation: np.ndarray
    width: float
    jaw: float

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) gripper-to-world transform."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.position
        return m

    @property
    def closing(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 2]


def _surface_normal(depth: np.ndarray, centre: np.ndarray, centre_point: np.ndarray, K: np.ndarray,
                    cam_to_world: np.ndarray, radius: int) -> np.ndarray | None:
    """Mean unit surface normal (world, facing the camera) in a window around ``centre``."""
    u, v = int(round(centre[0])), int(round(centre[1]))
    height, width = depth.shape
    u0, u1, v0, v1 = max(u - radius, 0), min(u + radius + 1, width), max(v - radius, 0), min(v + radius + 1, height)
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None
    vs, us = np.mgrid[v0:v1, u0:u1]
    pts = pixels_to_world(np.stack([us.ravel(), vs.ravel()], 1), depth[v0:v1, u0:u1].ravel(), K, cam_to_world)
    pts = pts.reshape(v1 - v0, u1 - u0, 3)
    normals = np.cross(pts[1:, :-1] - pts[:-1, :-1], pts[:-1, 1:] - pts[:-1, :-1]).reshape(-1, 3)
    normals = normals[np.all(np.isfinite(normals), axis=1)]
    if normals.shape[0] == 0:
        return None
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    to_camera = cam_to_world[:3, 3] - centre_point
    normals *= np.where(normals @ to_camera < 0, -1.0, 1.0)[:, None]
    mean = normals.mean(axis=0)
    norm = np.linalg.norm(mean)
    return mean / norm if norm > 1e-6 else None


def _plane_hits(uv: np.ndarray, point: np.ndarray, normal: np.ndarray, K: np.ndarray,
                cam_to_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) where rays through pixels (N, 2) meet the plane (point, normal)."""
    origins, dirs = pixel_rays(uv, K, cam_to_world)
    denom = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((point - origins) @ normal) / denom
    return origins + t[:, None] * dirs


def grasp_to_pose(grasp: np.ndarray, depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray,
                  config: PoseConfig = PoseConfig()) -> GraspPose:
    """Gripper pose of one image grasp ``(x, y, w, h, theta)`` (pixels, degrees).

    depth: (H, W) z-depth in metres (NaN where missing). K: (3, 3)
    intrinsics. cam_to_world: (4, 4) camera (x right, y down, z forward) to
    world (z up). Raises DataError when the rectangle holds no valid depth.
    """
    if config.approach not in APPROACH_MODES or config.fallback not in ("vertical", "ray"):
        raise ValueError(f"approach must be one of {APPROACH_MODES} and fallback 'vertical' or 'ray', "
                         f"got {config.approach!r} / {config.fallback!r}")
    g = as_grasps(grasp)[:1]
    pix = grasp_pixels(g, depth.shape)
    z = depth[pix[:, 1], pix[:, 0]] if pix.size else np.zeros(0)
    valid = np.isfinite(z) & (z > 0)
    if not valid.any():
        raise DataError(None, f"no valid depth inside grasp rectangle {np.round(g[0], 2).tolist()}")
    pix, z = pix[valid], z[valid]
    centre = g[0, :2]
    centre_depth = _centre_depth(depth, centre, pix, z)
    centre_point = pixels_to_world(centre[None], np.array([centre_depth]), K, cam_to_world)[0]
    approach = _approach(config, depth, centre, centre_point, K, cam_to_world)
    points = pixels_to_world(pix, z, K, cam_to_world)
    top = points[int(np.argmin(points @ approach))]
    position = centre_point + approach * float((top - centre_point) @ approach)
    corners = grasps_to_corners(g)[0]
    ends = np.stack([(corners[0] + corners[3]) / 2, (corners[1] + corners[2]) / 2,
                     (corners[0] + corners[1]) / 2, (corners[2] + corners[3]) / 2])
    hits = _plane_hits(ends, centre_point, approach, K, cam_to_world)
    closing = hits[1] - hits[0]
    closing -= approach * (closing @ approach)
    width = float(np.linalg.norm(hits[1] - hits[0]))
    jaw = float(np.linalg.norm(hits[3] - hits[2]))
    closing /= max(np.linalg.norm(closing), 1e-12)
    rotation = np.stack([closing, np.cross(approach, closing), approach], axis=1)
    return GraspPose(position=position, rotation=rotation, width=width, jaw=jaw)


def _centre_depth(depth: np.ndarray, centre: np.ndarray, pix: np.ndarray, z: np.ndarray) -> float:
    """Depth at the centre pixel; if missing, the median of the nearest valid pixels in the rectangle."""
    u, v = int(round(centre[0])), int(round(centre[1]))
    if 0 <= v < depth.shape[0] and 0 <= u < depth.shape[1] and np.isfinite(depth[v, u]) and depth[v, u] > 0:
        return float(depth[v, u])
    dist = np.hypot(pix[:, 0] - centre[0], pix[:, 1] - centre[1])
    return float(np.median(z[dist <= dist.min() + 1.0]))


def _approach(config: PoseConfig, depth: np.ndarray, centre: np.ndarray, centre_point: np.ndarray,
              K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Unit approach vector (world) for the configured mode."""
    if config.approach == "ray":
        return pixel_rays(centre[None], K, cam_to_world)[1][0]
    if config.approach == "normal":
        normal = _surface_normal(depth, centre, centre_point, K, cam_to_world, config.normal_radius)
        if normal is not None:
            return -normal
        if config.fallback == "ray":
            return pixel_rays(centre[None], K, cam_to_world)[1][0]
    return np.array([0.0, 0.0, -1.0])
