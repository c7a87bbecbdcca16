"""Will the fingers reach their place? A depth-image check of each finger's footprint.

A parallel-jaw gripper descends with its fingers open on either side of the
grasp. A finger that comes down on something (a neighbour lying beside the
target, or the target itself when the predicted opening is too narrow)
stops there: the grasp is then not held, or the neighbour is lifted with the
target. The depth image shows, before any motion, whether each finger's
footprint is free down to where its tip must go.

Gripper frame as :class:`roigd.synth.pose.GraspPose` (x closing, y along the
jaws, z the approach); the tips' target is
:func:`roigd.synth.gripper.tip_target`. A finger's footprint is the
``finger_thickness x finger_width`` rectangle centred ``opening / 2 +
finger_thickness / 2`` from the tips' target along x. The *blockage* of a
grasp is the height (metres, against the approach) of the highest surface
point seen inside either footprint above the tips' target: negative when
both fingers are free (the floor lies ``floor_clearance`` under them).
Metres throughout; pixels follow :mod:`roigd.geometry`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from roigd.errors import DataError
from roigd.synth.camera import pixels_to_world, world_to_pixels
from roigd.synth.gripper import GripperConfig, tip_target
from roigd.synth.pose import GraspPose, PoseConfig, grasp_to_pose

if TYPE_CHECKING:
    from roigd.api import DetectedObject, DetectionResult

COLUMN_HEIGHT = 0.15
"""Metres above the tips' target up to which a footprint's column is projected into the image."""

FREE = float("-inf")
"""Blockage of a footprint in which the depth image shows no valid point (nothing seen to hit)."""


def _footprint_corners(centre: np.ndarray, pose: GraspPose, gripper: GripperConfig) -> np.ndarray:
    """(8, 3) world corners of a finger's column: its footprint at the tip and ``COLUMN_HEIGHT`` above."""
    x, y, z = pose.rotation[:, 0], pose.rotation[:, 1], pose.rotation[:, 2]
    corners = []
    for lift in (0.0, COLUMN_HEIGHT):
        for sx in (-0.5, 0.5):
            for sy in (-0.5, 0.5):
                corners.append(centre + sx * gripper.finger_thickness * x + sy * gripper.finger_width * y - lift * z)
    return np.asarray(corners)


def finger_blockage(pose: GraspPose, opening: float, depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray,
                    gripper: GripperConfig = GripperConfig()) -> float:
    """Blockage (metres, see the module docstring) of ``pose`` with the fingers ``opening`` metres apart.

    depth: (H, W) z-depth in metres, NaN or <= 0 where missing. K: (3, 3)
    intrinsics. cam_to_world: (4, 4) camera-to-world transform of the frame
    ``pose`` is in. ``opening`` is capped at ``gripper.max_opening``.
    Returns :data:`FREE` when neither footprint holds a valid depth pixel.
    """
    depth = np.asarray(depth, dtype=np.float64)
    tip = tip_target(pose.matrix, gripper)
    x, y, z = pose.rotation[:, 0], pose.rotation[:, 1], pose.rotation[:, 2]
    offset = min(float(opening), gripper.max_opening) / 2.0 + gripper.finger_thickness / 2.0
    height, width = depth.shape
    worst = FREE
    for sign in (-1.0, 1.0):
        centre = tip + sign * offset * x
        uv, _ = world_to_pixels(_footprint_corners(centre, pose, gripper), K, cam_to_world)
        u0, v0 = np.floor(uv.min(0)).astype(int)
        u1, v1 = np.ceil(uv.max(0)).astype(int)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, width - 1), min(v1, height - 1)
        if u1 < u0 or v1 < v0:
            continue
        vs, us = np.mgrid[v0:v1 + 1, u0:u1 + 1]
        d = depth[vs.ravel(), us.ravel()]
        valid = np.isfinite(d) & (d > 0)
        if not valid.any():
            continue
        pix = np.stack([us.ravel()[valid], vs.ravel()[valid]], axis=1).astype(np.float64)
        rel = pixels_to_world(pix, d[valid], K, cam_to_world) - centre
        inside = ((np.abs(rel @ x) <= gripper.finger_thickness / 2.0)
                  & (np.abs(rel @ y) <= gripper.finger_width / 2.0))
        if inside.any():
            worst = max(worst, float(np.max(-(rel[inside] @ z))))
    return worst


def grasp_blockages(grasps: np.ndarray, depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray,
                    opening_margin: float, gripper: GripperConfig = GripperConfig(),
                    pose_config: PoseConfig = PoseConfig()) -> np.ndarray:
    """(G,) blockage of each image grasp (G, 5) executed with ``opening_margin`` metres added to its width.

    NaN where the rectangle holds no valid depth (no pose, nothing to check).
    """
    clean = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    out = np.full(len(grasps), np.nan)
    for k, grasp in enumerate(np.asarray(grasps, dtype=np.float64).reshape(-1, 5)):
        try:
            pose = grasp_to_pose(grasp, clean, K, cam_to_world, pose_config)
        except DataError:
            continue
        out[k] = finger_blockage(pose, pose.width + opening_margin, clean, K, cam_to_world, gripper)
    return out


def keep_grasps(result: "DetectionResult", keep: Callable[["DetectedObject"], np.ndarray]) -> "DetectionResult":
    """``result`` with each object's grasps where ``keep(obj)`` (a (G,) bool array) is True.

    An object whose grasps would all go keeps them all (the robot still tries).
    """
    objects = []
    for obj in result.objects:
        mask = keep(obj) if obj.grasps.shape[0] else np.ones(0, dtype=bool)
        objects.append(obj if mask.all() or not mask.any() else
                       replace(obj, grasps=obj.grasps[mask], grasp_scores=obj.grasp_scores[mask]))
    return replace(result, objects=objects)


def drop_blocked_grasps(result: "DetectionResult", depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray,
                        max_blockage: float, opening_margin: float, gripper: GripperConfig = GripperConfig(),
                        pose_config: PoseConfig = PoseConfig()) -> "DetectionResult":
    """``result`` without the grasps whose blockage exceeds ``max_blockage`` (metres).

    A grasp with no valid depth is kept (nothing says it is blocked); an
    object whose grasps would all go keeps them all (:func:`keep_grasps`).
    """
    def free(obj: "DetectedObject") -> np.ndarray:
        blockage = grasp_blockages(obj.grasps, depth, K, cam_to_world, opening_margin, gripper, pose_config)
        return ~(blockage > max_blockage)

    return keep_grasps(result, free)
