"""Grasps the gripper can reach: a check on the depth image (beyond the paper; off by default).

A parallel gripper's fingers stop a little above the table, so a grasp whose
centre lies on a part lower than that (a knife's 3 mm blade, the rim of a
plate) slips from them however well the rectangle fits the image; the
synthetic labeller never labels such grasps (they fail its lift test), and
the simulated robot skips them (``roigd sim-grasp --min-height``). With
``ModelConfig.grasp_min_height`` set and depth in the input (channel 3,
metres; any input mode, see :func:`roigd.data.torch_dataset.compose_input`),
the networks pass such grasps over at inference:

- the height of a grasp is the surface's height at its centre pixel above the
  image's dominant plane (the table; :func:`surface_heights`), measured along
  the optical axis (for a camera looking down at 60-80 degrees up to 15% more
  than the true height); a pixel without depth counts as reachable;
- ROI-GD decodes :data:`REACH_CANDIDATES` times ``grasp_top_k`` grasps per
  object, gives those lower than ``grasp_min_height`` the score 0 (a grasp the
  gripper cannot execute is not right), keeps the reachable ones best first
  and then the first ``grasp_top_k`` (:func:`prefer_reachable`); an object none
  of whose candidates is reachable keeps them as they are; FCGN alone does
  the same with its image's grasps;
- the cascade gives each object the closest of FCGN's reachable candidates
  (all of them in an image where none is reachable).

The network and its training do not change: the check is a setting of the
model at inference (``roigd eval --min-grasp-height M``, ``Detector.load(...,
min_grasp_height=M)``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.transform import HEIGHT_UNIT, height_above_plane

REACH_CANDIDATES = 4
"""With the check on, ROI-GD decodes this many times ``grasp_top_k`` grasps per object to choose from."""


def candidates_per_object(config: ModelConfig) -> int:
    """Grasps ROI-GD decodes per object: ``grasp_top_k``, times :data:`REACH_CANDIDATES` with the check."""
    return config.grasp_top_k * (1 if config.grasp_min_height is None else REACH_CANDIDATES)


def depth_of(image: Tensor) -> Tensor:
    """The depth channel (H, W) metres of one model input (C, H, W); UsageError when it has none."""
    if image.shape[0] < 4:
        raise UsageError("the reach check (grasp_min_height) needs depth in the input's channel 3 "
                         f"(RGB + depth), got {image.shape[0]} channels")
    return image[3]


def surface_heights(depth: Tensor) -> Tensor:
    """(H, W) depth (metres; 0 or non-finite: missing) -> height above the dominant plane (metres); NaN: missing."""
    heights = height_above_plane(depth) * HEIGHT_UNIT
    valid = torch.isfinite(depth) & (depth > 0)
    return torch.where(valid, heights, torch.full_like(heights, math.nan))


def reachable(grasps: Tensor, heights: Tensor, min_height: float) -> Tensor:
    """Bool (...,): grasps (..., 5) in the heights' pixels whose centre is at least ``min_height`` m high.

    Centres outside the image are clamped to its border; missing depth (NaN) counts as reachable.
    """
    h, w = heights.shape
    u = grasps[..., 0].round().long().clamp(0, w - 1)
    v = grasps[..., 1].round().long().clamp(0, h - 1)
    return ~(heights[v, u] < min_height)


def prefer_reachable(grasps: Tensor, scores: Tensor, ok: Tensor, k: int | None = None) -> tuple[Tensor, Tensor]:
    """Per object, unreachable grasps scored 0 and put after the reachable ones; then the first ``k``.

    grasps (N, C, 5), scores (N, C) best first, ok (N, C) bool. An object
    without a reachable grasp keeps its grasps and scores. Returns grasps
    (N, K, 5) and scores (N, K), K = min(k, C) (``k`` None: C), best first.
    """
    order, scores = reachable_order(scores, ok)
    if k is not None:
        order = order[:, :k]
    return torch.gather(grasps, 1, order[..., None].expand(-1, -1, 5)), torch.gather(scores, 1, order)


def reachable_order(scores: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
    """The order of :func:`prefer_reachable`: indices (N, C) into each object's grasps, and the scores
    (N, C) in the old order with the unreachable ones 0 (scores (N, C) best first, ok (N, C) bool)."""
    demote = ~ok & ok.any(dim=1, keepdim=True)
    scores = scores.masked_fill(demote, 0.0)
    return torch.sort(scores, dim=1, descending=True, stable=True).indices, scores


def reach_checked(output: dict[str, Tensor], image: Tensor, config: ModelConfig,
                  k: int | None = None) -> dict[str, Tensor]:
    """One image's eval output with its ``grasps`` / ``grasp_scores`` passed through :func:`prefer_reachable`.

    image: the model input (C, H, W) whose channel 3 is depth in metres, the
    output's grasps in the same pixels. Unchanged when the check is off.
    """
    if config.grasp_min_height is None:
        return output
    heights = surface_heights(depth_of(image))
    ok = reachable(output["grasps"], heights, float(config.grasp_min_height))
    grasps, scores = prefer_reachable(output["grasps"], output["grasp_scores"], ok, k)
    return {**output, "grasps": grasps, "grasp_scores": scores}


def reachable_mask(grasps: Tensor, image: Tensor, config: ModelConfig) -> Tensor | None:
    """(M,) bool: which of an image's candidate grasps (M, 5) are reachable; None with the check off."""
    if config.grasp_min_height is None:
        return None
    return reachable(grasps, surface_heights(depth_of(image)), float(config.grasp_min_height))


def keep_reachable(grasps: Tensor, scores: Tensor, ok: Tensor | None) -> tuple[Tensor, Tensor]:
    """Candidates (M, 5) and scores (M,) without the unreachable ones (``ok``, (M,) bool), or all of
    them when none is reachable or ``ok`` is None (the check off)."""
    if ok is None or not bool(ok.any()):
        return grasps, scores
    return grasps[ok], scores[ok]


def reachable_candidates(grasps: Tensor, scores: Tensor, image: Tensor,
                         config: ModelConfig) -> tuple[Tensor, Tensor]:
    """An image's candidate grasps (M, 5) and scores (M,) without the unreachable ones (all if none is reachable)."""
    if grasps.shape[0] == 0:
        return grasps, scores
    return keep_reachable(grasps, scores, reachable_mask(grasps, image, config))
