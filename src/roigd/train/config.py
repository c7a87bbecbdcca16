"""Training settings: one frozen dataclass, stored in every checkpoint.

Steps count optimiser updates; a step sees ``batch_size`` images in total,
whatever the number of processes. Learning rates are per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from roigd.data.transforms import AugmentConfig
from roigd.errors import UsageError

LR_SCHEDULES = ("constant", "step", "cosine", "inverse")
TRAIN_ONLY_PARTS = {"grasp-head": ("grasp_head",), "detector": ("rpn", "roi_heads"), "object-head": ("roi_heads",)}
"""For each ``train_only`` choice, the network's submodules that learn."""
TRAIN_ONLY_KINDS = {"grasp-head": ("roigd", "fcgn"), "detector": ("roigd", "faster-rcnn"),
                    "object-head": ("roigd", "faster-rcnn")}
"""For each ``train_only`` choice, the networks that have those submodules."""
TRAIN_ONLY = tuple(TRAIN_ONLY_PARTS)


@dataclass(frozen=True)
class TrainConfig:
    """How to train.

    lr: base learning rate of SGD (the paper: 0.002).
    momentum, weight_decay: SGD's (0.9, 1e-4).
    batch_size: images per step over all processes (the paper: 4).
    micro_batch: images per forward pass inside a process (None: the whole
        per-process share). Gradients of the micro-batches are averaged, so
        one process with ``micro_batch = b`` computes what ``batch_size / b``
        processes compute together.
    steps: optimiser steps of the whole run; ``epochs`` (if set) replaces it
        with ``ceil(epochs * images / batch_size)``.
    lr_schedule: ``constant``; ``step`` (times ``lr_gamma`` at each fraction
        of ``steps`` in ``lr_milestones``); ``cosine`` (to 0 at the end);
        ``inverse`` (``lr / (1 + lr_decay * step)``, our reading of the paper's
        "learning-rate decay" of 0.0002 on Cornell and 0.000003 on Jacquard).
    warmup_steps: linear warm-up from ``warmup_factor * lr``.
    clip_grad_norm: clip the global gradient norm to this (None: no clipping).
    val_every: validate every this many steps (0: never; also at the end).
    val_max_images: validate on at most this many images (evenly spaced over the split).
    val_score: also run the model in eval mode and score its predictions.
    checkpoint_every: write ``latest.pt`` every this many steps (and at the end).
    log_every: add a row to the CSV log every this many steps.
    seed: fixes initial weights, data order, augmentation and sampling.
    workers: data-loading worker processes per training process.
    agnostic_labels: one class ``object`` for every object (single-object sets).
    train_only: ``None`` (every trainable parameter), ``"grasp-head"``: only
        the grasp head of ROI-GD or FCGN learns; the backbone and the detector
        keep their weights (a grasp-only fine-tune); or ``"detector"``: only
        the RPN and the object head of ROI-GD or Faster R-CNN learn; the
        backbone (and ROI-GD's grasp head) keep theirs, so ROI-GD's grasps on
        any given ROI stay the same; or ``"object-head"``: only the object
        head (box head and box predictor) learns, the RPN frozen too, so the
        proposals and ROI-GD's grasps on them stay the same and the head learns
        on the proposals it will see. The parts that do not learn also keep
        their batch norm statistics (their batch norm layers stay in eval mode).
    average_from: also keep the mean of the network's weights after each of
        the steps ``average_from + 1`` to the last (0: every step of the run;
        None: off), written to the run's ``averaged.pt`` (see
        :mod:`roigd.train.running_average`); must be before the last step.
    branch_lr_factor: the learning rate of ROI-GD's new grasp-head branches
        (the height of ``ModelConfig.grasp_depth``, the stride-8 features of
        ``grasp_fine`` and the stride-4 ones of ``grasp_finer``, which start
        at zero) is ``lr`` times this (their
        parameters form a second SGD group; 1: as the rest). Read from the
        older name ``height_lr_factor`` too.
    augment: the augmentations (None: none).
    """

    lr: float = 0.002
    momentum: float = 0.9
    weight_decay: float = 1e-4
    batch_size: int = 4
    micro_batch: int | None = None
    steps: int = 10000
    epochs: float | None = None
    lr_schedule: str = "step"
    lr_milestones: tuple[float, ...] = (0.75,)
    lr_gamma: float = 0.1
    lr_decay: float = 0.0
    warmup_steps: int = 100
    warmup_factor: float = 0.01
    clip_grad_norm: float | None = 10.0
    val_every: int = 500
    val_max_images: int = 100
    val_score: bool = True
    checkpoint_every: int = 500
    log_every: int = 10
    seed: int = 0
    workers: int = 0
    agnostic_labels: bool = False
    train_only: str | None = None
    average_from: int | None = None
    branch_lr_factor: float = 1.0
    augment: AugmentConfig | None = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise UsageError(f"train config: lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                             f"got {self.lr_schedule!r}")
        for name in ("batch_size", "steps", "log_every"):
            if int(getattr(self, name)) < 1:
                raise UsageError(f"train config: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("val_every", "checkpoint_every", "warmup_steps", "workers", "val_max_images", "seed"):
            if int(getattr(self, name)) < 0:
                raise UsageError(f"train config: {name} must be >= 0, got {getattr(self, name)}")
        if self.lr <= 0:
            raise UsageError(f"train config: lr must be > 0, got {self.lr}")
        if self.micro_batch is not None and (self.micro_batch < 1 or self.batch_size % self.micro_batch):
            raise UsageError(f"train config: micro_batch {self.micro_batch} must divide batch_size {self.batch_size}")
        if self.train_only is not None and self.train_only not in TRAIN_ONLY:
            raise UsageError(f"train config: train_only must be one of {', '.join(TRAIN_ONLY)} or None, "
                             f"got {self.train_only!r}")
        if not self.branch_lr_factor > 0:
            raise UsageError(f"train config: branch_lr_factor must be > 0, got {self.branch_lr_factor}")
        if self.average_from is not None and int(self.average_from) < 0:
            raise UsageError(f"train config: average_from must be >= 0, got {self.average_from}")
        if self.epochs is not None and self.epochs <= 0:
            raise UsageError(f"train config: epochs must be > 0, got {self.epochs}")

    def total_steps(self, num_images: int) -> int:
        """Steps of the run for a training set of ``num_images`` images."""
        if self.epochs is None:
            return int(self.steps)
        return max(1, math.ceil(self.epochs * num_images / self.batch_size))

    def replace(self, **changes: Any) -> "TrainConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "augment"}
        out["lr_milestones"] = list(self.lr_milestones)
        out["augment"] = None if self.augment is None else self.augment.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise UsageError."""
        known = {f.name for f in fields(cls)}
        values = dict(data)
        if "height_lr_factor" in values and "branch_lr_factor" not in values:  # its name until session 36
            values["branch_lr_factor"] = values.pop("height_lr_factor")
        unknown = sorted(set(values) - known)
        if unknown:
            raise UsageError(f"train config: unknown field(s) {', '.join(unknown)}")
        if "lr_milestones" in values:
            values["lr_milestones"] = tuple(float(v) for v in values["lr_milestones"])
        if values.get("augment") is not None:
            values["augment"] = AugmentConfig.from_dict(values["augment"])
        return cls(**values)

