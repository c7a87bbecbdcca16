"""An ensemble of ROI-GD grasp heads on one detector, in one checkpoint (beyond the paper).

Grasp heads fine-tuned apart on one frozen detector (``--train-only
grasp-head`` from the same checkpoint) share every weight outside the head.
:func:`ensemble_checkpoints` puts their heads into one ``roigd`` checkpoint
with ``grasp_heads`` = their number: the first member's head is
``grasp_head``, the others ``extra_grasp_heads.0``, ``.1``, ... At inference
every head runs on the kept ROIs and their class logits and deltas are
averaged anchor by anchor before decoding (:class:`roigd.model.roigd_net.ROIGD`),
as the test-time mirrors average views: one more grasp-head pass per head,
no other backbone or detector work. Unlike a weight average
(:mod:`roigd.train.average`) the members need not lie in one basin.

The members must agree on the model kind (``roigd``), the classes, every
model setting except the training-only fields, the optional branches and
``grasp_heads``, and on every weight outside the grasp heads (compared
exactly). A member without an optional branch another has (``grasp_fine``'s
stride-8 features, ``grasp_depth``'s height) gets that branch with zero
weights and biases, which adds exactly zero: the same head. A member that is
itself an ensemble gives all its heads. The result takes the first member's
settings (its grasp-score calibration too: fit it again with ``roigd
calibrate``) and is for inference only: ``roigd train`` refuses to start
from it (:func:`roigd.train.checkpoint.refuse_ensemble`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from roigd.errors import DataError, UsageError
from roigd.model.config import GRASP_BRANCHES, GRASP_HEAD_PREFIX, ModelConfig
from roigd.train.average import check_same_keys, check_same_settings
from roigd.train.checkpoint import Checkpoint, grasp_head_count, load_checkpoint, model_from_checkpoint, save_checkpoint
from roigd.train.combine import TRAINING_ONLY_FIELDS

BRANCH_FIELDS = tuple(branch.field for branch in GRASP_BRANCHES)
"""The flags of the grasp head's optional branches: a member without one gets it at zero."""

EXTRA_PREFIX = "extra_grasp_heads."


@dataclass(frozen=True)
class Ensembled:
    """What :func:`ensemble_checkpoints` wrote: the checkpoint, its heads' sources and the zero-filled branches."""

    checkpoint: Checkpoint
    heads: tuple[str, ...]
    zero_filled: int


def head_states(checkpoint: Checkpoint) -> list[dict[str, torch.Tensor]]:
    """The grasp heads of a ``roigd`` checkpoint, each as a state dict without its prefix, first head first."""
    prefixes = [GRASP_HEAD_PREFIX] + [f"{EXTRA_PREFIX}{i}." for i in range(grasp_head_count(checkpoint) - 1)]
    return [{key[len(prefix):]: value for key, value in checkpoint.model.items() if key.startswith(prefix)}
            for prefix in prefixes]


def _shared(checkpoint: Checkpoint) -> dict[str, torch.Tensor]:
    return {k: v for k, v in checkpoint.model.items() if not k.startswith((GRASP_HEAD_PREFIX, EXTRA_PREFIX))}


def _check_member(first: Checkpoint, ours: dict[str, torch.Tensor], member: Checkpoint, path: Path) -> None:
    """Refuse ``member`` (at ``path``) unless its settings and its weights outside the grasp heads are the first
    member's (``ours``: the first's shared weights, :func:`_shared`)."""
    check_same_settings(first, member, path, (*TRAINING_ONLY_FIELDS, *BRANCH_FIELDS, "grasp_heads"), "the first member")
    theirs = _shared(member)
    check_same_keys(ours, theirs, path, "the first member")
    for key, value in ours.items():
        if value.shape != theirs[key].shape or not torch.equal(value, theirs[key]):
            raise DataError(path, f"parameter {key} differs from the first member's: an ensemble's grasp heads "
                                  "must share one detector (fine-tune them with --train-only grasp-head from one "
                                  "checkpoint)")


def ensemble_checkpoints(paths: list[str | Path], target: str | Path) -> Ensembled:
    """Write one ``roigd`` checkpoint holding the grasp heads of ``paths`` (two or more) on their shared detector.

    Raises UsageError for fewer than two members and DataError (naming the
    member) when they are not one detector's heads; nothing is written then.
    The result is checked by rebuilding the network and loading its weights
    before it is written (atomically), in the shipped form (no optimiser or
    training state); its ``metrics`` record the members and their steps.
    """
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise UsageError(f"an ensemble needs at least two checkpoints, got {len(paths)}")
    members = [load_checkpoint(p) for p in paths]
    for member, path in zip(members, paths):
        if member.model_kind != "roigd":
            raise DataError(path, f"holds a {member.model_kind} network; an ensemble joins ROI-GD grasp heads")
    first, shared = members[0], _shared(members[0])
    for member, path in zip(members[1:], paths[1:]):
        _check_member(first, shared, member, path)
    heads, sources = [], []
    for member, path in zip(members, paths):
        own = head_states(member)
        heads += own
        sources += [str(path)] if len(own) == 1 else [f"{path}#{i}" for i in range(len(own))]
    branches = {name: any(m.model_config.get(name, False) for m in members) for name in BRANCH_FIELDS}
    config = ModelConfig.from_dict(first.model_config).replace(grasp_heads=len(heads), **branches)
    like = {key: value for head in reversed(heads) for key, value in head.items()}  # every key of any head
    state, zero_filled = dict(shared), 0
    for i, head in enumerate(heads):
        prefix = GRASP_HEAD_PREFIX if i == 0 else f"{EXTRA_PREFIX}{i - 1}."
        for key, template in like.items():
            state[prefix + key] = head[key] if key in head else torch.zeros_like(template)
            zero_filled += key not in head
    record = {"ensemble": {"members": [str(p) for p in paths], "steps": [m.step for m in members],
                           "heads": sources}}
    result = Checkpoint(model_kind="roigd", model_config=config.to_dict(), label_map=first.label_map,
                        step=max(m.step for m in members), model=state, metrics=record)
    model_from_checkpoint(result, source=target)
    save_checkpoint(target, result)
    return Ensembled(checkpoint=result, heads=tuple(sources), zero_filled=zero_filled)

