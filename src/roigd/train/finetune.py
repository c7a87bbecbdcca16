"""Fine-tuning: a new run that starts from the network weights of a checkpoint.

``roigd train --init C`` takes the network, its model settings and its classes
from ``C``; the optimiser, schedule and training settings are new (from the
preset and the options given). A ``faster-rcnn`` or ``fcgn`` run may start
from the detector or grasper of a ``cascade`` checkpoint. An RGB checkpoint may
start an RGB-D run (``--input-mode rgbd``): the widened first convolution gets
a depth filter that is the mean of its RGB filters, the rule used when ImageNet
weights are widened (:mod:`roigd.model.backbone`). A depth filter of zeros, which
would keep the RGB network's outputs at the first step, stayed near zero over a
600-step fine-tune (mean absolute weight 0.008 against 0.45 for the RGB ones):
the network did not learn to use depth. A run whose grasp head has another
width than the checkpoint's (``--grasp-head-channels``) keeps the new head's
own initial weights and takes every other layer from the checkpoint: with
``--train-only grasp-head`` that trains a narrower (cheaper) head on a trained
detector.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.model.backbone import widen_rgb_weight
from roigd.model.config import GRASP_BRANCHES, GRASP_HEAD_PREFIX, ModelConfig
from roigd.model.factory import build_model
from roigd.train.checkpoint import Checkpoint, load_checkpoint, refuse_ensemble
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
    stored = ModelConfig.from_dict(ckpt.model_config)
    sizes = model_changes.get("rpn_anchor_sizes", stored.rpn_anchor_sizes)
    if len(sizes) != len(stored.rpn_anchor_sizes):
        raise UsageError(f"{path} has {len(stored.rpn_anchor_sizes)} RPN anchor sizes, not {len(sizes)}: "
                         "--rpn-anchor-sizes may change their values, not their number")
    # distillation belongs to the run that asked for it, not to the runs fine-tuned from its checkpoint
    reset = {"grasp_distill_weight": 0.0, "grasp_distill_flips": ()}
    return kind, stored.replace(**{**reset, **model_changes}), label_map


def with_depth_filters(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """``state`` of an RGB network for ``model``, an RGB-D one: depth filters added.

    A convolution weight (O, 3, k, k) where ``model`` has (O, 4, k, k) gets a
    4th input channel, the mean of its RGB filters (:func:`widen_rgb_weight`);
    everything else is returned as it is.
    """
    own = model.state_dict()
    out = dict(state)
    for key, value in state.items():
        target = own.get(key)
        if (target is not None and value.dim() == 4 and value.shape[1] == 3 and target.shape[1] == 4
                and value.shape[0] == target.shape[0] and value.shape[2:] == target.shape[2:]):
            out[key] = widen_rgb_weight(value, target.shape[1])
    return out


def without_grasp_head(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """``state`` with ``model``'s own grasp head weights in place of the stored ones."""
    own = {k: v for k, v in model.state_dict().items() if k.startswith(GRASP_HEAD_PREFIX)}
    return {**{k: v for k, v in state.items() if not k.startswith(GRASP_HEAD_PREFIX)}, **own}


NEW_BRANCH_PREFIXES = tuple(f"{GRASP_HEAD_PREFIX}{branch.module}." for branch in GRASP_BRANCHES)
"""State dict prefixes of the grasp head's optional branches: ``grasp_depth``'s height, ``grasp_fine``'s features."""


def with_own_new_branches(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """``state`` of a grasp head without ``model``'s optional branches (``grasp_depth``'s height, ``grasp_fine``'s
    stride-8 features), with ``model``'s own added.

    Their last layers are zero in a new network, so the head's outputs start as the checkpoint's.
    """
    own = {k: v for k, v in model.state_dict().items() if k.startswith(NEW_BRANCH_PREFIXES)}
    return {**state, **{k: v for k, v in own.items() if k not in state}}


def load_init(path: str | Path, kind: str, model: nn.Module, device: torch.device,
              grasp_head_channels: int | None = None) -> None:
    """Load the starting weights of a fine-tuning run into ``model`` (a ``kind`` network).

    An ``"rgb"`` checkpoint gets depth filters where ``model`` takes RGB-D
    (:func:`with_depth_filters`; nothing changes for any other network), and a
    grasp head without ``model``'s optional branches (height, stride-8
    features) ``model``'s own (:func:`with_own_new_branches`).
    grasp_head_channels: the run's grasp head width; when given and not the
    checkpoint's, ``model`` keeps its own (new) grasp head (:func:`without_grasp_head`).
    """
    ckpt = load_checkpoint(path, map_location=device)
    refuse_ensemble(ckpt, path, "--init")
    state = initial_state(ckpt, kind, path)
    if ckpt.model_config.get("input_mode", "rgb") == "rgb":
        state = with_depth_filters(state, model)
    if grasp_head_channels is not None and grasp_head_channels != ckpt.model_config.get("grasp_head_channels"):
        state = without_grasp_head(state, model)
    state = with_own_new_branches(state, model)
    _load_state(model, state, path, "this network")


def load_grasp_teacher(path: str | Path, kind: str, device: torch.device) -> nn.Module:
    """The grasp head of checkpoint ``path`` (its ``kind`` network), to distil from.

    Built with the checkpoint's own settings (its width may differ from the
    run's) and moved to ``device``; in training mode or not, it is not trained
    (:func:`roigd.model.distill.frozen_teacher`).
    """
    ckpt = load_checkpoint(path, map_location=device)
    refuse_ensemble(ckpt, path, "a distillation teacher")
    state = initial_state(ckpt, kind, path)
    config = ModelConfig.from_dict(ckpt.model_config)
    network = build_model(kind, LabelMap.from_dict(ckpt.label_map).num_classes, config, load_weights=False)
    _load_state(network, state, path, "its own settings")
    return network.grasp_head.to(device)


def _load_state(model: nn.Module, state: dict[str, torch.Tensor], path: str | Path, what: str) -> None:
    """``model.load_state_dict(state)``; a one-line DataError naming ``path`` where the shapes do not fit."""
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise DataError(Path(path), f"its weights do not fit {what}: {first}") from None
