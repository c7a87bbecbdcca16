"""Multi-process training set-up and the data order that makes it exact.

Under ``torchrun`` (environment ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT``) training uses ``torch.distributed`` with
gloo on CPU and nccl on GPU.

Data order: step ``s`` of a run with total batch ``B`` takes the images at
stream positions ``s * B + j`` for ``j = 0..B-1``, where the stream is the
concatenation of per-epoch permutations drawn from ``(seed, epoch)``; the
image at batch slot ``j`` is augmented with seed ``(seed, s, j)``. Process
``r`` of ``P`` takes the slots ``r * B/P .. (r+1) * B/P - 1``. So the images of
a step, their augmentation and their split over processes depend only on
(seed, step), and a resumed run sees exactly what an uninterrupted one saw.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import Sampler

from roigd.data.torch_dataset import ItemKey
from roigd.errors import UsageError

_ORDER_SALT = 7919
_TORCH_SALT = 104729


@dataclass(frozen=True)
class DistContext:
    """Where this process stands: rank ``rank`` of ``world_size`` processes."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def context_from_env() -> DistContext:
    """The context ``torchrun`` describes in the environment (one process if none)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", str(rank)))
    if world < 1 or not 0 <= rank < world:
        raise UsageError(f"bad torchrun environment: RANK={rank} WORLD_SIZE={world}")
    return DistContext(rank=rank, world_size=world, local_rank=local)


def init_distributed(device: str) -> DistContext:
    """Join the process group torchrun set up (gloo on CPU, nccl on CUDA); no-op for one process."""
    ctx = context_from_env()
    if not ctx.enabled:
        return ctx
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(ctx.local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=ctx.rank, world_size=ctx.world_size)
    return DistContext(rank=ctx.rank, world_size=ctx.world_size, local_rank=ctx.local_rank, backend=backend)


def shutdown(ctx: DistContext) -> None:
    """Leave the process group if this module joined one."""
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        dist.barrier()


def mean_over_processes(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """The mean of each value over all processes (keys in the same order everywhere)."""
    if not ctx.enabled or not values:
        return dict(values)
    keys = sorted(values)
    tensor = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    dist.all_reduce(tensor)
    tensor /= ctx.world_size
    return {k: float(v) for k, v in zip(keys, tensor.tolist())}


def step_seed(seed: int, step: int, chunk: int) -> int:
    """The torch RNG seed of one forward pass (micro-batch ``chunk`` of ``step``)."""
    return int(np.random.default_rng([seed, _TORCH_SALT, step, chunk]).integers(0, 2**62))


def epoch_order(seed: int, epoch: int, num_images: int) -> np.ndarray:
    """The permutation of image positions used in ``epoch``."""
    return np.random.default_rng([seed, _ORDER_SALT, epoch]).permutation(num_images)


def step_slots(batch_size: int, ctx: DistContext) -> range:
    """Batch slots of this process (a contiguous share of ``batch_size``)."""
    if batch_size % ctx.world_size:
        raise UsageError(f"batch size {batch_size} is not a multiple of the {ctx.world_size} processes")
    share = batch_size // ctx.world_size
    return range(ctx.rank * share, (ctx.rank + 1) * share)


def step_keys(seed: int, step: int, batch_size: int, num_images: int, slots: range,
              augment: bool = True) -> list[ItemKey]:
    """The items of ``step`` at the given batch slots (see the module docstring)."""
    keys = []
    for slot in slots:
        position = step * batch_size + slot
        epoch, offset = divmod(position, num_images)
        index = int(epoch_order(seed, epoch, num_images)[offset])
        keys.append(ItemKey(index=index, seed=(seed, step, slot) if augment else None))
    return keys


class StepBatchSampler(Sampler):
    """Batches of :class:`ItemKey` for steps ``start .. stop - 1`` of this process."""

    def __init__(self, num_images: int, batch_size: int, seed: int, start: int, stop: int,
                 ctx: DistContext, augment: bool = True) -> None:
        if num_images < 1:
            raise UsageError("the training set is empty")
        self.num_images = num_images
        self.batch_size = batch_size
        self.seed = seed
        self.start = start
        self.stop = stop
        self.slots = step_slots(batch_size, ctx)
        self.augment = augment

    def __len__(self) -> int:
        return max(0, self.stop - self.start)

    def __iter__(self) -> Iterator[list[ItemKey]]:
        for step in range(self.start, self.stop):
            yield step_keys(self.seed, step, self.batch_size, self.num_images, self.slots, self.augment)
