"""The training loop: SGD, validation, logs, checkpoints, resume and DDP.

Determinism: initial weights come from ``seed``; the images of each step,
their augmentation and the torch random numbers of each forward pass (ROI
sampling) come from ``(seed, step)`` (see :mod:`roigd.train.distributed`), so
a resumed run continues exactly like an uninterrupted one. The loss of a step
is the mean of the losses of its micro-batches; with ``P`` processes each
computes its share and DDP averages the gradients, so ``P`` processes with
``B / P`` images each do what one process with batch ``B`` and
``micro_batch = B / P`` does. With ``average_from`` the run also keeps the
mean of its weights over the later steps (``averaged.pt``, written with each
``latest.pt``, which carries the mean's state for a resume).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm import tqdm

from roigd.data.base import GraspDataset
from roigd.data.torch_dataset import GraspTorchDataset, collate
from roigd.errors import RoigdError, UsageError
from roigd.model.factory import build_model
from roigd.train.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from roigd.train.config import TRAIN_ONLY_PARTS
from roigd.train.distributed import DistContext, StepBatchSampler, barrier, mean_over_processes, step_seed, step_slots
from roigd.train.finetune import NEW_BRANCH_PREFIXES, load_grasp_teacher, load_init
from roigd.train.history import TrainingLog, loss_column
from roigd.train.run_dir import RunPaths, RunSpec, prepare_run_dir
from roigd.train.running_average import RunningAverage
from roigd.train.schedule import LRFactor
from roigd.train.validation import Validator


class TrainingDiverged(RoigdError):
    """The loss became NaN or infinite."""


@dataclass(frozen=True)
class TrainOptions:
    """How to run (not part of what is trained).

    device: ``cpu`` or ``cuda`` (``cuda:<local rank>`` under DDP).
    resume: continue the run in the folder from its latest checkpoint.
    stop_after: stop after this step, with a checkpoint (as if killed there).
    progress: show the progress bar on stderr.
    """

    device: str = "cpu"
    resume: bool = False
    stop_after: int | None = None
    progress: bool = True


@dataclass(frozen=True)
class TrainResult:
    """What a call to :func:`train` did.

    step: steps done in total; total_steps: steps of the whole run.
    images_per_s: mean training speed of this call (all processes together).
    best_metric / best_step: best validation value so far and its step.
    last_validation: the last validation's values (``val_*`` keys).
    averaged: the run's ``averaged.pt`` (``average_from``), or None.
    """

    run_dir: Path
    step: int
    total_steps: int
    images_per_s: float
    best_metric: float | None
    best_step: int | None
    last_validation: dict[str, float] = field(default_factory=dict)
    averaged: Path | None = None


@dataclass
class _State:
    """What changes while training (besides the model and optimiser)."""

    step: int = 0
    best_metric: float | None = None
    best_step: int | None = None
    best_name: str | None = None
    last_validation: dict[str, float] = field(default_factory=dict)


def _device(options: TrainOptions, ctx: DistContext) -> torch.device:
    if options.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise RoigdError("--device cuda was asked for, but no CUDA device is available")
        return torch.device("cuda", ctx.local_rank if ctx.enabled else torch.cuda.current_device())
    return torch.device(options.device)


def _build(spec: RunSpec, device: torch.device) -> tuple[nn.Module, torch.optim.Optimizer]:
    """The network (initial weights from the seed) and its SGD optimiser."""
    torch.manual_seed(spec.train_config.seed)
    model = build_model(spec.model_kind, spec.label_map.num_classes, spec.model_config).to(device)
    cfg = spec.train_config
    if cfg.train_only is not None:  # RunSpec checked that the network has the part
        model.requires_grad_(False)
        for part in TRAIN_ONLY_PARTS[cfg.train_only]:
            getattr(model, part).requires_grad_(True)
    learning = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
    branch = [p for name, p in learning if name.startswith(NEW_BRANCH_PREFIXES)]
    if branch and cfg.branch_lr_factor != 1.0:  # the rest first: the log's lr is group 0's
        rest = [p for name, p in learning if not name.startswith(NEW_BRANCH_PREFIXES)]
        groups = [{"params": rest}, {"params": branch, "lr": cfg.lr * cfg.branch_lr_factor}]
    else:
        groups = [{"params": [p for _, p in learning]}]
    optimizer = torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    return model, optimizer


def _train_mode(trained: nn.Module, model: nn.Module, train_only: str | None) -> None:
    """``trained.train()`` (``model`` or its DDP wrapper), with the batch norm layers of the parts of
    ``model`` that do not learn kept in eval mode.

    A frozen part's running statistics are weights too: in train mode its batch
    norm layers (``--norm bn``) would still move them, and its outputs would use
    the batch's statistics instead of the ones the part was trained with.
    """
    trained.train()
    if train_only is None:
        return
    learning = TRAIN_ONLY_PARTS[train_only]
    for name, part in model.named_children():
        if name not in learning:
            for module in part.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.eval()


def _checkpoint(spec: RunSpec, model: nn.Module, optimizer: torch.optim.Optimizer,
                scheduler: torch.optim.lr_scheduler.LambdaLR, state: _State,
                average: RunningAverage | None) -> Checkpoint:
    rng = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    metrics = {"best_metric": state.best_metric, "best_step": state.best_step, "best_name": state.best_name,
               **state.last_validation}
    return Checkpoint(model_kind=spec.model_kind, model_config=spec.model_config.to_dict(),
                      label_map=spec.label_map.to_dict(), train_config=spec.train_config.to_dict(),
                      step=state.step, model=model.state_dict(), optimizer=optimizer.state_dict(),
                      scheduler=scheduler.state_dict(), rng=rng, metrics=metrics,
                      average=None if average is None else average.state_dict())


def _averaged_checkpoint(spec: RunSpec, model: nn.Module, average: RunningAverage, step: int) -> Checkpoint:
    """The weight average as a checkpoint in the shipped form (``averaged.pt``); its metrics say over which steps."""
    first = spec.train_config.average_from + 1
    record = {"averaged_steps": {"first": first, "last": step, "count": average.count}}
    return Checkpoint(model_kind=spec.model_kind, model_config=spec.model_config.to_dict(),
                      label_map=spec.label_map.to_dict(), train_config=spec.train_config.to_dict(), step=step,
                      model=average.weights(model), metrics=record)


def _restore(paths: RunPaths, model: nn.Module, optimizer: torch.optim.Optimizer,
             scheduler: torch.optim.lr_scheduler.LambdaLR, device: torch.device,
             average: RunningAverage | None) -> _State:
    ckpt = load_checkpoint(paths.latest, map_location=device)
    model.load_state_dict(ckpt.model)
    if average is not None and ckpt.average is not None:
        average.load_state_dict(ckpt.average, model, source=paths.latest)
    if ckpt.optimizer is not None:
        optimizer.load_state_dict(ckpt.optimizer)
    if ckpt.scheduler is not None:
        # The schedule of this call (a resume may lengthen the run) replaces the stored one.
        factor = scheduler.lr_lambdas[0]
        current = dict(factor.__dict__)
        scheduler.load_state_dict(ckpt.scheduler)
        factor.__dict__.update(current)
        for group, base in zip(optimizer.param_groups, scheduler.base_lrs):
            group["lr"] = base * factor(scheduler.last_epoch)
    if ckpt.rng is not None and "torch" in ckpt.rng:
        torch.set_rng_state(ckpt.rng["torch"].cpu())
    m = ckpt.metrics
    return _State(step=ckpt.step, best_metric=m.get("best_metric"), best_step=m.get("best_step"),
                  best_name=m.get("best_name"),
                  last_validation={k: v for k, v in m.items() if k.startswith("val_")})


def _chunks(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _train_step(model: nn.Module, images: list[torch.Tensor], targets: list[dict], step: int,
                spec: RunSpec, ctx: DistContext, device: torch.device) -> dict[str, float]:
    """Forward and backward of one step's share of this process; returns its mean losses."""
    cfg = spec.train_config
    share = len(images)
    micro = cfg.micro_batch or share
    if share % micro:
        raise RoigdError(f"micro_batch {micro} does not divide the {share} images per process")
    chunks_per_rank = share // micro
    total_chunks = chunks_per_rank * ctx.world_size
    pairs = list(zip(images, targets))
    sums: dict[str, float] = {}
    for ci, chunk in enumerate(_chunks(pairs, micro)):
        torch.manual_seed(step_seed(cfg.seed, step, ctx.rank * chunks_per_rank + ci))
        last = ci == chunks_per_rank - 1
        sync = contextlib.nullcontext() if last or not isinstance(model, DistributedDataParallel) else model.no_sync()
        with sync:
            losses = model([im.to(device) for im, _ in chunk],
                           [{k: v.to(device) for k, v in t.items()} for _, t in chunk])
            loss = sum(losses.values())
            (loss * (ctx.world_size / total_chunks)).backward()
        sums["loss"] = sums.get("loss", 0.0) + float(loss.detach()) / chunks_per_rank
        for name, value in losses.items():
            key = loss_column(name)
            sums[key] = sums.get(key, 0.0) + float(value.detach()) / chunks_per_rank
    return sums


def _postfix(values: dict[str, float], images_per_s: float) -> str:
    parts = [f"{k.removeprefix('loss_')}={v:.3f}" for k, v in values.items()]
    return " ".join(parts) + f" | {images_per_s:.2f} img/s"


class _Run:
    """One training call: the network, its optimiser, the log and the progress bar."""

    def __init__(self, spec: RunSpec, paths: RunPaths, options: TrainOptions, ctx: DistContext,
                 total: int, val_data: GraspDataset | None) -> None:
        cfg = spec.train_config
        self.spec, self.paths, self.ctx, self.total = spec, paths, ctx, total
        self.device = _device(options, ctx)
        self.model, self.optimizer = _build(spec, self.device)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, LRFactor.from_config(cfg, total))
        self.average = None if cfg.average_from is None else RunningAverage()
        resuming = options.resume and paths.latest.is_file()
        if resuming:
            self.state = _restore(paths, self.model, self.optimizer, self.scheduler, self.device, self.average)
        else:
            self.state = _State()
            if spec.init is not None:
                load_init(spec.init, spec.model_kind, self.model, self.device,
                          grasp_head_channels=spec.model_config.grasp_head_channels)
        if spec.model_config.grasp_distill_weight > 0:  # RunSpec checked: roigd, with init
            self.model.set_grasp_teacher(load_grasp_teacher(spec.init, spec.model_kind, self.device))
        self.log = TrainingLog.resume(paths.log, paths.curves, self.state.step) if ctx.is_main else None
        self.trained = DistributedDataParallel(self.model, find_unused_parameters=True) if ctx.enabled \
            else self.model
        has_val = val_data is not None and len(val_data) > 0 and cfg.val_max_images > 0
        self.validator = Validator(spec, val_data, self.device) if has_val else None
        self.bar = tqdm(total=total, initial=self.state.step, desc="training", unit="step", file=sys.stderr,
                        disable=not (options.progress and ctx.is_main), dynamic_ncols=True)
        self.window: dict[str, float] = {}
        self.window_steps = 0
        self.speed = 0.0

    def step(self, images: list[torch.Tensor], targets: list[dict]) -> tuple[dict[str, float], float]:
        """One optimiser step; returns the losses (mean over processes) and the step's learning rate."""
        cfg = self.spec.train_config
        self.optimizer.zero_grad(set_to_none=True)
        local = _train_step(self.trained, images, targets, self.state.step, self.spec, self.ctx, self.device)
        if cfg.clip_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.clip_grad_norm)
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.step()
        self.scheduler.step()
        values = mean_over_processes(local, self.ctx)
        if not math.isfinite(values["loss"]):
            raise TrainingDiverged(f"the training loss became {values['loss']} at step {self.state.step + 1}; "
                                   "try a lower learning rate")
        self.state.step += 1
        if self.average is not None and self.state.step > cfg.average_from:
            self.average.update(self.model)
        return values, lr

    def record(self, values: dict[str, float], lr: float, seconds: float, final: bool) -> None:
        """Progress bar, and a CSV row every ``log_every`` steps (mean of the steps since the last)."""
        cfg = self.spec.train_config
        rate = cfg.batch_size / max(seconds, 1e-9)
        self.speed = rate if self.speed == 0.0 else 0.9 * self.speed + 0.1 * rate
        for k, v in values.items():
            self.window[k] = self.window.get(k, 0.0) + v
        self.window_steps += 1
        self.bar.update(1)
        self.bar.set_postfix_str(_postfix(values, self.speed), refresh=False)
        if self.log is not None and (self.state.step % cfg.log_every == 0 or final):
            self.log.add({"step": self.state.step, "lr": lr, "images_per_s": self.speed,
                          **{k: v / self.window_steps for k, v in self.window.items()}})
            self.window, self.window_steps = {}, 0

    def checkpoint(self) -> Checkpoint:
        return _checkpoint(self.spec, self.model, self.optimizer, self.scheduler, self.state, self.average)

    def validate(self) -> None:
        """Validate on process 0, record the values, and keep the best checkpoint."""
        if self.ctx.is_main:
            values = self.validator.run(self.model, note=self.bar.write)
            state = self.state
            state.last_validation = values
            self.log.add({"step": state.step, **values})
            name, value = self.validator.headline(values)
            if value is not None and (state.best_metric is None or name != state.best_name
                                      or value > state.best_metric):
                state.best_metric, state.best_step, state.best_name = value, state.step, name
                save_checkpoint(self.paths.best, self.checkpoint())
            self.log.write()
            _train_mode(self.trained, self.model, self.spec.train_config.train_only)
        barrier(self.ctx)

    def save(self) -> None:
        """Write ``latest.pt``, ``averaged.pt`` (once it holds a step) and the log (process 0)."""
        if self.ctx.is_main:
            if self.average is not None and self.average.count > 0:
                save_checkpoint(self.paths.averaged,
                                _averaged_checkpoint(self.spec, self.model, self.average, self.state.step))
            save_checkpoint(self.paths.latest, self.checkpoint())
            self.log.write()
        barrier(self.ctx)

    def after_step(self, final: bool) -> None:
        """Validation and checkpoint when their step has come."""
        cfg, step = self.spec.train_config, self.state.step
        if self.validator is not None and ((cfg.val_every and step % cfg.val_every == 0) or step == self.total):
            self.validate()
        if (cfg.checkpoint_every and step % cfg.checkpoint_every == 0) or final:
            self.save()


def train(spec: RunSpec, train_data: GraspDataset, val_data: GraspDataset | None, run_dir: str | Path,
          options: TrainOptions = TrainOptions(), ctx: DistContext = DistContext()) -> TrainResult:
    """Train (or resume training) ``spec`` on ``train_data`` into ``run_dir``.

    Only process 0 writes files. Raises UsageError when ``run_dir`` holds a
    different run, or holds a run and ``options.resume`` is off.
    """
    cfg = spec.train_config
    paths = RunPaths(Path(run_dir))
    step_slots(cfg.batch_size, ctx)
    total = cfg.total_steps(len(train_data))
    if cfg.average_from is not None and cfg.average_from >= total:
        raise UsageError(f"--average-from {cfg.average_from} is not before the run's last step ({total}): "
                         "nothing would be averaged")
    if ctx.is_main:
        prepare_run_dir(paths, spec, options.resume)
    barrier(ctx)
    run = _Run(spec, paths, options, ctx, total, val_data)
    stop = total if options.stop_after is None else min(total, options.stop_after)
    torch_set = GraspTorchDataset(train_data, spec.label_map, spec.model_config.input_mode, cfg.augment,
                                  keep_depth=spec.model_config.grasp_depth)
    sampler = StepBatchSampler(len(train_data), cfg.batch_size, cfg.seed, run.state.step, stop, ctx,
                               augment=cfg.augment is not None)
    loader = DataLoader(torch_set, batch_sampler=sampler, collate_fn=collate, num_workers=cfg.workers)
    start_step, started = run.state.step, time.perf_counter()
    _train_mode(run.trained, run.model, cfg.train_only)
    last = time.perf_counter()
    for images, targets in loader:
        values, lr = run.step(images, targets)
        run.record(values, lr, time.perf_counter() - last, final=run.state.step == stop)
        run.after_step(final=run.state.step == stop)
        last = time.perf_counter()
    run.bar.close()
    done = run.state.step - start_step
    mean_speed = done * cfg.batch_size / (time.perf_counter() - started) if done else 0.0
    return TrainResult(run_dir=paths.root, step=run.state.step, total_steps=total, images_per_s=mean_speed,
                       best_metric=run.state.best_metric, best_step=run.state.best_step,
                       last_validation=dict(run.state.last_validation),
                       averaged=paths.averaged if run.average is not None and run.average.count > 0 else None)
