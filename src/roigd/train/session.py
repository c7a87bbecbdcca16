"""From a request (what ``roigd train`` was asked) to a finished training call.

A new run starts from a preset and the changes asked for; a resumed run starts
from the settings stored in its folder, and the changes asked for must be
ones a resume allows (see :data:`roigd.train.run_dir.RESUMABLE_CHANGES`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from roigd.data.base import GraspDataset
from roigd.data.registry import open_datasets
from roigd.data.torch_dataset import LabelMap
from roigd.errors import UsageError
from roigd.model.factory import MODEL_KINDS
from roigd.train.distributed import init_distributed, shutdown
from roigd.train.finetune import init_spec_parts
from roigd.train.loop import TrainOptions, TrainResult, train
from roigd.train.presets import get_preset
from roigd.train.run_dir import RunPaths, RunSpec, read_spec

DEFAULT_TRAIN_SPLIT = {"vmrd": "trainval", "cornell": "iw-0-train", "jacquard": "iw-0-train"}
"""The training split used when none is named."""


@dataclass(frozen=True)
class TrainRequest:
    """What to train, where, and with which changes to the preset.

    data, fmt: the data set folder (or folders, joined) and their format.
    out: the run folder.
    model_kind: network (None: ``roigd`` for a new run, the stored one on resume,
        the checkpoint's with ``init``).
    preset: preset name (None: ``synth``); ignored on resume. With ``init``
        only its training settings are used.
    init: a checkpoint to fine-tune: the new run starts from its network
        weights, model settings and classes (a new optimiser and schedule).
    split / val_split: training and validation split names (None: the
        format's default training split / no validation).
    model_changes / train_changes: ModelConfig / TrainConfig fields to set.
    """

    data: Path | Sequence[Path]
    fmt: str
    out: Path
    model_kind: str | None = None
    preset: str | None = None
    resume: bool = False
    init: Path | None = None
    split: str | None = None
    val_split: str | None = None
    device: str = "cpu"
    model_changes: dict[str, Any] = field(default_factory=dict)
    train_changes: dict[str, Any] = field(default_factory=dict)
    stop_after: int | None = None
    progress: bool = True


def data_roots(request: TrainRequest) -> list[Path]:
    """The request's data folders as a list (one or more)."""
    return [Path(request.data)] if isinstance(request.data, (str, Path)) else [Path(p) for p in request.data]


def _root_entry(request: TrainRequest) -> str | list[str]:
    roots = [str(root) for root in data_roots(request)]
    return roots[0] if len(roots) == 1 else roots


def _new_spec(request: TrainRequest, train_data: GraspDataset, split: str) -> RunSpec:
    preset = get_preset(request.preset or "synth")
    train_config = preset.train.replace(**request.train_changes)
    if request.init is not None:
        kind, model_config, label_map = init_spec_parts(Path(request.init), request.model_kind,
                                                        request.model_changes, train_data,
                                                        train_config.agnostic_labels)
    else:
        kind = request.model_kind or "roigd"
        model_config = preset.model.replace(**request.model_changes)
        label_map = LabelMap.from_dataset(train_data, agnostic=train_config.agnostic_labels)
    if kind not in MODEL_KINDS:
        raise UsageError(f"unknown model {kind!r}; choose one of {', '.join(MODEL_KINDS)}")
    data = {"format": request.fmt, "root": _root_entry(request), "split": split, "val_split": request.val_split}
    init = str(request.init) if request.init is not None else None
    return RunSpec(kind, model_config, train_config, label_map, data, init=init)


def _resumed_spec(request: TrainRequest, stored: RunSpec, split: str) -> RunSpec:
    kind = request.model_kind or stored.model_kind
    data = {"format": request.fmt, "root": _root_entry(request), "split": split,
            "val_split": request.val_split if request.val_split is not None else stored.data.get("val_split")}
    return RunSpec(kind, stored.model_config.replace(**request.model_changes),
                   stored.train_config.replace(**request.train_changes), stored.label_map, data, init=stored.init)


def make_spec(request: TrainRequest, paths: RunPaths) -> tuple[RunSpec, str]:
    """The run's spec and training split name (see the module docstring)."""
    stored = read_spec(paths) if request.resume and paths.spec.is_file() else None
    default_split = stored.data.get("split") if stored else DEFAULT_TRAIN_SPLIT.get(request.fmt)
    split = request.split or default_split
    if stored is not None:
        return _resumed_spec(request, stored, split), split
    train_data = open_datasets(data_roots(request), request.fmt, split=split)
    return _new_spec(request, train_data, split), split


def run_training(request: TrainRequest) -> TrainResult:
    """Open the data, build the spec, join the process group if any, and train."""
    ctx = init_distributed(request.device)
    try:
        spec, split = make_spec(request, RunPaths(Path(request.out)))
        train_data = open_datasets(data_roots(request), request.fmt, split=split)
        val_split = spec.data.get("val_split")
        val_data = open_datasets(data_roots(request), request.fmt, split=val_split) if val_split else None
        for data in (train_data, val_data):
            if data is not None:
                data.check_annotations()  # a bad file fails now, not hours into the run
        options = TrainOptions(device=request.device, resume=request.resume, stop_after=request.stop_after,
                               progress=request.progress)
        return train(spec, train_data, val_data, request.out, options, ctx)
    finally:
        shutdown(ctx)
