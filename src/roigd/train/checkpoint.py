"""Checkpoints: plain dicts of tensors and JSON-like values, safe to load.

A checkpoint file is ``torch.save`` of one dict (written atomically)::

    {"format": "roigd-checkpoint", "version": 1,
     "model_kind": "roigd", "model_config": {...}, "label_map": {...},
     "train_config": {...} or None, "step": 1200,
     "model": state_dict, "optimizer": state_dict or None,
     "scheduler": state_dict or None, "rng": {"torch": ByteTensor} or None,
     "metrics": {"best_metric": ..., "best_step": ...},
     "average": {"count": n, "mean": {name: tensor}} or None}

``average`` is the running mean of ``roigd train --average-from`` (to resume
it); files written before it existed lack the key and read as None.

It holds no pickled classes, so it loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, RoigdError, UsageError
from roigd.fileio import NOT_A_TORCH_FILE, PICKLED_OBJECTS, atomic_open, torch_load_problem
from roigd.model.config import ModelConfig
from roigd.model.factory import MODEL_KINDS, build_model

CHECKPOINT_FORMAT = "roigd-checkpoint"
CHECKPOINT_VERSION = 1
_REQUIRED = ("model_kind", "model_config", "label_map", "step", "model")


@dataclass(frozen=True)
class Checkpoint:
    """Everything a checkpoint file holds.

    model_kind: one of ``roigd.model.factory.MODEL_KINDS``.
    model_config, train_config: ``to_dict()`` of ModelConfig / TrainConfig.
    label_map: ``LabelMap.to_dict()``.
    step: optimiser steps done.
    model: the model's state dict; optimizer, scheduler: theirs (or None).
    rng: random-generator states (or None).
    metrics: plain values such as the best validation metric so far.
    average: the state of the run's weight average (``--average-from``), or None.
    """

    model_kind: str
    model_config: dict
    label_map: dict
    step: int
    model: dict
    train_config: dict | None = None
    optimizer: dict | None = None
    scheduler: dict | None = None
    rng: dict | None = None
    metrics: dict = field(default_factory=dict)
    average: dict | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model_kind": self.model_kind,
                "model_config": self.model_config, "label_map": self.label_map,
                "train_config": self.train_config, "step": int(self.step), "model": self.model,
                "optimizer": self.optimizer, "scheduler": self.scheduler, "rng": self.rng,
                "metrics": dict(self.metrics), "average": self.average}


def save_checkpoint(path: str | Path, checkpoint: Checkpoint) -> None:
    """Write ``checkpoint`` to ``path`` atomically (the old file survives a crash)."""
    with atomic_open(path, "wb") as handle:
        torch.save(checkpoint.to_dict(), handle)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint with ``torch.load(weights_only=True)``.

    Raises DataError for a missing, truncated, corrupt or foreign file.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "no such checkpoint file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile) as exc:
        problem = torch_load_problem(exc)
        if problem == PICKLED_OBJECTS:
            raise DataError(path, f"{problem} (a checkpoint holds only tensors and plain values; write it with "
                                  "roigd train or roigd export)") from None
        if problem == NOT_A_TORCH_FILE:
            raise DataError(path, f"not a readable checkpoint ({problem})") from None
        raise DataError(path, f"not a readable checkpoint (truncated or corrupt?): {problem}") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise DataError(path, "not a roigd checkpoint (no 'format': 'roigd-checkpoint' entry)")
    if data.get("version") != CHECKPOINT_VERSION:
        raise DataError(path, f"checkpoint version {data.get('version')!r}; this roigd reads {CHECKPOINT_VERSION}")
    missing = [key for key in _REQUIRED if key not in data]
    if missing:
        raise DataError(path, f"checkpoint lacks {', '.join(missing)}")
    if data["model_kind"] not in MODEL_KINDS:
        raise DataError(path, f"unknown model kind {data['model_kind']!r} in checkpoint")
    return Checkpoint(model_kind=data["model_kind"], model_config=data["model_config"],
                      label_map=data["label_map"], step=int(data["step"]), model=data["model"],
                      train_config=data.get("train_config"), optimizer=data.get("optimizer"),
                      scheduler=data.get("scheduler"), rng=data.get("rng"), metrics=data.get("metrics") or {},
                      average=data.get("average"))


def export_checkpoint(source: str | Path, target: str | Path) -> Checkpoint:
    """Write ``source`` without optimiser, scheduler, RNG and weight-average states to ``target`` (for shipping).

    The result loads with :func:`load_model` like the original and gives the
    same outputs; it cannot be resumed from. Returns what was written.
    """
    full = load_checkpoint(source)
    slim = replace(full, optimizer=None, scheduler=None, rng=None, average=None)
    save_checkpoint(target, slim)
    return slim


@dataclass
class LoadedModel:
    """A network rebuilt from a checkpoint, with what it needs to be used.

    model: the network (eval mode, on the requested device).
    kind, config, label_map: how it was built and what its labels mean.
    step: training steps behind it.
    source: the checkpoint file it was loaded from (None: not from a file).
    """

    model: nn.Module
    kind: str
    config: ModelConfig
    label_map: LabelMap
    step: int
    source: str | None = None


def model_from_checkpoint(checkpoint: Checkpoint, source: str | Path | None = None,
                          device: str | torch.device = "cpu", changes: dict | None = None) -> LoadedModel:
    """Build the network a checkpoint describes and load its weights.

    The network is built without downloading or reading backbone weights
    (``weights=None``, the same normalisation layers): the state dict holds
    every weight. ``changes``: model settings of inference to change (e.g.
    ``{"grasp_min_height": 0.006}``; validated, UsageError if bad). DataError
    if the weights do not fit.
    """
    try:
        config = ModelConfig.from_dict(checkpoint.model_config)
        label_map = LabelMap.from_dict(checkpoint.label_map)
    except (RoigdError, KeyError, TypeError, ValueError) as exc:
        raise DataError(source, f"bad config in checkpoint: {exc}") from None
    if changes:
        config = config.replace(**changes)
    if checkpoint.model_kind != "roigd":
        for asked, option in ((config.grasp_test_rois > 1, "ROI votes (--test-rois) are"),
                              (config.grasp_test_roi != "proposal", "the refined box (--grasp-roi box) is")):
            if asked:
                raise UsageError(f"{source}: {option} for ROI-GD's grasp head; this is a "
                                 f"{checkpoint.model_kind} model")
    offline = config.replace(weights=None, norm_layer=config.resolved_norm_layer)
    model = build_model(checkpoint.model_kind, label_map.num_classes, offline)
    try:
        model.load_state_dict(checkpoint.model)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise DataError(source, f"weights do not fit a {checkpoint.model_kind} network: {first}") from None
    model.to(device).eval()
    return LoadedModel(model=model, kind=checkpoint.model_kind, config=config, label_map=label_map,
                       step=checkpoint.step, source=None if source is None else str(source))


def grasp_head_count(checkpoint: Checkpoint) -> int:
    """How many grasp heads a checkpoint's network holds (``ModelConfig.grasp_heads``; 1 in older files)."""
    return int(checkpoint.model_config.get("grasp_heads", 1))


def refuse_ensemble(checkpoint: Checkpoint, path: str | Path, use: str) -> None:
    """DataError naming ``path`` when ``checkpoint`` holds an ensemble of grasp heads, which ``use`` cannot take."""
    count = grasp_head_count(checkpoint)
    if count > 1:
        raise DataError(path, f"holds an ensemble of {count} grasp heads (roigd ensemble), which {use} cannot "
                              "take; use one of its members")


def load_model(path: str | Path, device: str | torch.device = "cpu", changes: dict | None = None) -> LoadedModel:
    """:func:`load_checkpoint` then :func:`model_from_checkpoint` (``changes``: see there)."""
    return model_from_checkpoint(load_checkpoint(path), source=path, device=device, changes=changes)
