"""3-D grasp poses on depth images whose answer is known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roigd.errors import DataError
from roigd.robot.pose import Intrinsics, camera_grasp_pose, load_extrinsics, load_intrinsics, pose_to_dict

H, W = 48, 64
CAM = Intrinsics(fx=500.0, fy=500.0, cx=31.5, cy=23.5, width=W, height=H)


def _plane(z: float = 0.5) -> np.ndarray:
    return np.full((H, W), z, dtype=np.float32)


def test_plane_facing_camera():
    pose = camera_grasp_pose(np.array([31.5, 23.5, 50.0, 20.0, 0.0]), _plane(0.5), CAM)
    np.testing.assert_allclose(pose.position, [0.0, 0.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(pose.approach, [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(np.abs(pose.closing), [1.0, 0.0, 0.0], atol=1e-9)
    assert pose.width == pytest.approx(50 * 0.5 / 500)
    assert pose.jaw == pytest.approx(20 * 0.5 / 500)
    np.testing.assert_allclose(pose.matrix[:3, :3].T @ pose.matrix[:3, :3], np.eye(3), atol=1e-9)


def test_vertical_grasp_closes_along_image_rows():
    pose = camera_grasp_pose(np.array([40.0, 20.0, 30.0, 10.0, 90.0]), _plane(0.8), CAM)
    np.testing.assert_allclose(np.abs(pose.closing), [0.0, 1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pose.position, [(40 - 31.5) * 0.8 / 500, (20 - 23.5) * 0.8 / 500, 0.8], atol=1e-9)
    assert pose.width == pytest.approx(30 * 0.8 / 500)


def test_box_on_table_grasp_point_is_the_closest_surface():
    depth = _plane(0.6)
    depth[15:33, 28:36] = 0.5  # a box 10 cm tall seen from above, narrower than the rectangle
    pose = camera_grasp_pose(np.array([31.5, 23.5, 30.0, 8.0, 0.0]), depth, CAM)
    assert pose.position[2] == pytest.approx(0.5)
    np.testing.assert_allclose(pose.approach, [0.0, 0.0, 1.0], atol=1e-9)
    assert pose.width == pytest.approx(30 * 0.5 / 500)


def test_tilted_plane_approach_is_against_its_normal():
    vs, us = np.mgrid[0:H, 0:W]
    x_over_z = (us - CAM.cx) / CAM.fx
    depth = (0.5 / (1.0 - 0.5 * x_over_z)).astype(np.float64)  # plane z = 0.5 + 0.5 x
    pose = camera_grasp_pose(np.array([31.5, 23.5, 20.0, 10.0, 0.0]), depth, CAM)
    expected = np.array([-0.5, 0.0, 1.0]) / np.linalg.norm([-0.5, 0.0, 1.0])
    np.testing.assert_allclose(pose.approach, expected, atol=1e-3)


def test_missing_depth_is_ignored_and_no_depth_is_an_error():
    depth = _plane(0.5)
    depth[:, :30] = np.nan
    depth[:, 34:] = 0.0
    pose = camera_grasp_pose(np.array([31.5, 23.5, 20.0, 10.0, 0.0]), depth, CAM)
    assert pose.position[2] == pytest.approx(0.5)
    with pytest.raises(DataError, match="no valid depth"):
        camera_grasp_pose(np.array([10.0, 10.0, 10.0, 6.0, 0.0]), depth, CAM, source="d.tiff")


def test_depth_and_intrinsics_that_do_not_fit(tmp_path):
    with pytest.raises(DataError, match="intrinsics are for 64x48"):
        camera_grasp_pose(np.array([10.0, 10.0, 10.0, 6.0, 0.0]), np.full((40, 64), 0.5), CAM, source="k.json")
    bad = {"bad.json": "{nope", "neg.json": json.dumps({"fx": -1, "fy": 500, "cx": 3, "cy": 3, "width": 8,
                                                         "height": 8}),
           "pp.json": json.dumps({"fx": 5, "fy": 5, "cx": 30, "cy": 3, "width": 8, "height": 8}),
           "k.json": json.dumps({"K": [[5, 0, 3], [0, 5, 3]], "width": 8, "height": 8}),
           "size.json": json.dumps({"fx": 5, "fy": 5, "cx": 3, "cy": 3, "width": 8.5, "height": 8})}
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(DataError, match=name):
            load_intrinsics(tmp_path / name)
    with pytest.raises(DataError, match="no such"):
        load_intrinsics(tmp_path / "missing.json")


def test_intrinsics_file_forms_agree(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"fx": 500, "fy": 510, "cx": 31.5, "cy": 23.5, "width": W,
                                                  "height": H}))
    (tmp_path / "b.json").write_text(json.dumps({"K": [[500, 0, 31.5], [0, 510, 23.5], [0, 0, 1]], "width": W,
                                                  "height": H}))
    assert load_intrinsics(tmp_path / "a.json") == load_intrinsics(tmp_path / "b.json")
    pose = camera_grasp_pose(np.array([31.5, 23.5, 50.0, 20.0, 0.0]), _plane(), load_intrinsics(tmp_path / "a.json"))
    out = pose_to_dict(pose)
    assert set(out) == {"position", "approach", "closing", "width", "jaw", "matrix"}
    assert np.asarray(out["matrix"]).shape == (4, 4)


def test_extrinsics_files_are_read_and_checked(tmp_path):
    down = [[1.0, 0, 0, 0.1], [0, -1.0, 0, 0], [0, 0, -1.0, 0.6], [0, 0, 0, 1.0]]
    (tmp_path / "t.json").write_text(json.dumps({"cam_to_world": down}))
    np.testing.assert_allclose(load_extrinsics(tmp_path / "t.json"), down)
    scaled = np.array(down) * np.array([[2.0], [1], [1], [1]])
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    bad = {"syntax.json": '{"cam_to_world": [1, 2', "shape.json": json.dumps({"cam_to_world": [[1, 0], [0, 1]]}),
           "scaled.json": json.dumps({"cam_to_world": scaled.tolist()}),
           "mirror.json": json.dumps({"cam_to_world": mirrored.tolist()}),
           "row.json": json.dumps({"cam_to_world": [*down[:3], [0, 0, 1, 1]]}),
           "key.json": json.dumps({"T": down}), "text.json": json.dumps({"cam_to_world": "eye"})}
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(DataError, match=name):
            load_extrinsics(tmp_path / name)
    with pytest.raises(DataError, match=r"syntax.json:1: malformed JSON"):
        load_extrinsics(tmp_path / "syntax.json")
    with pytest.raises(DataError, match="no such extrinsics"):
        load_extrinsics(tmp_path / "missing.json")
    # a pose in the robot frame: the camera 0.6 m above a flat table at z = 0
    pose = camera_grasp_pose(np.array([31.5, 23.5, 20.0, 10.0, 0.0]), np.full((H, W), 0.6), CAM, np.asarray(down))
    assert pose.position[2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(pose.approach, [0.0, 0.0, -1.0], atol=1e-9)
