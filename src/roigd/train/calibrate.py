"""``roigd calibrate``: fit ROI-GD's grasp-score calibration on held-out images, write a new checkpoint.

See :mod:`roigd.evaluation.calibration` for what is fitted and why.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from roigd.data.base import GraspDataset
from roigd.errors import UsageError
from roigd.evaluation.calibration import ReliabilityRow, apply_platt, fit_platt, grasp_outcomes, reliability
from roigd.model.config import ModelConfig
from roigd.model.inference_options import InferenceOptions
from roigd.train.checkpoint import Checkpoint, load_checkpoint, model_from_checkpoint, save_checkpoint
from roigd.train.evaluate import EvalRequest, evaluate_loaded


@dataclass(frozen=True)
class CalibrationResult:
    """calibration: (a, b); grasps, objects: how many were judged; before / after: reliability
    tables; best_above_half_before / _after: share of found objects whose best grasp scores > 0.5;
    best_right: share whose best grasp is right; test_flips, grasp_roi: the grasp head's
    test-time flips and ROI the fit ran with (written into the checkpoint)."""

    calibration: tuple[float, float]
    grasps: int
    objects: int
    before: list[ReliabilityRow]
    after: list[ReliabilityRow]
    best_above_half_before: float
    best_above_half_after: float
    best_right: float
    test_flips: tuple[str, ...] = ()
    grasp_roi: str = "proposal"


def calibrate_checkpoint(source: str | Path, dataset: GraspDataset, split_ids: Sequence[str] | None,
                         target: str | Path, progress: bool = True,
                         checkpoint: Checkpoint | None = None,
                         options: InferenceOptions = InferenceOptions()) -> CalibrationResult:
    """Run the ROI-GD checkpoint ``source`` uncalibrated on ``split_ids``, fit, write ``target``.

    ``checkpoint``: ``source`` already loaded (read from ``source`` when None).
    ``options``: fit the scores the grasp head gives with these settings of
    inference and write them into ``target`` (those left None: the
    checkpoint's). With test-time flips (``test_flips``,
    :mod:`roigd.model.test_flips`) its logits are averages over the views,
    with ``grasp_roi="box"`` they come from another ROI: both move the scores.

    ``target`` is ``source`` with ``grasp_score_calibration`` set (weights,
    training state and everything else unchanged). UsageError for a model
    other than ROI-GD, or when the images give too few judged grasps.
    """
    checkpoint = load_checkpoint(source) if checkpoint is None else checkpoint
    if checkpoint.model_kind != "roigd":
        raise UsageError(f"{source}: calibrate fits ROI-GD's grasp scores or the cascade's grasp threshold; "
                         f"this is a {checkpoint.model_kind} model")
    raw = ModelConfig.from_dict(checkpoint.model_config).replace(grasp_score_calibration=None)
    raw = options.applied_to(raw)
    loaded = model_from_checkpoint(replace(checkpoint, model_config=raw.to_dict()), source=source)
    result = evaluate_loaded(loaded, dataset, split_ids, EvalRequest(progress=progress))
    ids = list(dataset.ids if split_ids is None else split_ids)
    outcomes = grasp_outcomes(dataset, {p.image_id: p for p in result.predictions}, ids)
    calibration = fit_platt(outcomes.scores, outcomes.right)
    calibrated = apply_platt(outcomes.scores, calibration)
    calibrated_config = raw.replace(grasp_score_calibration=calibration).to_dict()
    save_checkpoint(target, replace(checkpoint, model_config=calibrated_config))
    best = outcomes.best
    return CalibrationResult(calibration=calibration, grasps=int(outcomes.scores.size), objects=outcomes.objects,
                             before=reliability(outcomes.scores, outcomes.right),
                             after=reliability(calibrated, outcomes.right),
                             best_above_half_before=float(np.mean(outcomes.scores[best] > 0.5)),
                             best_above_half_after=float(np.mean(calibrated[best] > 0.5)),
                             best_right=float(np.mean(outcomes.right[best])), test_flips=raw.grasp_test_flips,
                             grasp_roi=raw.grasp_test_roi)
