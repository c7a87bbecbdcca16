"""The reach check: grasps on parts lower than the fingers reach are passed over (``grasp_min_height``)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from roigd.errors import UsageError
from roigd.model.factory import build_model
from roigd.model.fcgn import ImageGrasps
from roigd.model.reach import (
    REACH_CANDIDATES,
    candidates_per_object,
    prefer_reachable,
    reachable,
    reachable_candidates,
    surface_heights,
)

TABLE = 0.8
"""Metres from the camera to the (tilted) table at the image centre."""
RAISED = 38
"""Columns of the 128-pixel scenes (30%) that the tests raise above the table."""


def tilted_table_depth(size: int = 128, raised: tuple[int, int, int, int] | None = None,
                       height: float = 0.02) -> torch.Tensor:
    """(size, size) depth of a table tilted away from the camera, with a block ``height`` m high on
    ``raised`` = (x1, y1, x2, y2) pixels (inclusive) standing on it."""
    v, u = torch.meshgrid(torch.arange(size, dtype=torch.float32), torch.arange(size, dtype=torch.float32),
                          indexing="ij")
    depth = 1.0 / (1.0 / TABLE + 0.0004 * (v - size / 2) + 0.0001 * (u - size / 2))
    if raised is not None:
        x1, y1, x2, y2 = raised
        depth[y1:y2 + 1, x1:x2 + 1] -= height
    return depth


def test_surface_heights_measure_a_block_above_a_tilted_table_and_leave_missing_depth_nan() -> None:
    depth = tilted_table_depth(raised=(20, 30, 50, 60), height=0.015)
    depth[100:110, 100:110] = 0.0
    heights = surface_heights(depth)
    assert heights.shape == depth.shape
    assert torch.isnan(heights[100:110, 100:110]).all()
    table = heights[5:15, 80:120]
    assert table.abs().max() < 1e-3
    block = heights[35:55, 25:45]
    assert ((block - 0.015).abs() < 1e-3).all()
    # a block over 30% of the image: the plane is still the table's
    strip = surface_heights(tilted_table_depth(raised=(0, 0, RAISED - 1, 127)))
    assert ((strip[:, :RAISED - 1] - 0.02).abs() < 1e-3).all() and (strip[:, RAISED + 1:].abs() < 1e-3).all()


def test_reachable_needs_the_centre_high_enough_and_keeps_unknown_depth() -> None:
    heights = torch.zeros(40, 60)
    heights[10:20, 10:30] = 0.012  # a handle
    heights[10:20, 30:50] = 0.003  # a blade
    heights[30:, :] = math.nan     # no depth
    grasps = torch.tensor([[15.0, 15.0, 20.0, 8.0, 0.0],    # on the handle
                           [40.0, 15.0, 20.0, 8.0, 0.0],    # on the blade
                           [5.0, 5.0, 20.0, 8.0, 0.0],      # on the table
                           [20.0, 35.0, 20.0, 8.0, 0.0],    # no depth there
                           [-10.0, 15.0, 20.0, 8.0, 0.0]])  # off the image: clamped to the border (table)
    assert reachable(grasps, heights, 0.006).tolist() == [True, False, False, True, False]
    assert reachable(grasps[None], heights, 0.006).shape == (1, 5)


def test_prefer_reachable_demotes_low_grasps_keeps_hopeless_objects_and_truncates() -> None:
    grasps = torch.arange(3 * 4 * 5, dtype=torch.float32).reshape(3, 4, 5)
    scores = torch.tensor([[0.9, 0.8, 0.7, 0.6], [0.9, 0.8, 0.7, 0.6], [0.5, 0.4, 0.3, 0.2]])
    ok = torch.tensor([[False, True, False, True],     # the best is low: the second goes first
                       [True, True, True, True],       # nothing changes
                       [False, False, False, False]])  # none reachable: kept as it is
    kept, kept_scores = prefer_reachable(grasps, scores, ok, k=3)
    assert kept.shape == (3, 3, 5) and kept_scores.shape == (3, 3)
    torch.testing.assert_close(kept[0], grasps[0, [1, 3, 0]])
    torch.testing.assert_close(kept_scores[0], torch.tensor([0.8, 0.6, 0.0]))
    torch.testing.assert_close(kept[1], grasps[1, :3])
    torch.testing.assert_close(kept_scores[1], scores[1, :3])
    torch.testing.assert_close(kept[2], grasps[2, :3])
    torch.testing.assert_close(kept_scores[2], scores[2, :3])
    everything, _ = prefer_reachable(grasps, scores, ok)
    assert everything.shape == (3, 4, 5)


def test_reachable_candidates_of_the_cascade(make_config) -> None:
    depth = tilted_table_depth(raised=(0, 0, RAISED - 1, 127))
    image = torch.cat([torch.full((3, 128, 128), 0.5), depth[None]])
    config = make_config(grasp_min_height=0.006)
    grasps = torch.tensor([[100.0, 60.0, 10.0, 5.0, 0.0], [20.0, 60.0, 10.0, 5.0, 0.0]])
    scores = torch.tensor([0.9, 0.5])
    kept, kept_scores = reachable_candidates(grasps, scores, image, config)
    torch.testing.assert_close(kept, grasps[1:])
    torch.testing.assert_close(kept_scores, scores[1:])
    low = grasps[:1]  # nothing reachable: all stay
    torch.testing.assert_close(reachable_candidates(low, scores[:1], image, config)[0], low)
    torch.testing.assert_close(reachable_candidates(grasps, scores, image, make_config())[0], grasps)  # off


def _raised_left_strip(images: list[torch.Tensor]) -> list[torch.Tensor]:
    """The scenes with depth: the left :data:`RAISED` columns of each image 2 cm above a tilted table."""
    return [torch.cat([img, tilted_table_depth(img.shape[-1], raised=(0, 0, RAISED - 1, img.shape[-2] - 1))[None]])
            for img in images]


def test_roigd_with_the_check_puts_each_objects_reachable_grasps_first(make_config, scenes) -> None:
    images, _ = scenes
    rgbd = _raised_left_strip(images)
    plain = build_model("roigd", 2, make_config(box_score_thresh=0.0)).eval()
    checked = build_model("roigd", 2, make_config(box_score_thresh=0.0, grasp_min_height=0.006)).eval()
    checked.load_state_dict(plain.state_dict())
    assert candidates_per_object(checked.config) == REACH_CANDIDATES * checked.config.grasp_top_k
    with torch.no_grad():
        before = plain(images)
        after = checked(rgbd)
        plain_rgbd = plain(rgbd)  # an RGB network ignores a depth channel it does not use
    demoted = 0
    for b, a, p, image in zip(before, after, plain_rgbd, rgbd):
        torch.testing.assert_close(p["grasps"], b["grasps"])
        torch.testing.assert_close(a["boxes"], b["boxes"])
        n, k = b["grasp_scores"].shape
        assert a["grasps"].shape == (n, k, 5) and a["grasp_scores"].shape == (n, k)
        ok = reachable(a["grasps"], surface_heights(image[3]), 0.006)
        assert (a["grasp_scores"][:, :-1] >= a["grasp_scores"][:, 1:]).all()
        for i in range(n):
            if ok[i].any():  # reachable ones first; the low ones after, scored 0
                first_low = int((~ok[i]).nonzero()[0]) if (~ok[i]).any() else k
                assert ok[i, :first_low].all() and not ok[i, first_low:].any()
                assert (a["grasp_scores"][i, first_low:] == 0).all()
                demoted += k - first_low
            else:  # none reachable among its candidates: its best grasps as without the check
                torch.testing.assert_close(a["grasps"][i], b["grasps"][i])
        moved = ok[:, 0] & ~reachable(b["grasps"][:, 0], surface_heights(image[3]), 0.006)
        assert not (a["grasps"][moved, 0] == b["grasps"][moved, 0]).all(dim=-1).any()
    assert demoted > 0  # the check did something on these scenes


def test_the_check_needs_depth(make_config, scenes) -> None:
    images, _ = scenes
    model = build_model("roigd", 2, make_config(box_score_thresh=0.0, grasp_min_height=0.006)).eval()
    with pytest.raises(UsageError, match="needs depth in the input's channel 3"):
        with torch.no_grad():
            model(images)


def test_the_cascade_gives_each_object_its_closest_reachable_grasp(make_config, scenes, monkeypatch) -> None:
    images, _ = scenes
    model = build_model("cascade", 2, make_config(box_score_thresh=0.0, grasp_min_height=0.006)).eval()
    candidates = ImageGrasps(grasps=torch.tensor([[100.0, 64.0, 10.0, 5.0, 0.0], [10.0, 64.0, 10.0, 5.0, 45.0]]),
                             scores=torch.tensor([0.9, 0.3]))
    monkeypatch.setattr(model.grasper, "all_grasps", lambda imgs, score_thresh=None: [candidates for _ in imgs])
    with torch.no_grad():
        out = model(_raised_left_strip(images))
    for det in out:  # only x < RAISED is raised: every object takes the grasp there
        assert det["boxes"].shape[0] > 0
        torch.testing.assert_close(det["grasps"][:, 0, 0], torch.full((det["boxes"].shape[0],), 10.0))


def test_calibrates_replay_of_the_cascade_applies_the_check(make_config, scenes) -> None:
    from types import SimpleNamespace

    from roigd.train.cascade_threshold import _run_once, replay_cascade

    images, _ = scenes
    rgbd = _raised_left_strip(images)
    model = build_model("cascade", 2, make_config(box_score_thresh=0.0, grasp_min_height=0.006)).eval()
    outputs = _run_once(SimpleNamespace(model=model), [(image, {}) for image in rgbd], 0.0, progress=False)
    scores = torch.cat([o.scores for o in outputs])
    assert all(o.reachable is not None for o in outputs) and scores.numel() > 0
    mattered = False
    for threshold in (0.0, float(scores.median())):
        model.config = model.config.replace(cascade_grasp_thresh=threshold)
        for image, out in zip(rgbd, outputs):
            with torch.no_grad():
                direct = model([image])[0]
            replayed = replay_cascade(out, threshold, model.config)
            assert direct.keys() == replayed.keys()
            for key in direct:
                torch.testing.assert_close(direct[key], replayed[key])
            unchecked = replay_cascade(dataclasses.replace(out, reachable=None), threshold, model.config)
            mattered |= not torch.equal(unchecked["grasps"], replayed["grasps"])
    assert mattered  # the check chose other grasps than the plain cascade on these scenes


def test_fcgn_with_the_check_keeps_its_grasp_count(make_config, scenes) -> None:
    images, _ = scenes
    model = build_model("fcgn", 2, make_config(grasp_min_height=0.006, fcgn_top_k=30)).eval()
    rgbd = _raised_left_strip(images)
    with torch.no_grad():
        out = model(rgbd)
    for det, image in zip(out, rgbd):
        assert det["grasps"].shape == (1, 30, 5)
        ok = reachable(det["grasps"][0], surface_heights(image[3]), 0.006)
        if ok.any():
            first_low = int((~ok).nonzero()[0]) if (~ok).any() else 30
            assert ok[:first_low].all() and not ok[first_low:].any()


@pytest.mark.parametrize("bad", [0.0, -0.01, 0.2])
def test_a_bad_min_height_is_refused(make_config, bad) -> None:
    with pytest.raises(UsageError, match="grasp_min_height must be in"):
        make_config(grasp_min_height=bad)
