"""Grasp geometry: the convention, rotated IoU, the rectangle metric, transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from roigd import geometry as geo

coord = st.floats(0.0, 200.0, allow_nan=False)
side = st.floats(2.0, 60.0, allow_nan=False)
angle = st.floats(-90.0, 89.999, allow_nan=False)
grasp = st.tuples(coord, coord, side, side, angle).map(lambda t: np.array(t, dtype=np.float64))


def test_formats_md_worked_example() -> None:
    corners = np.array([[[253, 319.7], [309, 324], [307, 350], [251, 345.7]]])
    x, y, w, h, theta = geo.corners_to_grasps(corners)[0]
    assert (x, y) == pytest.approx((280.0, 334.85))
    assert w == pytest.approx(56.2, abs=0.05)
    assert h == pytest.approx(26.1, abs=0.05)
    assert theta == pytest.approx(-4.4, abs=0.05)


def test_corner_order_and_screen_orientation() -> None:
    # theta = 90: the w side points up the screen (towards smaller y).
    c = geo.grasps_to_corners(np.array([[10.0, 10.0, 4.0, 2.0, 90.0]]))[0]
    assert c[1] - c[0] == pytest.approx([0.0, -4.0], abs=1e-12)
    assert c[2] - c[1] == pytest.approx([2.0, 0.0], abs=1e-12)


@given(grasp)
def test_corner_round_trip(g: np.ndarray) -> None:
    back = geo.corners_to_grasps(geo.grasps_to_corners(g))[0]
    assert back[:4] == pytest.approx(g[:4], abs=1e-7)
    assert geo.angle_difference(back[4], g[4]) == pytest.approx(0.0, abs=1e-7)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_normalize_angle_range(t: float) -> None:
    n = geo.normalize_angle(t)
    assert -90.0 <= n < 90.0
    assert geo.angle_difference(n, t) == pytest.approx(0.0, abs=1e-6)


def test_angle_difference_modulo_180() -> None:
    assert geo.angle_difference(-89.0, 89.0) == pytest.approx(2.0)
    assert geo.angle_difference(10.0, 190.0) == pytest.approx(0.0)
    assert geo.angle_difference(0.0, 90.0) == pytest.approx(90.0)


def test_nearly_coincident_edges_are_one_boundary() -> None:
    """Edges 5e-6 apart on rectangles of very different length (found by hypothesis)."""
    a = np.array([0.0, 0.0, 2.0, 2.00001, 0.0])
    b = np.array([0.0, 0.0, 50.0, 2.0, 0.0])
    expected = 4.0 / (2.0 * 2.00001 + 100.0 - 4.0)
    assert geo.rotated_iou(a, b)[0, 0] == pytest.approx(expected, abs=1e-6)
    assert geo.rotated_iou(b, a)[0, 0] == pytest.approx(expected, abs=1e-6)


@settings(max_examples=60)
@given(grasp, grasp)
def test_iou_symmetric_and_matches_shapely(a: np.ndarray, b: np.ndarray) -> None:
    ab, ba = geo.rotated_iou(a, b)[0, 0], geo.rotated_iou(b, a)[0, 0]
    assert ab == pytest.approx(ba, abs=1e-9)
    pa, pb = Polygon(geo.grasps_to_corners(a)[0]), Polygon(geo.grasps_to_corners(b)[0])
    ref = pa.intersection(pb).area / pa.union(pb).area
    assert ab == pytest.approx(ref, abs=1e-7)


@given(grasp)
def test_iou_identity_and_half_turn(g: np.ndarray) -> None:
    turned = g.copy()
    turned[4] += 180.0
    assert geo.rotated_iou(g, g)[0, 0] == pytest.approx(1.0, abs=1e-9)
    assert geo.rotated_iou(g, turned)[0, 0] == pytest.approx(1.0, abs=1e-9)


def test_iou_hand_cases() -> None:
    a = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    shifted = np.array([[2.0, 0.0, 4.0, 2.0, 0.0]])  # overlap 2x2 = 4, union 12
    assert geo.rotated_iou(a, shifted)[0, 0] == pytest.approx(4.0 / 12.0)
    cross = np.array([[0.0, 0.0, 4.0, 2.0, 90.0]])  # overlap 2x2 = 4, union 12
    assert geo.rotated_iou(a, cross)[0, 0] == pytest.approx(4.0 / 12.0)
    far = np.array([[100.0, 0.0, 4.0, 2.0, 0.0]])
    assert geo.rotated_iou(a, far)[0, 0] == 0.0
    touching = np.array([[4.0, 0.0, 4.0, 2.0, 0.0], [0.0, 2.0, 4.0, 2.0, 180.0]])
    assert geo.rotated_iou(a, touching)[0] == pytest.approx([0.0, 0.0], abs=1e-12)
    inner_on_edge = np.array([[1.0, 0.0, 2.0, 2.0, 0.0]])  # shares three edges' lines with a
    assert geo.rotated_iou(a, inner_on_edge)[0, 0] == pytest.approx(0.5)
    degenerate = np.array([[0.0, 0.0, 0.0, 2.0, 0.0]])
    assert geo.rotated_iou(a, degenerate)[0, 0] == 0.0


def test_iou_matrix_shape_and_empty() -> None:
    a = np.zeros((3, 5)) + [10, 10, 5, 5, 0]
    assert geo.rotated_iou(a, np.zeros((0, 5))).shape == (3, 0)
    assert geo.rotated_iou(a, a[:2]).shape == (3, 2)


def test_rectangle_metric_thresholds() -> None:
    truth = np.array([[50.0, 50.0, 40.0, 20.0, 0.0]])
    assert geo.rectangle_metric(np.array([[50, 50, 40, 20, 29.0]]), truth)[0]
    assert not geo.rectangle_metric(np.array([[50, 50, 40, 20, 31.0]]), truth)[0]
    assert geo.rectangle_metric(np.array([[50, 50, 40, 20, 179.0]]), truth)[0]
    # Same angle, shifted so that IoU is just above and just below 0.25.
    # Overlap of a 40-wide rectangle shifted by d: (40 - d) / (40 + d); 0.25 at d = 24.
    assert geo.rectangle_metric(np.array([[73.9, 50, 40, 20, 0.0]]), truth)[0]
    assert not geo.rectangle_metric(np.array([[74.1, 50, 40, 20, 0.0]]), truth)[0]
    assert geo.rectangle_metric(np.zeros((0, 5)), truth).shape == (0,)
    assert not geo.rectangle_metric(truth, np.zeros((0, 5)))[0]


pixel_grasp = st.tuples(
    st.integers(8, 23), st.integers(8, 31), st.floats(4.0, 12.0), st.floats(2.0, 8.0), angle,
).map(lambda t: np.array(t, dtype=np.float64))


@settings(max_examples=40)
@given(pixel_grasp, st.integers(1, 3))
def test_rot90_keeps_grasp_on_same_pixels(g: np.ndarray, k: int) -> None:
    shape = (32, 40)
    mask = geo.grasp_mask(g, shape)
    turned = geo.rot90_grasps(g, shape, k)
    turned_shape = shape if k % 2 == 0 else shape[::-1]
    assert np.array_equal(geo.grasp_mask(turned, turned_shape), np.rot90(mask, k))


@settings(max_examples=40)
@given(pixel_grasp)
def test_flips_keep_grasp_on_same_pixels(g: np.ndarray) -> None:
    shape = (32, 40)
    mask = geo.grasp_mask(g, shape)
    assert np.array_equal(geo.grasp_mask(geo.hflip_grasps(g, shape[1]), shape), mask[:, ::-1])
    assert np.array_equal(geo.grasp_mask(geo.vflip_grasps(g, shape[0]), shape), mask[::-1])


@given(pixel_grasp, st.integers(0, 6), st.integers(0, 6))
def test_crop_keeps_grasp_on_same_pixels(g: np.ndarray, x0: int, y0: int) -> None:
    shape = (32, 40)
    mask = geo.grasp_mask(g, shape)
    cropped = geo.crop_grasps(g, x0, y0)
    assert np.array_equal(geo.grasp_mask(cropped, (shape[0] - y0, shape[1] - x0)), mask[y0:, x0:])


def test_rotate_matches_rot90_about_image_centre() -> None:
    g = np.array([[5.0, 7.0, 6.0, 3.0, 20.0]])
    shape = (10, 20)  # H, W: np.rot90 maps (x, y) -> (y, W - 1 - x)
    centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    turned = geo.rotate_grasps(g, 90.0, centre)
    # rot90 of a non-square image also moves the origin by (H - W) / 2 in x and (W - H) / 2 in y.
    expected = geo.rot90_grasps(g, shape, 1)
    shift = np.array([(shape[1] - shape[0]) / 2.0, (shape[0] - shape[1]) / 2.0]) * [-1, -1]
    assert turned[0, :2] + shift == pytest.approx(expected[0, :2])
    assert geo.angle_difference(turned[0, 4], expected[0, 4]) == pytest.approx(0.0)


def test_scale_isotropic_and_anisotropic() -> None:
    g = np.array([[10.0, 20.0, 8.0, 4.0, 0.0]])
    half = geo.scale_grasps(g, 0.5)
    assert half[0] == pytest.approx([4.75, 9.75, 4.0, 2.0, 0.0])
    stretched = geo.scale_grasps(g, 2.0, 1.0)
    assert stretched[0, 2:] == pytest.approx([16.0, 4.0, 0.0])
    vertical = geo.scale_grasps(np.array([[10.0, 20.0, 8.0, 4.0, 90.0]]), 2.0, 1.0)
    assert vertical[0, 2:4] == pytest.approx([8.0, 8.0])


def test_points_and_box_helpers() -> None:
    g = np.array([[10.0, 10.0, 4.0, 2.0, 0.0]])
    inside = geo.points_in_grasps(np.array([[10, 10], [11.9, 10.9], [12.5, 10]]), g)
    assert inside.tolist() == [[True, True, False]]
    fingers = geo.finger_points(g)[0]
    assert fingers.tolist() == [[8.0, 10.0], [12.0, 10.0]]
    assert geo.grasps_bounding_box(g).tolist() == [8.0, 9.0, 12.0, 11.0]
    assert geo.box_iou([[0, 0, 2, 2]], [[1, 0, 3, 2]])[0, 0] == pytest.approx(1.0 / 3.0)


def test_bad_shape_is_rejected() -> None:
    with pytest.raises(ValueError):
        geo.as_grasps(np.zeros((3, 4)))


@settings(max_examples=40)
@given(st.tuples(st.floats(-10, 50), st.floats(-10, 40), st.floats(1.0, 30.0), st.floats(1.0, 20.0), angle))
def test_grasp_mask_equals_testing_every_pixel(t: tuple) -> None:
    g = np.array(t, dtype=np.float64)
    shape = (32, 40)
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]]
    every = geo.points_in_grasps(np.stack([xs.ravel(), ys.ravel()], axis=1), g).reshape(shape)
    assert np.array_equal(geo.grasp_mask(g, shape), every)
