"""A run folder: what identifies a run, where its files go, and the checks that
keep two different runs from writing into one folder.

Layout of ``RUN/``::

    run.json        the RunSpec (model kind and config, train config, label map, data)
    log.csv         one row per logged step (see roigd.train.history)
    curves.png      loss and validation curves
    latest.pt       the newest checkpoint
    best.pt         the checkpoint with the best validation metric
    averaged.pt     with ``--average-from``: the mean of the weights so far (shipped form)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.fileio import atomic_write_text
from roigd.model.config import GRASP_BRANCHES, ModelConfig
from roigd.train.config import TRAIN_ONLY_KINDS, TrainConfig

RUN_FILE = "run.json"

RESUMABLE_CHANGES = ("steps", "epochs", "val_every", "val_max_images", "val_score", "checkpoint_every",
                     "log_every", "workers")
"""Train-config fields a resumed run may change (they do not change the steps already done; a new ``steps``
or ``epochs`` gives the steps left the schedule of the new total)."""


@dataclass(frozen=True)
class RunSpec:
    """What a run trains and on what.

    model_kind: ``roigd``, ``fcgn``, ``faster-rcnn`` or ``cascade``.
    data: plain description of the data (``format``, ``root``: one folder or
        a list, ``split``, ``val_split``); ``root`` may change between a run
        and its resume.
    init: checkpoint whose network weights the run started from (fine-tuning),
        or None for weights from the seed (and the backbone's ``weights``).

    Raises UsageError when the train config's ``train_only`` names a part the
    network does not have (checked here, before the run folder is written).
    """

    model_kind: str
    model_config: ModelConfig
    train_config: TrainConfig
    label_map: LabelMap
    data: dict[str, Any]
    init: str | None = None

    def __post_init__(self) -> None:
        part = self.train_config.train_only
        if part is not None and self.model_kind not in TRAIN_ONLY_KINDS[part]:
            raise UsageError(f"--train-only {part} needs a {' or '.join(TRAIN_ONLY_KINDS[part])} network, "
                             f"not {self.model_kind}")
        if self.model_config.grasp_distill_weight > 0 and (self.model_kind != "roigd" or self.init is None):
            raise UsageError("--grasp-distill-weight distils the grasp head of the --init checkpoint into a roigd "
                             "network: it needs --init and --model roigd")
        for branch in GRASP_BRANCHES:
            if getattr(self.model_config, branch.field) and self.model_config.grasp_distill_weight > 0:
                raise UsageError(f"--grasp-distill-weight with {branch.option} is not supported: the teacher's head "
                                 f"sees no {branch.input}")
        if self.model_config.grasp_distill_flips and not self.model_config.grasp_distill_weight > 0:
            raise UsageError("--grasp-distill-flips averages the teacher of --grasp-distill-weight over views: "
                             "it needs --grasp-distill-weight > 0")

    def to_dict(self) -> dict[str, Any]:
        return {"model_kind": self.model_kind, "model_config": self.model_config.to_dict(),
                "train_config": self.train_config.to_dict(), "label_map": self.label_map.to_dict(),
                "data": dict(self.data), "init": self.init}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunSpec":
        return cls(model_kind=data["model_kind"], model_config=ModelConfig.from_dict(data["model_config"]),
                   train_config=TrainConfig.from_dict(data["train_config"]),
                   label_map=LabelMap.from_dict(data["label_map"]), data=dict(data["data"]),
                   init=data.get("init"))


@dataclass(frozen=True)
class RunPaths:
    """The files of a run folder."""

    root: Path

    @property
    def spec(self) -> Path:
        return self.root / RUN_FILE

    @property
    def log(self) -> Path:
        return self.root / "log.csv"

    @property
    def curves(self) -> Path:
        return self.root / "curves.png"

    @property
    def latest(self) -> Path:
        return self.root / "latest.pt"

    @property
    def best(self) -> Path:
        return self.root / "best.pt"

    @property
    def averaged(self) -> Path:
        return self.root / "averaged.pt"


def read_spec(paths: RunPaths) -> RunSpec:
    """The RunSpec stored in a run folder; DataError if it is unreadable."""
    try:
        return RunSpec.from_dict(json.loads(paths.spec.read_text(encoding="utf-8")))
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, UsageError) as exc:
        raise DataError(paths.spec, f"not a readable run description: {exc}") from None


def write_spec(paths: RunPaths, spec: RunSpec) -> None:
    atomic_write_text(paths.spec, json.dumps(spec.to_dict(), indent=2) + "\n")


def _differences(old: RunSpec, new: RunSpec) -> list[str]:
    diffs = []
    if old.model_kind != new.model_kind:
        diffs.append(f"model {old.model_kind} -> {new.model_kind}")
    for name, a, b in (("model config", old.model_config.to_dict(), new.model_config.to_dict()),
                       ("train config", old.train_config.to_dict(), new.train_config.to_dict()),
                       ("label map", old.label_map.to_dict(), new.label_map.to_dict()),
                       ("data", {k: v for k, v in old.data.items() if k != "root"},
                        {k: v for k, v in new.data.items() if k != "root"})):
        skip = RESUMABLE_CHANGES if name == "train config" else ()
        keys = [k for k in sorted(set(a) | set(b)) if k not in skip and a.get(k) != b.get(k)]
        diffs += [f"{name} {k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys]
    return diffs


def prepare_run_dir(paths: RunPaths, spec: RunSpec, resume: bool) -> None:
    """Check that ``spec`` may use the folder, and record it there.

    Without ``resume`` the folder must be new or empty. With ``resume`` a
    folder holding a run must hold this run (fields in RESUMABLE_CHANGES may
    differ); an empty or missing folder starts a new run.
    """
    existing = paths.spec.is_file()
    if existing and not resume:
        raise UsageError(f"{paths.root} already holds a training run; pass --resume to continue it, "
                         "or choose another --out")
    if not existing and paths.root.is_dir() and any(paths.root.iterdir()):
        raise UsageError(f"{paths.root} is not empty and holds no roigd run; choose another --out")
    if existing:
        diffs = _differences(read_spec(paths), spec)
        if diffs:
            raise UsageError(f"{paths.root} holds a different run ({'; '.join(diffs[:4])}); "
                             "resume it with its own settings, or choose another --out")
    paths.root.mkdir(parents=True, exist_ok=True)
    write_spec(paths, spec)
