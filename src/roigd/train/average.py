"""Weight averaging: one network whose weights lie between two of the same network.

Two fine-tunes of one checkpoint (say, the grasp head alone re-trained on a
new detector, and the checkpoint itself) often sit in one basin of the loss;
the network halfway between them (a "model soup") can beat both at no cost at
test time. :func:`average_checkpoints` writes ``(1 - weight) * A + weight * B``
for every floating-point tensor of the chosen parts and keeps A's everywhere
else (and A's integer buffers). A and B must be the same network: model kind,
classes, parameter names and shapes, and model settings except the fields
that only shape training and the grasp-score calibration
(:data:`roigd.train.combine.TRAINING_ONLY_FIELDS`); the result takes A's settings, calibration included. The
calibration was fitted to A's scores, so fit it again with ``roigd calibrate``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from roigd.errors import DataError, UsageError
from roigd.model.config import first_difference
from roigd.train.checkpoint import Checkpoint, load_checkpoint, refuse_ensemble, save_checkpoint
from roigd.train.combine import TRAINING_ONLY_FIELDS
from roigd.train.config import TRAIN_ONLY_PARTS

PART_MODULES = {**TRAIN_ONLY_PARTS, "rpn": ("rpn",)}
"""For each ``parts`` choice but ``all``, the network's submodules it averages."""
AVERAGE_PARTS = ("all", *PART_MODULES)
"""What may be averaged: every tensor, the submodules of a ``--train-only`` choice (``object-head`` among them), or
the RPN alone (so that the proposals, and ROI-GD's grasp head's input, stay one checkpoint's)."""


@dataclass(frozen=True)
class Averaged:
    """What :func:`average_checkpoints` wrote: the checkpoint and how many tensors were averaged."""

    checkpoint: Checkpoint
    averaged: int
    kept: int


def _prefixes(parts: str) -> tuple[str, ...] | None:
    if parts not in AVERAGE_PARTS:
        raise UsageError(f"parts must be one of {', '.join(AVERAGE_PARTS)}, got {parts!r}")
    return None if parts == "all" else tuple(f"{name}." for name in PART_MODULES[parts])


def check_same_settings(first: Checkpoint, other: Checkpoint, path: Path, ignore: tuple[str, ...],
                        first_name: str) -> None:
    """DataError naming ``path`` when ``other`` has other classes than ``first`` or model settings that differ
    outside ``ignore``; ``first_name`` names ``first`` in the message ("the first checkpoint")."""
    if first.label_map != other.label_map:
        raise DataError(path, f"has other classes than {first_name}")
    differ = first_difference(first.model_config, other.model_config, ignore=ignore)
    if differ is not None:
        name, first_value, value = differ
        raise DataError(path, f"model config differs from {first_name}'s in {name} "
                              f"({value!r} against {first_value!r}): not the same network")


def check_same_keys(first: dict, other: dict, path: Path, first_name: str) -> None:
    """DataError naming ``path`` when state dicts ``first`` and ``other`` hold other parameter names."""
    if first.keys() != other.keys():
        extra = sorted(set(first) ^ set(other))
        raise DataError(path, f"has other parameters than {first_name} (first: {extra[0]})")


def _check_same_network(a: Checkpoint, b: Checkpoint, b_path: Path) -> None:
    if a.model_kind != b.model_kind:
        raise DataError(b_path, f"holds a {b.model_kind} network, not {a.model_kind} like the first checkpoint")
    check_same_settings(a, b, b_path, TRAINING_ONLY_FIELDS, "the first checkpoint")
    check_same_keys(a.model, b.model, b_path, "the first checkpoint")
    for key, value in a.model.items():
        if value.shape != b.model[key].shape or value.dtype != b.model[key].dtype:
            raise DataError(b_path, f"parameter {key} is {tuple(b.model[key].shape)} {b.model[key].dtype}, "
                                    f"the first checkpoint's {tuple(value.shape)} {value.dtype}")


def average_checkpoints(a_path: str | Path, b_path: str | Path, target: str | Path, weight: float = 0.5,
                        parts: str = "all") -> Averaged:
    """Write ``(1 - weight) * A + weight * B`` over ``parts`` of two checkpoints to ``target``.

    weight: B's share in [0, 1] (0 gives A's weights, 1 B's, on the parts).
    parts: ``all`` or a key of :data:`PART_MODULES` (``grasp-head``:
        ``grasp_head.*``; ``detector``: ``rpn.*`` and ``roi_heads.*``;
        ``rpn`` or ``object-head`` one of those two); the network must have
        them. With ``weight`` 1 a part is B's outright (say, B's object head
        on A's RPN and grasp head).
    The result is in the shipped form (no optimiser state, no training
    settings); its metrics say what was averaged. Raises UsageError for a
    weight or parts out of range and DataError (naming B) when the two are
    not the same network; nothing is written then.
    """
    a_path, b_path = Path(a_path), Path(b_path)
    if not 0.0 <= weight <= 1.0:
        raise UsageError(f"the weight of the second checkpoint must lie in [0, 1], got {weight}")
    prefixes = _prefixes(parts)
    a, b = load_checkpoint(a_path), load_checkpoint(b_path)
    for checkpoint, path in ((a, a_path), (b, b_path)):
        refuse_ensemble(checkpoint, path, "roigd average")
    _check_same_network(a, b, b_path)
    chosen = [key for key in a.model if prefixes is None or key.startswith(prefixes)]
    if not chosen:
        raise DataError(a_path, f"a {a.model_kind} network has no {parts} to average")
    state, averaged = dict(a.model), 0
    for key in chosen:
        if a.model[key].is_floating_point():
            state[key] = (1.0 - weight) * a.model[key] + weight * b.model[key]
            averaged += 1
    record = {"averaged": {"a": str(a_path), "b": str(b_path), "weight": float(weight), "parts": parts,
                           "a_step": a.step, "b_step": b.step}}
    result = Checkpoint(model_kind=a.model_kind, model_config=a.model_config, label_map=a.label_map, step=a.step,
                        model=state, metrics=record)
    save_checkpoint(target, result)
    return Averaged(checkpoint=result, averaged=averaged, kept=len(state) - averaged)
