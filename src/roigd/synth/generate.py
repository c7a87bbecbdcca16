"""The generation driver: scenes in worker processes, each from its own seed.

Scene ``i`` of a run with seed ``S`` draws everything from
``numpy.random.default_rng(SeedSequence([S, i]))`` in a freshly reset
pybullet world, so its files do not depend on ``workers`` or on which worker
built it. The train/test split is drawn from ``[S, "split"]``.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from roigd import __version__
from roigd.errors import UsageError
from roigd.geometry import box_iou
from roigd.synth.grasps import LabelConfig, label_grasps
from roigd.synth.objects import CATEGORIES
from roigd.synth.scene import OVERLAP_LEVELS, SceneConfig, build_scene, connect, render
from roigd.synth.workers import run_tasks
from roigd.synth.writer import GENERATOR_VERSION, visible_objects, write_meta, write_scene, write_splits

MAX_OBJECTS = 20
MIN_SIZE = 32
MAX_SIZE = 4096


@dataclass(frozen=True)
class SynthConfig:
    """A generation run.

    scenes: number of scenes. seed: the run's seed. workers: processes.
    test_fraction: share of scenes listed in ``test.txt``.
    scene, labels: scene drawing and grasp labelling settings.
    jpeg_quality: of the written images.
    """

    scenes: int
    seed: int = 0
    workers: int = 1
    test_fraction: float = 0.1
    scene: SceneConfig = field(default_factory=SceneConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    jpeg_quality: int = 95


@dataclass(frozen=True)
class SceneSummary:
    """Counts of one written scene."""

    image_id: str
    objects: int
    grasps: int
    overlapping: bool
    stacked: bool


@dataclass(frozen=True)
class GenerateSummary:
    """What a run wrote."""

    root: Path
    scenes: list[SceneSummary]
    seconds: float

    @property
    def scenes_per_second(self) -> float:
        return len(self.scenes) / self.seconds if self.seconds > 0 else float("inf")


def validate(config: SynthConfig, out: Path) -> None:
    """UsageError for arguments that cannot work (checked before any work starts)."""
    sc = config.scene
    if config.scenes < 1:
        raise UsageError(f"--scenes must be at least 1, got {config.scenes}")
    if config.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {config.workers}")
    if sc.min_objects < 1 or sc.max_objects < sc.min_objects or sc.max_objects > MAX_OBJECTS:
        raise UsageError(f"--objects {sc.min_objects}-{sc.max_objects} is impossible: need "
                         f"1 <= MIN <= MAX <= {MAX_OBJECTS}")
    if not (MIN_SIZE <= sc.width <= MAX_SIZE and MIN_SIZE <= sc.height <= MAX_SIZE):
        raise UsageError(f"--size {sc.width}x{sc.height} is out of range: each side must be "
                         f"{MIN_SIZE}..{MAX_SIZE} pixels")
    if sc.overlap not in OVERLAP_LEVELS:
        raise UsageError(f"--overlap must be one of {', '.join(OVERLAP_LEVELS)}, got {sc.overlap!r}")
    if not 0.0 <= config.test_fraction <= 1.0:
        raise UsageError(f"--test-fraction must be in [0, 1], got {config.test_fraction}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"output folder {out} is a file")
    if out.is_dir() and any(out.iterdir()):
        raise UsageError(f"output folder {out} is not empty; choose a new one")


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of scene ``index`` of a run with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def image_id_of(index: int) -> str:
    return f"{index:06d}"


def test_ids(config: SynthConfig) -> set[str]:
    """Ids of the scenes in the test split (drawn from the seed only)."""
    n_test = int(round(config.scenes * config.test_fraction))
    rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), 0x5EED]))
    return {image_id_of(int(i)) for i in rng.choice(config.scenes, size=n_test, replace=False)}


class _Worker:
    """A pybullet client, kept for many scenes, and the run's texture folder."""

    def __init__(self, texture_dir: Path) -> None:
        self.client = connect()
        self.texture_dir = texture_dir

    def close(self) -> None:
        import pybullet as p

        p.disconnect(self.client)


def make_scene(worker: _Worker, out: Path, index: int, config: SynthConfig) -> SceneSummary:
    """Build, render, label and write scene ``index``."""
    rng = scene_rng(config.seed, index)
    scene = build_scene(worker.client, config.scene, rng, worker.texture_dir)
    rendering = render(scene)
    visible = visible_objects(scene, rendering, config.labels.min_pixels)
    grasps = label_grasps(scene, rendering, visible, rng, config.labels)
    image_id = image_id_of(index)
    sample = write_scene(out, image_id, scene, rendering, visible, grasps, config.jpeg_quality)
    ann = sample.annotation
    iou = box_iou(ann.boxes, ann.boxes)
    np.fill_diagonal(iou, 0.0)
    return SceneSummary(image_id=image_id, objects=len(ann.objects), grasps=int(ann.grasps.shape[0]),
                        overlapping=bool((iou >= 0.1).any()), stacked=any(o.parents for o in ann.objects))


_STATE: dict = {}


def _init_worker(out: str, config: SynthConfig, texture_dir: str) -> None:
    _STATE["worker"] = _Worker(Path(texture_dir))
    _STATE["out"] = Path(out)
    _STATE["config"] = config


def _run_one(index: int) -> SceneSummary:
    return make_scene(_STATE["worker"], _STATE["out"], index, _STATE["config"])


def _close_worker() -> None:
    _STATE["worker"].close()
    _STATE.clear()


def meta_of(config: SynthConfig) -> dict:
    """The ``meta.json`` content of a run."""
    return {
        "generator": "roigd synth",
        "generator_version": GENERATOR_VERSION,
        "roigd_version": __version__,
        "seed": config.seed,
        "scenes": config.scenes,
        "test_fraction": config.test_fraction,
        "scene": asdict(config.scene),
        "labels": asdict(config.labels),
        "categories": list(CATEGORIES),
    }


def generate(out: str | Path, config: SynthConfig, progress: bool = True) -> GenerateSummary:
    """Write ``config.scenes`` scenes into ``out`` (VMRD layout); see the module docstring."""
    import time

    from tqdm import tqdm

    out = Path(out)
    validate(config, out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    bar = tqdm(total=config.scenes, unit="scene", desc="synth", file=sys.stderr, disable=not progress)
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-synth-"))
    try:
        initargs = (str(out), config, str(texture_dir))
        summaries: list[SceneSummary] = run_tasks(config.scenes, config.workers, _init_worker, initargs, _run_one,
                                                  _close_worker, progress=bar.update)
    finally:
        bar.close()
        shutil.rmtree(texture_dir, ignore_errors=True)
    summaries.sort(key=lambda s: s.image_id)
    write_splits(out, [s.image_id for s in summaries], test_ids(config))
    write_meta(out, meta_of(config))
    return GenerateSummary(root=out, scenes=summaries, seconds=time.perf_counter() - start)
