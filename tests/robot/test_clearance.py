"""Finger footprints checked on depth images of boxes on a table, seen from straight above."""

from __future__ import annotations

import numpy as np
import pytest

from roigd.api import DetectedObject, DetectionResult
from roigd.robot.clearance import FREE, drop_blocked_grasps, finger_blockage, grasp_blockages
from roigd.synth.gripper import GripperConfig
from roigd.synth.pose import grasp_to_pose

H, W, F = 120, 160, 200.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
CAMERA_HEIGHT = 0.7
# camera x right = world x, camera y down = world -y, camera z forward = world -z, 0.7 m above the table
CAM_TO_WORLD = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, CAMERA_HEIGHT], [0, 0, 0, 1.0]])
GRIPPER = GripperConfig()


def _u(x: float) -> float:
    """Image column of world x (metres) on the table plane."""
    return K[0, 2] + F * x / CAMERA_HEIGHT


def _table_with_boxes(*boxes: tuple[float, float, float]) -> np.ndarray:
    """z-depth of the table with boxes ``(x_min, x_max, height)`` (metres) spanning y in [-3, 3] cm.

    Depth of a box top is ``CAMERA_HEIGHT - height``; the box's pixels are the
    columns whose rays hit its top (a simple model, exact for the tops).
    """
    depth = np.full((H, W), CAMERA_HEIGHT)
    vs, us = np.mgrid[0:H, 0:W]
    for x0, x1, top in boxes:
        z = CAMERA_HEIGHT - top
        x = (us - K[0, 2]) * z / F
        y = -(vs - K[1, 2]) * z / F
        depth[(x >= x0) & (x <= x1) & (np.abs(y) <= 0.03)] = z
    return depth


TARGET = (-0.02, 0.02, 0.03)  # a box 4 cm wide and 3 cm tall under the camera
# a grasp across it, 5 cm wide on the table top (w along x), 2 cm of jaw
GRASP = np.array([K[0, 2], K[1, 2], F * 0.05 / (CAMERA_HEIGHT - 0.03), 10.0, 0.0])


def test_free_fingers_see_the_table_under_their_tips():
    depth = _table_with_boxes(TARGET)
    pose = grasp_to_pose(GRASP, depth, K, CAM_TO_WORLD)
    assert pose.position[2] == pytest.approx(0.03)
    blockage = finger_blockage(pose, pose.width + 0.01, depth, K, CAM_TO_WORLD, GRIPPER)
    # tips go 2.5 cm below the grasp point (z = 0.005); the table lies 5 mm below them
    assert blockage == pytest.approx(-0.005, abs=1e-9)


def test_a_neighbour_under_a_finger_blocks_it_by_its_height_above_the_tips():
    depth = _table_with_boxes(TARGET, (0.028, 0.06, 0.02))
    pose = grasp_to_pose(GRASP, depth, K, CAM_TO_WORLD)
    blockage = finger_blockage(pose, pose.width + 0.01, depth, K, CAM_TO_WORLD, GRIPPER)
    assert blockage == pytest.approx(0.02 - 0.005, abs=1e-9)


def test_a_neighbour_beyond_the_finger_does_not_block():
    # the right finger spans x in [3.5, 4.5] cm for a 6 cm opening; the neighbour starts at 5 cm
    depth = _table_with_boxes(TARGET, (0.05, 0.07, 0.04))
    pose = grasp_to_pose(GRASP, depth, K, CAM_TO_WORLD)
    assert finger_blockage(pose, pose.width + 0.01, depth, K, CAM_TO_WORLD, GRIPPER) == pytest.approx(-0.005)


def test_too_narrow_an_opening_puts_a_finger_on_the_target():
    depth = _table_with_boxes(TARGET)
    pose = grasp_to_pose(GRASP, depth, K, CAM_TO_WORLD)
    blockage = finger_blockage(pose, 0.02, depth, K, CAM_TO_WORLD, GRIPPER)
    assert blockage == pytest.approx(0.03 - 0.005, abs=1e-9)


def test_no_valid_depth_in_the_footprints_is_free_and_no_depth_in_the_rectangle_is_nan():
    depth = _table_with_boxes(TARGET)
    pose = grasp_to_pose(GRASP, depth, K, CAM_TO_WORLD)
    holes = depth.copy()
    holes[:, : int(_u(-0.025))] = np.nan
    holes[:, int(_u(0.025)):] = 0.0
    assert finger_blockage(pose, pose.width + 0.01, holes, K, CAM_TO_WORLD, GRIPPER) == FREE
    out = grasp_blockages(np.stack([GRASP, GRASP]), np.full((H, W), np.nan), K, CAM_TO_WORLD, 0.01, GRIPPER)
    assert np.isnan(out).all()


def _result(grasps: np.ndarray) -> DetectionResult:
    obj = DetectedObject(name="box", score=0.9, box=np.array([60.0, 40.0, 100.0, 80.0]), grasps=grasps,
                         grasp_scores=np.linspace(0.9, 0.6, len(grasps)))
    return DetectionResult(objects=[obj], image=np.zeros((H, W, 3), np.uint8), depth=None, class_names=("box",))


def test_drop_blocked_grasps_keeps_the_free_ones_or_all_when_none_is_free():
    depth = _table_with_boxes(TARGET, (0.028, 0.06, 0.02))
    turned = GRASP.copy()
    turned[4] = -90.0  # closing along y: the fingers land on the table in front of and behind the box
    turned[2] = F * 0.07 / (CAMERA_HEIGHT - 0.03)
    kept = drop_blocked_grasps(_result(np.stack([GRASP, turned])), depth, K, CAM_TO_WORLD, 0.0, 0.01, GRIPPER)
    np.testing.assert_allclose(kept.objects[0].grasps, turned[None])
    np.testing.assert_allclose(kept.objects[0].grasp_scores, [0.6])
    both_blocked = drop_blocked_grasps(_result(np.stack([GRASP, GRASP])), depth, K, CAM_TO_WORLD, 0.0, 0.01, GRIPPER)
    assert both_blocked.objects[0].grasps.shape == (2, 5)
