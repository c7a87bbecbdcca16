"""Augmentations move image, depth, mask, boxes and grasps alike."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roigd.data.transforms import AugmentConfig, SceneArrays, augment, hflip, photometric, resize, rot90
from roigd.geometry import grasp_mask

HEIGHT, WIDTH = 23, 31

grasp_strategy = st.tuples(
    st.floats(0.0, WIDTH - 1.0), st.floats(0.0, HEIGHT - 1.0),
    st.floats(1.0, 14.0), st.floats(1.0, 9.0), st.floats(-90.0, 89.99),
)


def _scene(grasp: tuple[float, ...]) -> SceneArrays:
    rng = np.random.default_rng(0)
    g = np.array([grasp], dtype=np.float64)
    mask = grasp_mask(g[0], (HEIGHT, WIDTH)).astype(np.int32)
    x, y = g[0, 0], g[0, 1]
    box = np.array([[max(0.0, x - 3.3), max(0.0, y - 2.1), min(WIDTH - 1.0, x + 4.7), min(HEIGHT - 1.0, y + 1.9)]])
    return SceneArrays(image=rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8),
                       depth=rng.uniform(0.5, 1.5, (HEIGHT, WIDTH)).astype(np.float32),
                       mask=mask, boxes=box, grasps=g)


def _check_consistent(before: SceneArrays, after: SceneArrays, image_op) -> None:
    assert np.array_equal(after.image, image_op(before.image))
    assert np.array_equal(after.depth, image_op(before.depth))
    assert np.array_equal(after.mask, image_op(before.mask))
    assert np.array_equal(grasp_mask(after.grasps[0], after.shape), after.mask.astype(bool))
    b = after.boxes[0]
    cx, cy = after.grasps[0, :2]
    assert b[0] - 1e-9 <= cx <= b[2] + 1e-9 and b[1] - 1e-9 <= cy <= b[3] + 1e-9
    assert b[0] >= -1e-9 and b[1] >= -1e-9 and b[2] <= after.shape[1] - 1 + 1e-9 and b[3] <= after.shape[0] - 1 + 1e-9


@settings(max_examples=40, deadline=None)
@given(grasp_strategy)
def test_hflip_moves_mask_grasp_and_box_alike(grasp):
    scene = _scene(grasp)
    _check_consistent(scene, hflip(scene), lambda a: a[:, ::-1])


@settings(max_examples=40, deadline=None)
@given(grasp_strategy, st.integers(1, 3))
def test_rot90_moves_mask_grasp_and_box_alike(grasp, k):
    scene = _scene(grasp)
    turned = rot90(scene, k)
    assert turned.shape == ((WIDTH, HEIGHT) if k % 2 else (HEIGHT, WIDTH))
    _check_consistent(scene, turned, lambda a: np.rot90(a, k, axes=(0, 1)))


def test_four_quarter_turns_and_two_flips_are_identity():
    scene = _scene((10.3, 7.7, 9.0, 4.0, 33.0))
    back = hflip(hflip(rot90(rot90(rot90(rot90(scene, 1), 1), 1), 1)))
    assert np.array_equal(back.image, scene.image)
    np.testing.assert_allclose(back.grasps, scene.grasps, atol=1e-9)
    np.testing.assert_allclose(back.boxes, scene.boxes, atol=1e-9)


def test_resize_keeps_centres_in_boxes_and_scales_sizes():
    scene = _scene((10.3, 7.7, 9.0, 4.0, 33.0))
    out = resize(scene, 2.0)
    assert out.shape == (2 * HEIGHT, 2 * WIDTH)
    assert out.depth.shape == out.shape and out.mask.shape == out.shape
    np.testing.assert_allclose(out.grasps[0], [21.1, 15.9, 18.0, 8.0, 33.0], atol=1e-9)
    b = out.boxes[0]
    assert b[0] <= out.grasps[0, 0] <= b[2] and b[1] <= out.grasps[0, 1] <= b[3]


def test_photometric_changes_only_the_image_and_is_seeded():
    scene = _scene((10.3, 7.7, 9.0, 4.0, 33.0))
    config = AugmentConfig()
    a = photometric(scene, np.random.default_rng(3), config)
    b = photometric(scene, np.random.default_rng(3), config)
    assert np.array_equal(a.image, b.image) and a.image.dtype == np.uint8
    assert not np.array_equal(a.image, scene.image)
    assert a.depth is scene.depth and a.mask is scene.mask
    assert np.array_equal(a.grasps, scene.grasps) and np.array_equal(a.boxes, scene.boxes)


@pytest.mark.parametrize("seed", range(6))
def test_augment_is_deterministic_and_consistent(seed):
    scene = _scene((12.0, 9.5, 10.0, 5.0, -20.0))
    config = AugmentConfig(photometric=False)
    a = augment(scene, np.random.default_rng(seed), config)
    b = augment(scene, np.random.default_rng(seed), config)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.grasps, b.grasps)
    assert np.array_equal(grasp_mask(a.grasps[0], a.shape), a.mask.astype(bool))


def test_augment_never_modifies_its_input():
    scene = _scene((12.0, 9.5, 10.0, 5.0, -20.0))
    copies = [scene.image.copy(), scene.depth.copy(), scene.mask.copy(), scene.boxes.copy(), scene.grasps.copy()]
    for seed in range(4):
        augment(scene, np.random.default_rng(seed), AugmentConfig())
    for original, now in zip(copies, [scene.image, scene.depth, scene.mask, scene.boxes, scene.grasps]):
        assert np.array_equal(original, now)
