"""Camera maths, image grasp -> pose, object makers and the simulated gripper."""

from __future__ import annotations

import math

import numpy as np
import pytest

p = pytest.importorskip("pybullet")

from roigd.errors import DataError  # noqa: E402
from roigd.synth.camera import depth_to_world, look_down_camera, pixels_to_world, world_to_pixels  # noqa: E402
from roigd.synth.gripper import Gripper, GripperConfig  # noqa: E402
from roigd.synth.objects import CATEGORIES, ObjectSpec, make_object, spawn_object  # noqa: E402
from roigd.synth.pose import grasp_to_pose  # noqa: E402


@pytest.fixture()
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def _table(cid):
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.02], physicsClientId=cid)
    return p.createMultiBody(0, col, col, basePosition=[0, 0, -0.02], physicsClientId=cid)


def test_matrices_match_pybullet():
    cam = look_down_camera(np.array([0.1, -0.05, 0.0]), 0.8, 70.0, 30.0, 320, 240, 45.0)
    ref_view = p.computeViewMatrix(cam.eye, cam.target, cam.up)
    ref_proj = p.computeProjectionMatrixFOV(cam.fov, 320 / 240, cam.near, cam.far)
    np.testing.assert_allclose(cam.view_matrix(), ref_view, atol=1e-6)
    np.testing.assert_allclose(cam.projection_matrix(), ref_proj, atol=1e-6)
    assert math.isclose(cam.eye[2], 0.8)


def test_render_depth_and_back_projection(client):
    table = _table(client)
    cam = look_down_camera(np.zeros(3), 0.7, 65.0, 90.0, 160, 120, 45.0)
    _, _, _, buf, seg = p.getCameraImage(160, 120, cam.view_matrix(), cam.projection_matrix(),
                                         renderer=p.ER_TINY_RENDERER, physicsClientId=client)
    depth = cam.depth_from_buffer(np.reshape(buf, (120, 160)))
    pts = depth_to_world(depth, cam.K, cam.cam_to_world)
    on_table = np.reshape(seg, (120, 160)) == table
    assert np.nanmax(np.abs(pts[on_table][:, 2])) < 0.003
    uv, z = world_to_pixels(pts[60, 80][None], cam.K, cam.cam_to_world)
    np.testing.assert_allclose(uv[0], [80, 60], atol=1e-6)
    np.testing.assert_allclose(pixels_to_world(uv, z, cam.K, cam.cam_to_world)[0], pts[60, 80], atol=1e-9)


def test_grasp_to_pose_on_a_synthetic_depth_image():
    cam = look_down_camera(np.zeros(3), 0.7, 80.0, 90.0, 160, 120, 45.0)
    K, c2w = cam.K, cam.cam_to_world
    depth = np.full((120, 160), np.nan, dtype=np.float32)
    vs, us = np.mgrid[0:120, 0:160]
    # The plane z = 0.03 seen by the camera: solve the ray for every pixel.
    from roigd.synth.camera import intersect_horizontal_plane
    hits = intersect_horizontal_plane(np.stack([us.ravel(), vs.ravel()], 1), 0.03, K, c2w)
    cam_pts = (hits - c2w[:3, 3]) @ c2w[:3, :3]
    depth[:] = cam_pts[:, 2].reshape(120, 160)
    depth[:5, :5] = np.nan
    pose = grasp_to_pose(np.array([80.0, 60.0, 30.0, 10.0, 0.0]), depth, K, c2w)
    assert abs(pose.position[2] - 0.03) < 1e-6
    px_per_m = K[0, 0] / depth[60, 80]
    assert abs(pose.width - 30.0 / px_per_m) / pose.width < 0.05
    np.testing.assert_allclose(pose.approach, [0, 0, -1])
    assert abs(pose.closing @ pose.approach) < 1e-9
    np.testing.assert_allclose(pose.rotation @ pose.rotation.T, np.eye(3), atol=1e-9)
    with pytest.raises(DataError):
        grasp_to_pose(np.array([80.0, 60.0, 30.0, 10.0, 0.0]), np.full_like(depth, np.nan), K, c2w)


def test_every_category_spawns_and_round_trips(client):
    rng = np.random.default_rng(0)
    assert len(CATEGORIES) >= 12 and len(set(CATEGORIES)) == len(CATEGORIES)
    for category in CATEGORIES:
        spec = make_object(category, rng)
        assert ObjectSpec.from_dict(spec.to_dict()) == spec
        body = spawn_object(client, spec, (0, 0, 1), spec.drop_orientation)
        lo, hi = p.getAABB(body, physicsClientId=client)
        assert 0.005 < max(np.subtract(hi, lo)) < 0.35, category


def test_colour_does_not_follow_the_class():
    rng = np.random.default_rng(1)
    hues = [make_object("mug", rng).rgba[:3] for _ in range(20)]
    assert np.std(np.asarray(hues), axis=0).min() > 0.1


def test_gripper_lifts_a_narrow_box_and_not_a_wide_one(client):
    _table(client)
    he = (0.06, 0.02, 0.03)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=client)
    box = p.createMultiBody(0.2, col, col, basePosition=[0, 0, 0.03], physicsClientId=client)
    p.changeDynamics(box, -1, lateralFriction=0.9, physicsClientId=client)
    gripper = Gripper.create(client, GripperConfig())
    state = p.saveState(physicsClientId=client)
    results = {}
    for name, closing in (("narrow", (0.0, 1.0, 0.0)), ("wide", (1.0, 0.0, 0.0))):
        p.restoreState(state, physicsClientId=client)
        x = np.asarray(closing)
        z = np.array([0.0, 0.0, -1.0])
        matrix = np.eye(4)
        matrix[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        matrix[:3, 3] = [0.0, 0.0, 0.06]
        results[name] = gripper.execute(matrix, 0.08, box, [])
    assert results["narrow"].success and results["narrow"].owner_rise >= 0.1
    assert not results["wide"].success


def test_other_approach_modes_on_a_flat_table():
    from roigd.synth.camera import intersect_horizontal_plane
    from roigd.synth.pose import PoseConfig

    cam = look_down_camera(np.zeros(3), 0.7, 65.0, 90.0, 160, 120, 45.0)
    K, c2w = cam.K, cam.cam_to_world
    vs, us = np.mgrid[0:120, 0:160]
    hits = intersect_horizontal_plane(np.stack([us.ravel(), vs.ravel()], 1), 0.0, K, c2w)
    depth = ((hits - c2w[:3, 3]) @ c2w[:3, :3])[:, 2].reshape(120, 160).astype(np.float32)
    grasp = np.array([80.0, 60.0, 20.0, 10.0, 30.0])
    normal = grasp_to_pose(grasp, depth, K, c2w, PoseConfig(approach="normal"))
    np.testing.assert_allclose(normal.approach, [0, 0, -1], atol=1e-3)
    ray = grasp_to_pose(grasp, depth, K, c2w, PoseConfig(approach="ray"))
    assert ray.approach[2] < -0.8 and abs(ray.closing @ ray.approach) < 1e-9
    with pytest.raises(ValueError):
        grasp_to_pose(grasp, depth, K, c2w, PoseConfig(approach="sideways"))
