"""Candidate angles of the grasp labeller: across a ring's wall, the radial direction."""

from __future__ import annotations

import numpy as np

from roigd.geometry import angle_difference
from roigd.synth.grasps import edge_distance_and_direction


def test_on_a_ring_the_direction_across_the_wall_is_radial():
    v, u = np.mgrid[0:81, 0:81]
    radius = np.hypot(u - 40, v - 40)
    ring = (radius >= 24) & (radius <= 32)  # a tape roll seen from above: an 8 px wall
    vs, us = np.nonzero(ring)
    distance, direction = edge_distance_and_direction(ring, us, vs)
    assert distance.min() >= 1 and distance.max() <= 5
    wall = distance >= 3  # the pixels the labeller draws centres from, the medial circle among them
    radial = np.rad2deg(np.arctan2(vs - 40, us - 40))
    across = np.rad2deg(np.arctan2(direction[:, 1], direction[:, 0]))
    # A closing direction is an axis: compare modulo 180 degrees.
    off = angle_difference(np.mod(across[wall] + 90, 180) - 90, np.mod(radial[wall] + 90, 180) - 90)
    assert np.median(off) < 10 and np.percentile(off, 95) < 30


def test_on_a_bar_the_direction_across_is_the_short_side():
    bar = np.zeros((30, 80), dtype=bool)
    bar[10:20, 5:75] = True
    vs, us = np.nonzero(bar)
    _, direction = edge_distance_and_direction(bar, us, vs)
    middle = (us > 20) & (us < 60)
    assert np.all(direction[middle, 0] == 0) and np.all(direction[middle, 1] != 0)
