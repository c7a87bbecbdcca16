"""``roigd calibrate`` for the cascade: choose its FCGN score threshold on held-out images.

The cascade gives each detected object the closest FCGN grasp with a
graspable score above ``cascade_grasp_thresh`` (the paper: 0.25). FCGN's
softmax scores, trained against 3:1 mined negatives, sit in a narrow band, so
the right threshold depends on the trained network: a little above the band
no grasp survives and objects take far-away grasps of their neighbours. This
runs the detector and FCGN once on held-out images, replays the cascade's
rule for every threshold of a grid (exactly what the cascade would output
with that threshold, the reach check included when the checkpoint sets
``grasp_min_height``: a candidate's reachability does not depend on the
threshold), scores each with mAP with grasp, and writes the
checkpoint with the best threshold (ties: the one closest to the paper's).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import GraspTorchDataset, collate
from roigd.errors import UsageError
from roigd.evaluation.predictions import ImagePredictions
from roigd.evaluation.scoring import score
from roigd.model.cascade import attach_closest_grasps
from roigd.model.config import ModelConfig
from roigd.model.inference_options import InferenceOptions
from roigd.model.reach import keep_reachable, reachable_mask
from roigd.train.checkpoint import (
    Checkpoint,
    LoadedModel,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from roigd.train.evaluate import to_image_predictions

DEFAULT_GRID = tuple(round(0.05 + 0.01 * i, 2) for i in range(46))
"""Thresholds tried by default: 0.05, 0.06, ..., 0.50."""
PAPER_THRESHOLD = 0.25


@dataclass(frozen=True)
class ThresholdRow:
    """Held-out scores of the cascade at one threshold (fractions in [0, 1])."""

    threshold: float
    map_grasp: float
    found_grasp_accuracy: float


@dataclass(frozen=True)
class ThresholdChoice:
    """threshold: the chosen one; before: the checkpoint's own; rows: every threshold tried;
    rule: the grasp rule it was chosen for (``ModelConfig.cascade_grasp_rule``);
    min_grasp_height: the reach check it was chosen with (metres; None: off);
    test_flips: FCGN's test-time flips it was chosen with (empty: off)."""

    threshold: float
    before: float
    rows: list[ThresholdRow]
    rule: str
    min_grasp_height: float | None = None
    test_flips: tuple[str, ...] = ()


@dataclass
class _ImageOutputs:
    """One image's detector output and FCGN candidates (scores above the grid's lowest, best first);
    ``reachable``: (M,) bool per candidate, None without the reach check."""

    detections: dict[str, torch.Tensor]
    grasps: torch.Tensor
    scores: torch.Tensor
    reachable: torch.Tensor | None = None


@torch.no_grad()
def _run_once(loaded: LoadedModel, dataset: GraspTorchDataset, lowest: float, progress: bool) -> list[_ImageOutputs]:
    model = loaded.model.eval()
    loader = DataLoader(dataset, batch_size=1, shuffle=False, collate_fn=collate)
    out = []
    for images, _ in tqdm(loader, desc="detecting", unit="img", file=sys.stderr, disable=not progress, leave=False):
        detections = model.detector(images)[0]
        found = model.grasper.all_grasps(images, score_thresh=lowest)[0]
        out.append(_ImageOutputs(detections=detections, grasps=found.grasps, scores=found.scores,
                                 reachable=reachable_mask(found.grasps, images[0], model.config)))
    return out


def replay_cascade(outputs: _ImageOutputs, threshold: float, config: ModelConfig) -> dict[str, torch.Tensor]:
    """The cascade's eval output for one image at ``threshold`` (its forward's rule, ``config``'s)."""
    keep = outputs.scores > threshold
    ok = None if outputs.reachable is None else outputs.reachable[keep]
    grasps, scores = keep_reachable(outputs.grasps[keep], outputs.scores[keep], ok)
    return attach_closest_grasps(outputs.detections, grasps, scores, config)


def choose_cascade_threshold(source: str | Path, dataset: GraspDataset, split_ids: Sequence[str] | None,
                             target: str | Path, grid: Sequence[float] = DEFAULT_GRID,
                             progress: bool = True, checkpoint: Checkpoint | None = None,
                             rule: str | None = None,
                             options: InferenceOptions = InferenceOptions()) -> ThresholdChoice:
    """Pick the cascade checkpoint ``source``'s grasp threshold on ``split_ids``, write ``target``.

    ``target`` is ``source`` with ``cascade_grasp_thresh`` set (and
    ``cascade_grasp_rule`` when ``rule`` is given: the threshold is chosen for
    that rule; None keeps the checkpoint's; likewise the settings of inference
    that ``options`` sets, e.g. ``min_grasp_height``: the threshold is chosen
    with that reach check, or ``test_flips``: FCGN's scores are then averages
    over those views, :mod:`roigd.model.test_flips`);
    weights and everything else unchanged. ``checkpoint``: ``source`` already
    loaded (read from ``source`` when None). UsageError for a model other than the cascade, a data set
    without objects, an unknown rule, or an empty or out-of-range grid. With
    the reach check set (``grasp_min_height``) the data set needs depth images.
    """
    checkpoint = load_checkpoint(source) if checkpoint is None else checkpoint
    if checkpoint.model_kind != "cascade":
        raise UsageError(f"{source}: choosing a grasp threshold is for the cascade; this is a "
                         f"{checkpoint.model_kind} model")
    if dataset.single_object:
        raise UsageError(f"{dataset.root}: the threshold is chosen by mAP with grasp, which needs objects "
                         "(a multi-object data set)")
    grid = sorted({float(t) for t in grid})
    if not grid or grid[0] < 0.0 or grid[-1] >= 1.0:
        raise UsageError(f"thresholds must lie in [0, 1), got {grid}")
    loaded = model_from_checkpoint(checkpoint, source=source, changes=options.changes())
    config = loaded.config if rule is None else loaded.config.replace(cascade_grasp_rule=rule)
    part = dataset if split_ids is None else dataset.subset(split_ids)
    torch_set = GraspTorchDataset(part, loaded.label_map, loaded.config.input_mode, with_targets=False,
                                  keep_depth=loaded.config.needs_depth)
    outputs = _run_once(loaded, torch_set, grid[0], progress)
    ids = [torch_set.image_id(i) for i in range(len(torch_set))]
    rows = []
    for threshold in tqdm(grid, desc="thresholds", file=sys.stderr, disable=not progress, leave=False):
        predictions: dict[str, ImagePredictions] = {
            image_id: to_image_predictions(replay_cascade(out, threshold, config), image_id,
                                           loaded.label_map)
            for image_id, out in zip(ids, outputs)}
        result = score(dataset, predictions, ids)
        rows.append(ThresholdRow(threshold=threshold, map_grasp=float(result.map_grasp),
                                 found_grasp_accuracy=float(result.found_grasp_accuracy)))
    best = max(rows, key=lambda r: (r.map_grasp, -abs(r.threshold - PAPER_THRESHOLD)))
    save_checkpoint(target, replace(checkpoint,
                                    model_config=config.replace(cascade_grasp_thresh=best.threshold).to_dict()))
    return ThresholdChoice(threshold=best.threshold, before=config.cascade_grasp_thresh, rows=rows,
                           rule=config.cascade_grasp_rule, min_grasp_height=config.grasp_min_height,
                           test_flips=config.grasp_test_flips)
