"""Run a trained network on a data set, write its predictions, score them.

``roigd eval`` is :func:`evaluate`; the training loop's validation uses
:func:`predict` and :func:`score` on its validation split. The scores are
exactly what ``roigd score`` computes from the written predictions file.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

import roigd
from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import GraspTorchDataset, LabelMap, collate
from roigd.errors import UsageError
from roigd.evaluation.predictions import Detection, ImagePredictions, write_predictions
from roigd.evaluation.scoring import ScoreResult, score
from roigd.model.config import ModelConfig
from roigd.model.inference_options import InferenceOptions
from roigd.robot.finger_room import FingerRoom, RoomCheck, asked_finger_room
from roigd.train.checkpoint import LoadedModel, load_model

DEFAULT_CHECKPOINT = Path(roigd.__file__).resolve().parent / "weights" / "default.pt"
"""Where the shipped default model lives (used when no checkpoint is given)."""


def resolve_checkpoint(path: str | Path | None) -> Path:
    """The checkpoint to use: ``path`` if given, else the shipped default model.

    Raises UsageError when no path is given and no default model is installed.
    """
    if path is not None:
        return Path(path)
    if DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_CHECKPOINT
    raise UsageError(f"no --checkpoint given and no default model is installed (looked for {DEFAULT_CHECKPOINT})")


def _detection(box: np.ndarray, label: int, score_value: float, grasps: np.ndarray,
               grasp_scores: np.ndarray, label_map: LabelMap) -> Detection:
    """One Detection; class-agnostic ones (label 0 or an agnostic map) carry no label or box."""
    order = np.argsort(-grasp_scores, kind="stable")
    agnostic = label_map.agnostic or label == 0
    return Detection(label=None if agnostic else label_map.name(label), score=score_value,
                     box=None if agnostic else box, grasps=grasps[order], grasp_scores=grasp_scores[order])


def to_image_predictions(output: dict[str, torch.Tensor], image_id: str, label_map: LabelMap) -> ImagePredictions:
    """Convert one eval-mode model output into ImagePredictions, detections by score (best first).

    ``output``: ``boxes`` (N, 4), ``labels`` (N,), ``scores`` (N,), ``grasps``
    (N, K, 5) and ``grasp_scores`` (N, K), in original-image pixels.
    """
    scores = output["scores"].detach().cpu().double().numpy().reshape(-1)
    if scores.size == 0:
        return ImagePredictions(image_id=image_id, detections=[])
    boxes = output["boxes"].detach().cpu().double().numpy().reshape(-1, 4)
    labels = output["labels"].detach().cpu().numpy().reshape(-1)
    grasps = output["grasps"].detach().cpu().double().numpy().reshape(len(scores), -1, 5)
    grasp_scores = output["grasp_scores"].detach().cpu().double().numpy().reshape(len(scores), -1)
    order = np.argsort(-scores, kind="stable")
    detections = [_detection(boxes[i], int(labels[i]), float(scores[i]), grasps[i], grasp_scores[i], label_map)
                  for i in order]
    return ImagePredictions(image_id=image_id, detections=detections)


@torch.no_grad()
def predict(model: nn.Module, dataset: GraspTorchDataset, batch_size: int = 1,
            device: str | torch.device = "cpu", progress: bool = True, workers: int = 0,
            room: RoomCheck | None = None) -> list[ImagePredictions]:
    """Predictions of ``model`` (set to eval mode) on every image of ``dataset``, in order.

    room: the finger-room check on the grasps (:mod:`roigd.robot.finger_room`); None: off.
    """
    was_training = model.training
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate, num_workers=workers)
    out: list[ImagePredictions] = []
    bar = tqdm(total=len(dataset), desc="predicting", unit="img", file=sys.stderr, disable=not progress,
               leave=False)
    for images, _ in loader:
        images = [image.to(device) for image in images]
        ids = [dataset.image_id(len(out) + k) for k in range(len(images))]
        outputs = model(images) if room is None else room.outputs(model, images, ids)
        out.extend(to_image_predictions(output, image_id, dataset.label_map) for output, image_id in zip(outputs, ids))
        bar.update(len(images))
    bar.close()
    model.train(was_training)
    return out


@dataclass(frozen=True)
class EvalResult:
    """Predictions of a model on a split and their scores.

    checks: the grasp checks the predictions went through, metres (None: off):
    ``min_grasp_height`` (the reach check, the model's setting), ``max_blockage``
    and ``opening_margin`` (the finger-room check); and ``test_flips`` and
    ``box_test_flips``, the grasp head's and the object head's test-time flips
    (lists, empty: off); ``test_rois``, ROI-GD's ROIs per detection (1: off);
    ``grasp_roi``, the ROI its grasp head saw (``proposal``, the paper, or ``box``).
    """

    predictions: list[ImagePredictions]
    score: ScoreResult
    model_kind: str
    step: int
    checks: dict[str, float | list[str] | None]


@dataclass(frozen=True)
class EvalRequest:
    """What ``roigd eval`` was asked for.

    checkpoint: a checkpoint file, or None for the shipped default model.
    split: the split to run on (None: the whole data set).
    predictions_path: where to write the predictions file (None: nowhere).
    batch_size: images per forward pass. device: ``cpu`` or ``cuda``.
    rank: how mAP with grasp ranks the detections
        (:data:`roigd.evaluation.metrics.RANKINGS`).
    max_blockage, opening_margin: metres, the finger-room check on the grasps
        (:mod:`roigd.robot.finger_room`; needs the scenes' depth and cameras);
        ``max_blockage`` None: off (``opening_margin`` None: the robot's default).
    inference: the reach check and the other settings of inference to run
        the model with instead of its checkpoint's (test-time flips, ROI
        votes, the grasp head's ROI; :mod:`roigd.model.inference_options`);
        each None there: the checkpoint's setting.
    """

    checkpoint: str | Path | None = None
    split: str | None = None
    predictions_path: str | Path | None = None
    batch_size: int = 1
    device: str = "cpu"
    progress: bool = True
    rank: str = "object"
    max_blockage: float | None = None
    opening_margin: float | None = None
    inference: InferenceOptions = InferenceOptions()

    def finger_room(self) -> FingerRoom | None:
        """The finger-room check asked for, or None (UsageError for a margin without the check)."""
        return asked_finger_room(self.max_blockage, self.opening_margin)


def class_agnostic(predictions: list[ImagePredictions]) -> list[ImagePredictions]:
    """The same predictions without labels and boxes (scores, order and grasps kept)."""
    return [ImagePredictions(image_id=p.image_id, detections=[
        Detection(label=None, score=d.score, box=None, grasps=d.grasps, grasp_scores=d.grasp_scores)
        for d in p.detections]) for p in predictions]


def evaluate_loaded(loaded: LoadedModel, dataset: GraspDataset, split_ids: Sequence[str] | None,
                    request: EvalRequest) -> EvalResult:
    """Run ``loaded`` on ``split_ids`` of ``dataset``, write and score the predictions.

    On a single-object data set (``dataset.single_object``: Cornell,
    Jacquard) a multi-class model's labels and boxes are dropped, so the
    result is the paper's single-object measure: the best grasp of the
    highest-scoring ROI, judged by the rectangle metric. Every annotation
    is read before the model runs (a bad file fails at once).
    """
    part = dataset if split_ids is None else dataset.subset(split_ids)
    part.check_annotations()
    room = request.finger_room()
    check = None if room is None else RoomCheck(room, part)
    torch_set = GraspTorchDataset(part, loaded.label_map, loaded.config.input_mode, with_targets=False,
                                  keep_depth=loaded.config.needs_depth)
    predictions = predict(loaded.model, torch_set, batch_size=request.batch_size, device=request.device,
                          progress=request.progress, room=check)
    if dataset.single_object:
        predictions = class_agnostic(predictions)
    checks = grasp_checks(loaded.config, room)
    if request.predictions_path is not None:
        write_predictions(request.predictions_path, predictions, made_by("roigd eval", loaded, checks))
    by_id = {p.image_id: p for p in predictions}
    result = score(dataset, by_id, split_ids, source=request.predictions_path, rank=request.rank)
    return EvalResult(predictions=predictions, score=result, model_kind=loaded.kind, step=loaded.step, checks=checks)


def grasp_checks(config: ModelConfig, room: FingerRoom | None) -> dict[str, float | list[str] | None]:
    """The inference settings a model's grasps went through (:attr:`EvalResult.checks`)."""
    in_use = InferenceOptions.in_use(config).to_dict()
    return {"min_grasp_height": in_use.pop("min_grasp_height"),
            "max_blockage": None if room is None else room.max_blockage,
            "opening_margin": None if room is None else room.opening_margin, **in_use}


def made_by(command: str, loaded: LoadedModel, checks: dict[str, float | list[str] | None]) -> dict[str, Any]:
    """The ``made_by`` record of a predictions file (:mod:`roigd.evaluation.predictions`)."""
    return {"command": command, "model": loaded.kind, "step": loaded.step, "checkpoint": loaded.source,
            "checks": checks, "roigd": roigd.__version__}


def evaluate(dataset: GraspDataset, request: EvalRequest) -> EvalResult:
    """Load the requested checkpoint and evaluate it on ``request.split`` of ``dataset``."""
    if request.batch_size < 1:
        raise UsageError(f"batch size must be >= 1, got {request.batch_size}")
    loaded = load_model(resolve_checkpoint(request.checkpoint), device=request.device,
                        changes=request.inference.changes())
    split_ids = dataset.split_ids(request.split) if request.split else None
    return evaluate_loaded(loaded, dataset, split_ids, request)
