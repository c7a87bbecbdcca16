"""Learning-rate schedules as a factor of the base rate, per optimiser step."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from roigd.train.config import TrainConfig


@dataclass
class LRFactor:
    """``factor(step)``: the learning rate of ``step`` (0-based) over the base rate.

    Linear warm-up from ``warmup_factor`` over ``warmup_steps`` steps,
    multiplied by the schedule (see :class:`roigd.train.config.TrainConfig`).
    A plain-valued callable, so ``LambdaLR.state_dict()`` stays loadable with
    ``weights_only=True``.
    """

    schedule: str
    total_steps: int
    warmup_steps: int
    warmup_factor: float
    milestones: tuple[int, ...]
    gamma: float
    decay: float

    @classmethod
    def from_config(cls, config: TrainConfig, total_steps: int) -> "LRFactor":
        milestones = tuple(sorted(int(round(f * total_steps)) for f in config.lr_milestones))
        return cls(schedule=config.lr_schedule, total_steps=total_steps, warmup_steps=config.warmup_steps,
                   warmup_factor=config.warmup_factor, milestones=milestones, gamma=config.lr_gamma,
                   decay=config.lr_decay)

    def _schedule(self, step: int) -> float:
        if self.schedule == "step":
            return self.gamma ** bisect.bisect_right(self.milestones, step)
        if self.schedule == "cosine":
            return 0.5 * (1.0 + math.cos(math.pi * min(step, self.total_steps) / max(1, self.total_steps)))
        if self.schedule == "inverse":
            return 1.0 / (1.0 + self.decay * step)
        return 1.0

    def __call__(self, step: int) -> float:
        warm = 1.0
        if step < self.warmup_steps:
            warm = self.warmup_factor + (1.0 - self.warmup_factor) * step / self.warmup_steps
        return warm * self._schedule(step)
