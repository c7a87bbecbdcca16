"""Fine-tuning: a new run that starts from the network weights of a checkpoint.

``roigd train --init C`` takes the network, its model settings and its classes
from ``C``; the optimiser, schedule and training settings are new (from the
preset and the options given). A ``faster-rcnn`` or ``fcgn`` run may start
from the detector or grasper of a ``cascade`` checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.model.config import ModelConfig
from roigd.train.checkpoint import Checkpoint, load_checkpoint
from roigd.train.combine import PARTS, part_state


def initial_state(checkpoint: Checkpoint, kind: str, path: str | Path) -> dict:
    """The state dict a ``kind`` network starts from: the checkpoint's own, or its cascade part."""
    if checkpoint.model_kind == kind:
        return dict(checkpoint.model)
    for part, (part_kind, _) in PARTS.items():
        if part_kind == kind and checkpoint.model_kind == "cascade":
            return part_state(checkpoint, part, Path(path))
    raise UsageError(f"{path} holds a {checkpoint.model_kind} network, not {kind}")


def init_spec_parts(path: Path, kind: str | None, model_changes: dict, train_data: GraspDataset,
                    agnostic: bool) -> tuple[str, ModelConfig, LabelMap]:
    """Model kind, config and label map of a run fine-tuned from checkpoint ``path``.

    kind: the network asked for (None: the checkpoint's). Raises UsageError
    when the network, the class-agnostic setting or the classes do not fit.
    """
    ckpt = load_checkpoint(path)
    kind = kind or ckpt.model_kind
    initial_state(ckpt, kind, path)
    label_map = LabelMap.from_dict(ckpt.label_map)
    if agnostic != label_map.agnostic:
        raise UsageError(f"{path} was trained with{'' if label_map.agnostic else 'out'} --agnostic-labels; "
                         "fine-tune it the same way")
    if not label_map.agnostic:
        unknown = sorted(set(LabelMap.from_dataset(train_data).names) - set(label_map.names))
        if unknown:
            raise UsageError(f"the data has classes that {path} does not know: {', '.join(unknown)}")
    return kind, ModelConfig.from_dict(ckpt.model_config).replace(**model_changes), label_map


def load_init(path: str | Path, kind: str, model: nn.Module, device: torch.device) -> None:
    """Load the starting weights of a fine-tuning run into ``model`` (a ``kind`` network)."""
    ckpt = load_checkpoint(path, map_location=device)
    try:
        model.load_state_dict(initial_state(ckpt, kind, path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise DataError(Path(path), f"its weights do not fit this network: {first}") from None
