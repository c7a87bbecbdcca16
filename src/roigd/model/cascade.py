"""The paper's baseline: Faster R-CNN for objects, FCGN for grasps, grasps assigned by distance.

Two networks, two backbone passes. Each detected object takes, among FCGN's
grasps with graspable score > ``cascade_grasp_thresh`` (0.25), the one whose
centre is closest to the object's box centre (``docs/method.md``, Baseline;
``cascade_grasp_rule="closest"``): ``grasps`` (N, 1, 5) that grasp and
``grasp_scores`` (N, 1) its FCGN score. With ``"best-of-closest"`` (not in
the paper) ``grasps`` (N, K, 5) are the K = min(``grasp_top_k``, M) closest
such grasps, best-scored first, so the top grasp is the best-scored of the
nearby ones. With no grasp above the threshold K is 0. With the reach check
(``grasp_min_height``, :mod:`roigd.model.reach`) the candidates are FCGN's
reachable grasps above the threshold; a ``candidate_check`` given to the
forward call (e.g. :mod:`roigd.robot.finger_room`'s check) narrows them further
to those that pass it (all of them in an image where none does), asked only
about the candidates the assignment needs (:func:`closest_passing`).

Shape shorthand: N objects, M candidate grasps of an image, K grasps kept.

Training trains both parts on the same batch: the losses are the detector's
prefixed ``det_`` and FCGN's prefixed ``fcgn_``; their sum is the total.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
from torch import Tensor, nn

from roigd.model.config import ModelConfig
from roigd.model.faster_rcnn import FasterRCNNDetector
from roigd.model.fcgn import FCGN
from roigd.model.reach import reachable_candidates

CandidateCheck = Callable[[int, Tensor], Tensor]
"""(image number in the batch, candidates (m, 5)) -> (m,) bool: which of them may be assigned."""


class Cascade(nn.Module):
    """Faster R-CNN (``detector``) + FCGN (``grasper``) for ``num_classes`` foreground classes."""

    kind = "cascade"

    def __init__(self, num_classes: int, config: ModelConfig, load_weights: bool = True) -> None:
        super().__init__()
        self.num_classes = num_classes
        self.config = config
        self.detector = FasterRCNNDetector(num_classes, config, load_weights)
        self.grasper = FCGN(num_classes, config, load_weights)

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None,
                candidate_check: CandidateCheck | None = None):
        """Prefixed losses of both parts (training) or detections with assigned grasps (eval).

        candidate_check (eval only): which of an image's candidates (after the reach check) may be
        assigned (module docstring).
        """
        if self.training:
            det = self.detector(images, targets)
            fcgn = self.grasper(images, targets)
            return {**{f"det_{k}": v for k, v in det.items()}, **{f"fcgn_{k}": v for k, v in fcgn.items()}}
        detections = self.detector(images)
        candidates = self.grasper.all_grasps(images, score_thresh=self.config.cascade_grasp_thresh)
        out = []
        for i, (det, found, image) in enumerate(zip(detections, candidates, images)):
            grasps, scores = reachable_candidates(found.grasps, found.scores, image, self.config)
            passes = None if candidate_check is None else partial(candidate_check, i)
            out.append(attach_closest_grasps(det, grasps, scores, self.config, passes))
        return out


def attach_closest_grasps(detections: dict[str, Tensor], grasps: Tensor, scores: Tensor, config: ModelConfig,
                          passes: Callable[[Tensor], Tensor] | None = None) -> dict[str, Tensor]:
    """One image's detector output with ``grasps`` / ``grasp_scores`` from the candidates (M, 5), (M,).

    The cascade's eval output for that image under ``config.cascade_grasp_rule``
    (see the module docstring; :func:`assign_closest_grasps`), from the
    candidates that pass ``passes`` when given (:func:`closest_passing`).
    """
    best_of_closest = config.cascade_grasp_rule == "best-of-closest"
    top_k = config.grasp_top_k if best_of_closest else 1
    boxes = detections["boxes"]
    closest, closest_scores = (assign_closest_grasps(boxes, grasps, scores, top_k) if passes is None
                               else closest_passing(boxes, grasps, scores, top_k, passes))
    if best_of_closest:
        order = torch.sort(closest_scores, dim=1, descending=True, stable=True).indices
        closest = torch.gather(closest, 1, order[..., None].expand(-1, -1, 5))
        closest_scores = torch.gather(closest_scores, 1, order)
    return {**detections, "grasps": closest, "grasp_scores": closest_scores}


def assign_closest_grasps(boxes: Tensor, grasps: Tensor, scores: Tensor, top_k: int) -> tuple[Tensor, Tensor]:
    """For boxes (N, 4) the ``top_k`` grasps of (M, 5) whose centres are closest to each box centre.

    Returns grasps (N, K, 5) and their scores (N, K), closest first, with
    K = min(top_k, M); ties go to the earlier (higher-scored) candidate.
    """
    k = min(int(top_k), grasps.shape[0])
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    distance = torch.cdist(centres, grasps[:, :2].to(centres.dtype)) if k else centres.new_zeros((boxes.shape[0], 0))
    order = torch.sort(distance, dim=1, stable=True).indices[:, :k]
    return grasps[order], scores[order]


def closest_passing(boxes: Tensor, grasps: Tensor, scores: Tensor, top_k: int,
                    passes: Callable[[Tensor], Tensor]) -> tuple[Tensor, Tensor]:
    """:func:`assign_closest_grasps` among the candidates (M, 5) that pass ``passes`` (all when none does).

    ``passes`` maps candidates (m, 5) to (m,) bool and is asked only what the
    assignment needs: each box walks its candidates closest first until
    ``top_k`` of them pass, each candidate asked at most once (an image where
    none passes asks about all). The result is that of filtering all M first
    (with no box, nothing is asked and the grasps are (0, min(top_k, M), 5)).
    """
    n, m = boxes.shape[0], grasps.shape[0]
    if n == 0 or m == 0:
        return assign_closest_grasps(boxes, grasps, scores, top_k)
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    order = torch.sort(torch.cdist(centres, grasps[:, :2].to(centres.dtype)), dim=1, stable=True).indices
    known = torch.zeros(m, dtype=torch.bool, device=grasps.device)
    ok = torch.zeros(m, dtype=torch.bool, device=grasps.device)
    found = torch.zeros(n, dtype=torch.long, device=grasps.device)
    for rank in range(m):
        walking = found < top_k
        if not bool(walking.any()):
            break
        nearest = order[walking, rank]
        ask = torch.unique(nearest[~known[nearest]])
        if ask.numel():
            ok[ask] = passes(grasps[ask]).to(device=grasps.device, dtype=torch.bool)
            known[ask] = True
        found[walking] += ok[nearest].long()
    if not bool(ok.any()):
        return assign_closest_grasps(boxes, grasps, scores, top_k)
    return assign_closest_grasps(boxes, grasps[ok], scores[ok], top_k)
