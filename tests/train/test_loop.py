"""The training loop: files it writes, exact resume, run-folder checks, checkpoints."""

from __future__ import annotations

import csv
from fractions import Fraction

import pytest
import torch

from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.model.factory import build_model
from roigd.train.checkpoint import load_checkpoint, load_model, save_checkpoint
from roigd.train.config import TRAIN_ONLY_PARTS, TrainConfig
from roigd.train.loop import TrainOptions, train
from roigd.train.run_dir import RunSpec

from .conftest import tiny_model_config

QUIET = TrainOptions(progress=False)


def _spec(dataset, kind="roigd", model_config=None, **train_changes) -> RunSpec:
    base = dict(steps=4, batch_size=2, warmup_steps=1, val_every=2, checkpoint_every=2, log_every=1,
                val_max_images=2, lr=0.01, seed=3)
    base.update(train_changes)
    return RunSpec(kind, model_config or tiny_model_config(), TrainConfig(**base), LabelMap.from_dataset(dataset),
                   {"format": "vmrd", "root": "tiny", "split": "trainval", "val_split": "test"})


def _weights(path):
    return load_checkpoint(path).model


def _assert_same_weights(a: dict, b: dict, atol: float = 0.0) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.allclose(a[key].double(), b[key].double(), atol=atol, rtol=0), key


def test_tiny_run_writes_log_curves_and_checkpoints(tiny_train, tiny_test, tmp_path):
    result = train(_spec(tiny_train), tiny_train, tiny_test, tmp_path / "run", QUIET)
    run = tmp_path / "run"
    assert result.step == 4 and result.total_steps == 4 and result.images_per_s > 0
    with (run / "log.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert {"lr", "images_per_s", "loss", "loss_grasp_cls", "val_loss", "val_grasp_accuracy"} <= set(rows[0])
    assert rows[1]["val_loss"] != "" and rows[0]["val_loss"] == ""
    assert (run / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("latest.pt", "best.pt"):
        raw = torch.load(run / name, weights_only=True)
        assert raw["format"] == "roigd-checkpoint" and raw["model_kind"] == "roigd"
    assert torch.load(run / "latest.pt", weights_only=True)["step"] == 4
    loaded = load_model(run / "latest.pt")
    assert loaded.label_map.names == ("blue", "red") and not loaded.model.training


@pytest.mark.parametrize("train_only", [None, "grasp-head", "detector"])
def test_resume_gives_the_weights_of_an_uninterrupted_run(tiny_train, tmp_path, train_only):
    spec = _spec(tiny_train, val_every=0, steps=4, train_only=train_only)
    train(spec, tiny_train, None, tmp_path / "full", QUIET)
    stopped = train(spec, tiny_train, None, tmp_path / "cut", TrainOptions(progress=False, stop_after=2))
    assert stopped.step == 2 and load_checkpoint(tmp_path / "cut" / "latest.pt").step == 2
    resumed = train(spec, tiny_train, None, tmp_path / "cut", TrainOptions(progress=False, resume=True))
    assert resumed.step == 4
    _assert_same_weights(_weights(tmp_path / "full" / "latest.pt"), _weights(tmp_path / "cut" / "latest.pt"))
    with (tmp_path / "cut" / "log.csv").open() as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [1, 2, 3, 4]


def test_same_seed_same_model_other_seed_other_model(tiny_train, tmp_path):
    spec = _spec(tiny_train, val_every=0, steps=2)
    train(spec, tiny_train, None, tmp_path / "a", QUIET)
    train(spec, tiny_train, None, tmp_path / "b", QUIET)
    _assert_same_weights(_weights(tmp_path / "a" / "latest.pt"), _weights(tmp_path / "b" / "latest.pt"))
    other = _spec(tiny_train, val_every=0, steps=2, seed=4)
    train(other, tiny_train, None, tmp_path / "c", QUIET)
    a, c = _weights(tmp_path / "a" / "latest.pt"), _weights(tmp_path / "c" / "latest.pt")
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_a_folder_holding_a_run_needs_resume_and_the_same_run(tiny_train, tmp_path):
    spec = _spec(tiny_train, val_every=0, steps=1)
    train(spec, tiny_train, None, tmp_path / "run", QUIET)
    with pytest.raises(UsageError, match="--resume"):
        train(spec, tiny_train, None, tmp_path / "run", QUIET)
    with pytest.raises(UsageError, match="different run"):
        train(_spec(tiny_train, val_every=0, steps=1, lr=0.5), tiny_train, None, tmp_path / "run",
              TrainOptions(progress=False, resume=True))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="not empty"):
        train(spec, tiny_train, None, tmp_path / "other", QUIET)


def test_corrupt_or_foreign_checkpoints_are_data_errors(tiny_train, tmp_path):
    train(_spec(tiny_train, val_every=0, steps=1), tiny_train, None, tmp_path / "run", QUIET)
    good = (tmp_path / "run" / "latest.pt").read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good[: len(good) // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "roigd-checkpoint", "value": Fraction(1, 3)}, pickled)  # a class, not a plain value
    for path, message in ((truncated, "truncated or corrupt"), (garbage, "not a torch.save file, or truncated"),
                          (foreign, "not a roigd checkpoint"), (tmp_path / "missing.pt", "no such"),
                          (pickled, "holds pickled Python objects, which roigd does not load")):
        with pytest.raises(DataError, match=message) as info:
            load_checkpoint(path)
        assert str(path) in str(info.value)
        assert "\n" not in str(info.value) and "weights_only` set to `False" not in str(info.value)


def test_checkpoint_round_trip_keeps_everything(tiny_train, tmp_path):
    train(_spec(tiny_train, val_every=0, steps=1), tiny_train, None, tmp_path / "run", QUIET)
    ckpt = load_checkpoint(tmp_path / "run" / "latest.pt")
    save_checkpoint(tmp_path / "copy.pt", ckpt)
    again = load_checkpoint(tmp_path / "copy.pt")
    assert again.step == ckpt.step and again.model_config == ckpt.model_config
    _assert_same_weights(again.model, ckpt.model)
    assert again.optimizer["param_groups"][0]["lr"] == ckpt.optimizer["param_groups"][0]["lr"]


def test_export_drops_training_state_and_keeps_outputs(tiny_train, tiny_test, tmp_path):
    from roigd.cli.main import main

    train(_spec(tiny_train, val_every=0, steps=1), tiny_train, None, tmp_path / "run", QUIET)
    assert main(["export", str(tmp_path / "run" / "latest.pt"), str(tmp_path / "slim.pt")]) == 0
    slim, full = load_checkpoint(tmp_path / "slim.pt"), load_checkpoint(tmp_path / "run" / "latest.pt")
    assert slim.optimizer is None and slim.rng is None and full.optimizer is not None
    assert (tmp_path / "slim.pt").stat().st_size < (tmp_path / "run" / "latest.pt").stat().st_size
    _assert_same_weights(slim.model, full.model)
    image = [torch.rand(3, 64, 80)]
    with torch.no_grad():
        a = load_model(tmp_path / "slim.pt").model(image)[0]
        b = load_model(tmp_path / "run" / "latest.pt").model(image)[0]
    assert torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["grasps"], b["grasps"])


@pytest.mark.parametrize("kind", ["fcgn", "faster-rcnn", "cascade"])
def test_baselines_train_and_load(tiny_train, tiny_test, tmp_path, kind):
    spec = _spec(tiny_train, kind=kind, steps=1, val_every=1, checkpoint_every=1)
    train(spec, tiny_train, tiny_test, tmp_path / kind, QUIET)
    loaded = load_model(tmp_path / kind / "latest.pt")
    assert loaded.kind == kind
    # a detector without grasps is kept by its object mAP, not by its (always zero) mAP with grasp
    best = load_checkpoint(tmp_path / kind / "best.pt").metrics["best_name"]
    assert best == {"fcgn": "val_grasp_accuracy", "faster-rcnn": "val_map_object", "cascade": "val_map_grasp"}[kind]


def test_a_resume_may_lengthen_the_run(tiny_train, tmp_path):
    train(_spec(tiny_train, val_every=0, steps=2, lr_schedule="cosine"), tiny_train, None, tmp_path / "run", QUIET)
    longer = _spec(tiny_train, val_every=0, steps=4, lr_schedule="cosine")
    result = train(longer, tiny_train, None, tmp_path / "run", TrainOptions(progress=False, resume=True))
    assert result.step == 4 and result.total_steps == 4
    ckpt = load_checkpoint(tmp_path / "run" / "latest.pt")
    assert ckpt.optimizer["param_groups"][0]["lr"] == pytest.approx(0.0, abs=1e-12)


def test_data_loading_workers_do_not_change_the_result(tiny_train, tmp_path):
    train(_spec(tiny_train, val_every=0, steps=2), tiny_train, None, tmp_path / "main", QUIET)
    train(_spec(tiny_train, val_every=0, steps=2, workers=1), tiny_train, None, tmp_path / "worker", QUIET)
    _assert_same_weights(_weights(tmp_path / "main" / "latest.pt"), _weights(tmp_path / "worker" / "latest.pt"))


@pytest.mark.parametrize(("kind", "part", "learners"), [
    ("roigd", "grasp-head", ("grasp_head.",)), ("fcgn", "grasp-head", ("grasp_head.",)),
    ("roigd", "detector", ("rpn.", "roi_heads.")), ("faster-rcnn", "detector", ("rpn.", "roi_heads.")),
    ("roigd", "object-head", ("roi_heads.",)), ("faster-rcnn", "object-head", ("roi_heads.",))])
def test_train_only_a_part_leaves_the_rest_as_it_started(tiny_train, tmp_path, kind, part, learners):
    spec = _spec(tiny_train, kind=kind, val_every=0, steps=2, train_only=part)
    train(spec, tiny_train, None, tmp_path / "run", QUIET)
    torch.manual_seed(spec.train_config.seed)
    start = build_model(kind, spec.label_map.num_classes, spec.model_config).state_dict()
    after = _weights(tmp_path / "run" / "latest.pt")
    moved = {key for key in start if not torch.equal(start[key], after[key])}
    assert moved and all(key.startswith(learners) for key in moved)
    assert all(any(key.startswith(prefix) for key in moved) for prefix in learners)  # each learning part moved


@pytest.mark.parametrize("part", ["grasp-head", "detector", "object-head"])
def test_train_only_keeps_the_batch_norm_statistics_of_the_parts_that_do_not_learn(tiny_train, tmp_path, part):
    config = tiny_model_config(norm_layer="bn")  # running statistics move in train mode
    torch.manual_seed(3)
    start = build_model("roigd", 2, config).state_dict()
    moved = {}
    for name, only in (("all", None), ("part", part)):
        spec = _spec(tiny_train, model_config=config, val_every=2, steps=2, train_only=only)
        train(spec, tiny_train, tiny_train, tmp_path / name, QUIET)  # validation between steps sets eval and back
        after = _weights(tmp_path / name / "latest.pt")
        moved[name] = {key for key in start if "running_" in key and not torch.equal(start[key], after[key])}
    assert any(key.startswith("backbone.") for key in moved["all"])  # the check can fail
    assert all(key.split(".")[0] in TRAIN_ONLY_PARTS[part] for key in moved["part"])  # the grasp head's move


@pytest.mark.parametrize(("part", "kinds"), [("grasp-head", ("faster-rcnn", "cascade")),
                                             ("detector", ("fcgn", "cascade")),
                                             ("object-head", ("fcgn", "cascade"))])
def test_train_only_needs_a_network_with_that_part(tiny_train, tmp_path, part, kinds):
    for kind in kinds:
        with pytest.raises(UsageError, match=f"--train-only {part} needs"):
            train(_spec(tiny_train, kind=kind, val_every=0, train_only=part), tiny_train, None,
                  tmp_path / "run", QUIET)
        assert not (tmp_path / "run").exists()  # refused before the run folder is written
    with pytest.raises(UsageError, match="train_only"):
        TrainConfig(train_only="backbone")
