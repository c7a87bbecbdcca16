"""GraspCoder: anchors, encode/decode round trip, the angle wrap; torch twins of geometry."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roigd import geometry
from roigd.model.grasp_coder import GraspCoder, flatten_head_output, normalize_angle, scale_grasps


def test_normalize_angle_matches_geometry() -> None:
    values = np.concatenate([np.linspace(-400, 400, 801), [-90.0, 90.0, -1e-12, 89.999999, -270.0]])
    ours = normalize_angle(torch.tensor(values, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(ours, geometry.normalize_angle(values), atol=1e-9)
    assert ours.min() >= -90.0 and ours.max() < 90.0


@pytest.mark.parametrize("sx, sy", [(0.5, 0.5), (2.0, 1.0), (0.7, 1.3)])
def test_scale_grasps_matches_geometry(sx: float, sy: float) -> None:
    rng = np.random.default_rng(0)
    g = np.column_stack([rng.uniform(0, 100, 20), rng.uniform(0, 100, 20), rng.uniform(5, 40, 20),
                         rng.uniform(3, 20, 20), rng.uniform(-90, 90, 20)])
    ours = scale_grasps(torch.tensor(g), sx, sy).numpy()
    expected = geometry.scale_grasps(g, sx, sy)
    np.testing.assert_allclose(ours[:, :4], expected[:, :4], atol=1e-6)
    assert np.all(geometry.angle_difference(ours[:, 4], expected[:, 4]) < 1e-6)


def test_anchor_angles_and_layout() -> None:
    coder = GraspCoder(anchor_size=12, num_angles=4, target_std=0.4)
    np.testing.assert_allclose(coder.anchor_angles().numpy(), [-67.5, -22.5, 22.5, 67.5])
    anchors = coder.anchors(torch.tensor([[0.0, 0.0, 70.0, 35.0]]), (7, 7))
    assert anchors.shape == (1, 7 * 7 * 4, 5)
    # order (row, col, angle): anchor 4 is row 0, col 1, first angle
    np.testing.assert_allclose(anchors[0, 4].numpy(), [15.0, 2.5, 12.0, 12.0, -67.5])
    np.testing.assert_allclose(anchors[0, -1].numpy(), [65.0, 32.5, 12.0, 12.0, 67.5])


def test_flatten_head_output_follows_anchor_order() -> None:
    k, gh, gw = 4, 2, 3
    raw = torch.arange(5 * k * gh * gw, dtype=torch.float32).view(1, 5 * k, gh, gw)
    flat = flatten_head_output(raw, 5)
    # anchor (row 1, col 2, angle 3), field 4 is channel 3 * 5 + 4 at (1, 2)
    assert flat[0, (1 * gw + 2) * k + 3, 4] == raw[0, 3 * 5 + 4, 1, 2]


def test_encode_decode_round_trip() -> None:
    coder = GraspCoder(anchor_size=12, num_angles=4, target_std=0.4)
    anchors = coder.anchors(torch.tensor([[10.0, 20.0, 80.0, 90.0]]), (7, 7))[0]
    rng = np.random.default_rng(1)
    grasps = torch.tensor(np.column_stack([rng.uniform(10, 80, anchors.shape[0]), rng.uniform(20, 90, anchors.shape[0]),
                                           rng.uniform(4, 60, anchors.shape[0]), rng.uniform(2, 30, anchors.shape[0]),
                                           rng.uniform(-90, 90, anchors.shape[0])]), dtype=torch.float32)
    back = coder.decode(coder.encode(grasps, anchors), anchors)
    np.testing.assert_allclose(back[:, :4].numpy(), grasps[:, :4].numpy(), rtol=1e-5, atol=1e-3)
    diff = geometry.angle_difference(back[:, 4].numpy(), grasps[:, 4].numpy())
    assert np.all(diff < 1e-3)


def test_angle_wrap_near_plus_minus_90() -> None:
    coder = GraspCoder(anchor_size=12, num_angles=4, target_std=0.4)
    anchor = torch.tensor([[50.0, 50.0, 12.0, 12.0, -67.5]])
    for theta in (89.0, -89.0, -90.0, 89.999):
        grasp = torch.tensor([[50.0, 50.0, 20.0, 10.0, theta]])
        delta = coder.encode(grasp, anchor)
        # the wrapped difference is small: 89 is 23.5 degrees from -67.5, not 156.5
        assert abs(float(delta[0, 4]) * 0.4 * 22.5) <= 25.0
        back = coder.decode(delta, anchor)
        assert float(back[0, 4]) >= -90.0 and float(back[0, 4]) < 90.0
        assert geometry.angle_difference(float(back[0, 4]), theta) < 1e-3
