"""Inference timing of ROI-GD, Faster R-CNN, FCGN and the cascade on one input.

All four networks are built from one :class:`~roigd.model.config.ModelConfig`
(same backbone, input size, object head and test-time proposals; only FCGN's
grasp head width may be set apart), so the detector inside ROI-GD and inside
the cascade is the same. Weights are
random (``config.weights`` is not read): timings do not depend on them,
except through how many detections survive NMS. To make the grasp head run on a realistic number of kept ROIs,
the benchmark sets the score threshold to 0 and ``detections_per_img`` to
``objects`` (objects in a scene), and reports how many ROIs the grasp head
actually ran on.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.factory import MODEL_KINDS, build_model
from roigd.model.fold import fold_frozen_batch_norm


@dataclass(frozen=True)
class BenchSettings:
    """What to time.

    width, height: input image size in px.
    base: the model config to start from (e.g. a training preset's); None:
        the CPU sanity set-up (ResNet-18, light object head, 100 test
        proposals, no resizing of the input).
    backbone, object_head, proposals (RPN test proposals), grasp_channels
        (``grasp_head_channels``), norm_layer, min_size, max_size: override
        the base config's field where not None. A base meant for pretrained
        weights (frozen batch norm) is timed with GroupNorm unless
        ``norm_layer`` says otherwise: with random weights frozen batch norm
        is the identity and deep ResNets' activations grow without bound,
        which leaves no realistic detections.
    fcgn_grasp_channels: grasp head width of FCGN (alone and in the
        cascade) where not None, so that ROI-GD with one width can be timed
        against a cascade whose FCGN has another; None: as ROI-GD's.
    grasp_fine: ROI-GD's grasp head also sees the stride-8 features
        (``ModelConfig.grasp_fine``, as the shipped model since session 37);
        the other three networks have no such branch.
    grasp_finer: the same for the stride-4 features (``ModelConfig.grasp_finer``).
    grasp_grid: ROI-GD's grasp head on an N x N grid of each ROI
        (``ModelConfig.grasp_grid``) where not None; the others have none.
    objects: detections kept per image (the grasp head's ROI count).
    num_classes: foreground classes of the object head.
    runs: timed runs per model (median reported), after ``warmup`` untimed ones.
    threads: torch intra-op threads.
    seed: seeds the weights and the random input.
    fold_batch_norm: fold frozen batch norm into the convolution before it
        in every network (:mod:`roigd.model.fold`); UsageError where the
        networks have no frozen batch norm (nothing would be folded).
    """

    width: int = 640
    height: int = 480
    base: ModelConfig | None = None
    backbone: str | None = None
    object_head: str | None = None
    proposals: int | None = None
    grasp_channels: int | None = None
    fcgn_grasp_channels: int | None = None
    grasp_fine: bool = False
    grasp_finer: bool = False
    grasp_grid: int | None = None
    norm_layer: str | None = None
    min_size: int | None = None
    max_size: int | None = None
    objects: int = 10
    num_classes: int = 10
    runs: int = 5
    warmup: int = 1
    threads: int = 2
    seed: int = 0
    fold_batch_norm: bool = False

    def __post_init__(self) -> None:
        if self.fold_batch_norm and self.model_config().resolved_norm_layer != "frozen_bn":
            raise UsageError("--fold-bn folds frozen batch norm, and these networks have none "
                             "(random weights are timed with GroupNorm): add --norm frozen_bn")

    def random_image(self) -> np.ndarray:
        """The benchmark's input: (height, width, 3) uint8 noise from ``seed``."""
        return np.random.default_rng(self.seed).integers(0, 256, (self.height, self.width, 3), dtype=np.uint8)

    def model_config(self) -> ModelConfig:
        """The one config all four networks are built from."""
        base = self.base or ModelConfig(backbone="resnet18", object_head="light", rpn_post_nms_top_n_test=100,
                                        rpn_pre_nms_top_n_test=1000, min_size=min(self.width, self.height),
                                        max_size=max(self.width, self.height))
        overrides = {"backbone": self.backbone, "object_head": self.object_head,
                     "rpn_post_nms_top_n_test": self.proposals, "grasp_head_channels": self.grasp_channels,
                     "norm_layer": self.norm_layer, "min_size": self.min_size, "max_size": self.max_size}
        changes = {name: value for name, value in overrides.items() if value is not None}
        if self.norm_layer is None and base.resolved_norm_layer == "frozen_bn":
            changes["norm_layer"] = "gn"
        return base.replace(**changes, box_score_thresh=0.0, detections_per_img=self.objects)

    def model_config_for(self, kind: str) -> ModelConfig:
        """The config of one of ``MODEL_KINDS``: :meth:`model_config`, with FCGN's grasp head width
        (``fcgn`` and ``cascade``) set from ``fcgn_grasp_channels`` where given, and ROI-GD's stride-8 branch
        with ``grasp_fine``, the stride-4 one with ``grasp_finer``, its own grid with ``grasp_grid``."""
        config = self.model_config()
        if kind == "roigd":
            roigd_only = {"grasp_fine": self.grasp_fine, "grasp_finer": self.grasp_finer, "grasp_grid": self.grasp_grid}
            asked = {name: value for name, value in roigd_only.items() if value not in (None, False)}
            config = config.replace(**asked)
        if kind in ("fcgn", "cascade") and self.fcgn_grasp_channels is not None:
            config = config.replace(grasp_head_channels=self.fcgn_grasp_channels)
        return config


@dataclass
class BenchResult:
    """Milliseconds per image of each model, ratios and what the grasp head saw.

    ms: median wall-clock time over the timed runs; min_ms: the fastest run;
    cpu_ms: median process CPU time (all threads; with one thread it is
    disturbed far less by other processes than wall-clock time); gflops:
    floating-point operations of one call counted by torch's
    ``FlopCounterMode`` (convolutions and matrix products; RoIAlign and NMS
    are not counted), independent of the machine's load. ratios: of ``ms``;
    keys ending ``_min`` / ``_cpu`` / ``_gflops``: of those.
    """

    ms: dict[str, float]
    min_ms: dict[str, float]
    cpu_ms: dict[str, float]
    gflops: dict[str, float]
    ratios: dict[str, float]
    grasp_rois: int
    settings: BenchSettings
    runs_ms: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Flat JSON object: ``roigd``, ``faster-rcnn``, ``fcgn``, ``cascade`` (ms), ``ratios``, ..."""
        s, config = self.settings, self.settings.model_config()
        return {**self.ms, "ratios": self.ratios, "min_ms": self.min_ms, "cpu_ms": self.cpu_ms,
                "gflops": self.gflops, "grasp_rois": self.grasp_rois, "size": f"{s.width}x{s.height}",
                "network_input": f"min {config.min_size} / max {config.max_size}", "backbone": config.backbone,
                "object_head": config.object_head, "proposals": config.rpn_post_nms_top_n_test,
                "grasp_head_channels": config.grasp_head_channels,
                "fcgn_grasp_head_channels": self.settings.model_config_for("fcgn").grasp_head_channels,
                "grasp_fine": s.grasp_fine, "grasp_finer": s.grasp_finer, "grasp_grid": s.grasp_grid,
                "norm_layer": config.resolved_norm_layer,
                "objects": s.objects, "threads": s.threads, "runs": s.runs, "fold_batch_norm": s.fold_batch_norm,
                "runs_ms": self.runs_ms}


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with ``threads`` torch intra-op threads, then restore the previous count."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def run_benchmark(settings: BenchSettings, progress: Callable[[], None] | None = None) -> BenchResult:
    """Time every model of ``MODEL_KINDS`` on the same random input.

    ``progress`` is called after each round (``warmup + runs`` rounds).

    Runs are interleaved (one call of each model per round) so that load from
    other processes on a shared machine spreads over all models alike.
    """
    with torch_threads(settings.threads):
        image = torch.from_numpy(settings.random_image()).permute(2, 0, 1).float() / 255.0
        models = _build_models(settings)
        gflops = {kind: _count_gflops(model, image) for kind, model in models.items()}
        counter = _RoiCounter(models["roigd"].grasp_head)
        wall: dict[str, list[float]] = {kind: [] for kind in models}
        cpu: dict[str, list[float]] = {kind: [] for kind in models}
        with torch.inference_mode():
            for round_index in range(settings.warmup + settings.runs):
                for kind, model in models.items():
                    wall_ms, cpu_ms = _time_call(model, image)
                    if round_index >= settings.warmup:
                        wall[kind].append(wall_ms)
                        cpu[kind].append(cpu_ms)
                if progress is not None:
                    progress()
        grasp_rois = counter.close()
    ms = {kind: statistics.median(values) for kind, values in wall.items()}
    min_ms = {kind: min(values) for kind, values in wall.items()}
    cpu_ms = {kind: statistics.median(values) for kind, values in cpu.items()}
    ratios = {**_ratios(ms, ""), **_ratios(min_ms, "_min"), **_ratios(cpu_ms, "_cpu"),
              **_ratios(gflops, "_gflops")}
    return BenchResult(ms=ms, min_ms=min_ms, cpu_ms=cpu_ms, gflops=gflops, ratios=ratios, grasp_rois=grasp_rois,
                       settings=settings, runs_ms=wall)


def _ratios(ms: dict[str, float], suffix: str) -> dict[str, float]:
    return {f"roigd/faster-rcnn{suffix}": ms["roigd"] / ms["faster-rcnn"],
            f"roigd/cascade{suffix}": ms["roigd"] / ms["cascade"]}


def _build_models(settings: BenchSettings) -> dict[str, nn.Module]:
    """The four networks in eval mode, seeded, from one config (FCGN's grasp head width aside; backbone
    weights not read; frozen batch norm folded with ``settings.fold_batch_norm``)."""
    models = {}
    for kind in MODEL_KINDS:
        torch.manual_seed(settings.seed)
        config = settings.model_config_for(kind)
        models[kind] = build_model(kind, settings.num_classes, config, load_weights=False).eval()
        if settings.fold_batch_norm:
            fold_frozen_batch_norm(models[kind])
    return models


def _count_gflops(model: nn.Module, image: torch.Tensor) -> float:
    """Floating-point operations (1e9) of one call on one image."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model([image])
    return counter.get_total_flops() / 1e9


def _time_call(model: nn.Module, image: torch.Tensor) -> tuple[float, float]:
    """Wall-clock and process-CPU milliseconds of one call on one image."""
    start, start_cpu = time.perf_counter(), time.process_time()
    model([image])
    return 1000.0 * (time.perf_counter() - start), 1000.0 * (time.process_time() - start_cpu)


class _RoiCounter:
    """Records the ROI count of the last call of a module (its input's first dimension)."""

    def __init__(self, module: nn.Module) -> None:
        self.last = 0
        self._handle = module.register_forward_pre_hook(self._hook)

    def _hook(self, _module: nn.Module, inputs: tuple) -> None:
        self.last = int(inputs[0].shape[0])

    def close(self) -> int:
        self._handle.remove()
        return self.last


def time_detector(detector, image: np.ndarray, runs: int, warmup: int, threads: int) -> dict:
    """Wall-clock milliseconds of ``detector(image)`` (a ``roigd.Detector``, real weights).

    image: (H, W, 3) uint8. Returns ``ms`` (median), ``min_ms``, ``objects``
    (found in the last call), ``size`` ("WxH"), ``runs``.
    """
    times, found = [], 0
    with torch_threads(threads):
        for round_index in range(warmup + runs):
            start = time.perf_counter()
            result = detector(image)
            if round_index >= warmup:
                times.append(1000.0 * (time.perf_counter() - start))
            found = len(result.objects)
    return {"ms": statistics.median(times), "min_ms": min(times), "objects": found,
            "size": f"{image.shape[1]}x{image.shape[0]}", "runs": runs}
