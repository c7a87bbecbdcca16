"""``roigd train`` and ``roigd eval`` end to end, ``roigd score`` agreeing, and DDP under torchrun."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import roigd
from roigd.cli.args import parse_test_flips
from roigd.cli.main import main
from roigd.errors import UsageError
from roigd.evaluation.predictions import read_predictions
from roigd.model.config import ModelConfig
from roigd.model.factory import build_model
from roigd.train import evaluate as evaluate_module
from roigd.train import session as session_module
from roigd.train.checkpoint import load_checkpoint
from roigd.train.evaluate import resolve_checkpoint

from .conftest import write_tiny_vmrd
from .test_combine import _save

TINY = ["--min-size", "64", "--max-size", "96", "--batch-size", "2", "--log-every", "1", "--seed", "1",
        "--lr", "0.02", "--warmup-steps", "1", "--checkpoint-every", "2"]


def _train_args(data, out, steps=2, *extra):
    return ["train", "--data", str(data), "--format", "vmrd", "--model", "roigd", "--out", str(out),
            "--preset", "synth", "--steps", str(steps), *TINY, *extra]


def _json_of(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def trained_run(tiny_vmrd, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    torch.set_num_threads(1)
    assert main(_train_args(tiny_vmrd, out, 2, "--val-split", "test", "--val-every", "2", "--json")) == 0
    return out


def test_train_cli_writes_a_run_and_refuses_to_overwrite_it(trained_run, tiny_vmrd, capsys):
    for name in ("run.json", "log.csv", "curves.png", "latest.pt", "best.pt"):
        assert (trained_run / name).is_file(), name
    assert load_checkpoint(trained_run / "latest.pt").step == 2
    capsys.readouterr()
    assert main(_train_args(tiny_vmrd, trained_run, 2)) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(_train_args(tiny_vmrd, trained_run, 2, "--resume", "--lr", "0.5")) == 2
    assert "different run" in capsys.readouterr().err


def test_eval_predictions_score_the_same_with_roigd_score(trained_run, tiny_vmrd, tmp_path, capsys):
    preds = tmp_path / "preds.json"
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(trained_run / "latest.pt"), "--data", str(tiny_vmrd),
                 "--format", "vmrd", "--split", "test", "--predictions", str(preds), "--json"]) == 0
    from_eval = _json_of(capsys)
    checks = from_eval.pop("checks")
    assert checks == {"min_grasp_height": None, "max_blockage": None, "opening_margin": None,
                      "test_flips": [], "box_test_flips": [], "test_rois": 1, "grasp_roi": "proposal"}
    written = json.loads(preds.read_text())
    assert sorted(i["image"] for i in written["images"]) == ["0006", "0007", "0008"]
    assert main(["score", "--data", str(tiny_vmrd), "--format", "vmrd", "--split", "test",
                 "--predictions", str(preds), "--json"]) == 0
    scored = _json_of(capsys)
    checkpoint = trained_run / "latest.pt"
    step = load_checkpoint(checkpoint).step
    assert scored.pop("made_by") == {"command": "roigd eval", "model": "roigd", "step": step,
                                     "checkpoint": str(checkpoint), "checks": checks, "roigd": roigd.__version__}
    assert scored == from_eval
    assert {"grasp_accuracy", "map_grasp", "map_object", "per_image", "images"} <= set(from_eval)
    for image in written["images"]:
        scores = [d["score"] for d in image["detections"]]
        assert scores == sorted(scores, reverse=True)
        assert all(d["label"] in ("blue", "red") for d in image["detections"])


def test_eval_prints_a_table(trained_run, tiny_vmrd, capsys):
    assert main(["eval", "--checkpoint", str(trained_run / "latest.pt"), "--data", str(tiny_vmrd),
                 "--format", "vmrd", "--batch-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "mAP with grasp" in out
    assert ("grasp checks: reach check off, finger-room check off, test-time flips off, object flips off, "
            "ROI votes off, grasp ROI proposal") in out


def _eval_with(option: str, values: tuple[str, str], run, data, tmp_path, capsys) -> tuple[dict, dict, dict, dict]:
    """``roigd eval --json`` of ``run`` with ``option`` at each of two values: their JSON and predictions, and
    a check that the objects (scores, object mAP) are the same in both."""
    runs = []
    for k, value in enumerate(values):
        preds = tmp_path / f"{option.strip('-')}-{k}.json"
        assert main(["eval", "--checkpoint", str(run / "latest.pt"), "--data", str(data), "--format", "vmrd",
                     "--split", "test", option, value, "--predictions", str(preds), "--json"]) == 0
        runs.append((_json_of(capsys), read_predictions(preds)))
    (first, plain), (second, other) = runs
    assert first["map_object"] == second["map_object"]
    assert [d.score for p in plain.values() for d in p.detections] == \
        [d.score for p in other.values() for d in p.detections]
    return first, plain, second, other


def test_eval_with_test_flips_changes_grasps_not_objects(trained_run, tiny_vmrd, tmp_path, capsys):
    _, plain, result, flipped = _eval_with("--test-flips", ("none", "h,vt"), trained_run, tiny_vmrd, tmp_path, capsys)
    assert result["checks"]["test_flips"] == ["h", "vt"]
    assert any(not np.array_equal(a.grasps, b.grasps) for image in plain
               for a, b in zip(plain[image].detections, flipped[image].detections))
    with pytest.raises(SystemExit) as refused:
        main(["eval", "--data", str(tiny_vmrd), "--format", "vmrd", "--test-flips", "h,x"])
    assert refused.value.code == 2 and "--test-flips" in capsys.readouterr().err


def test_eval_with_roi_votes_reorders_grasps_and_keeps_objects(trained_run, tiny_vmrd, tmp_path, capsys):
    one, plain, three, voted = _eval_with("--test-rois", ("1", "3"), trained_run, tiny_vmrd, tmp_path, capsys)
    assert three["checks"]["test_rois"] == 3 and one["checks"]["test_rois"] == 1
    assert any(not np.array_equal(a.grasp_scores, b.grasp_scores) for image in plain
               for a, b in zip(plain[image].detections, voted[image].detections))
    _refused_bad_and_for_fcgn("--test-rois", "0", "2", "ROI votes (--test-rois) are", tiny_vmrd, tmp_path, capsys)


def test_eval_with_the_grasp_head_on_the_refined_box(trained_run, tiny_vmrd, tmp_path, capsys):
    proposal, plain, box, boxed = _eval_with("--grasp-roi", ("proposal", "box"), trained_run, tiny_vmrd, tmp_path,
                                             capsys)
    assert proposal["checks"]["grasp_roi"] == "proposal" and box["checks"]["grasp_roi"] == "box"
    assert any(not np.array_equal(a.grasps, b.grasps) for image in plain
               for a, b in zip(plain[image].detections, boxed[image].detections))
    _refused_bad_and_for_fcgn("--grasp-roi", "image", "box", "the refined box (--grasp-roi box) is", tiny_vmrd,
                              tmp_path, capsys)


def _refused_bad_and_for_fcgn(option: str, bad: str, good: str, what: str, data, tmp_path, capsys) -> None:
    """``roigd eval`` refuses ``option bad`` (exit 2, naming the option) and ``option good`` on an FCGN checkpoint
    (exit 2: ``what`` for ROI-GD's grasp head only)."""
    with pytest.raises(SystemExit) as refused:
        main(["eval", "--data", str(data), "--format", "vmrd", option, bad])
    assert refused.value.code == 2 and option in capsys.readouterr().err
    fcgn = _save(tmp_path / "fcgn.pt", "fcgn", 0, 1)
    assert main(["eval", "--checkpoint", str(fcgn), "--data", str(data), "--format", "vmrd", option, good]) == 2
    assert f"{what} for ROI-GD's grasp head; this is a fcgn model" in capsys.readouterr().err


def test_test_flips_names() -> None:
    assert parse_test_flips("none") == ()
    assert parse_test_flips("mirrors") == ("h", "v", "hv")
    assert parse_test_flips("all") == ("h", "v", "hv", "t", "ht", "vt", "hvt")
    assert parse_test_flips("t, hv") == ("t", "hv")
    for bad in ("h,h", "th", "mirror", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="expected none, mirrors, all"):
            parse_test_flips(bad)


def test_no_checkpoint_and_no_default_is_a_usage_error(tmp_path, monkeypatch, tiny_vmrd, capsys):
    monkeypatch.setattr(evaluate_module, "DEFAULT_CHECKPOINT", tmp_path / "default.pt")
    with pytest.raises(UsageError, match="no --checkpoint"):
        resolve_checkpoint(None)
    assert resolve_checkpoint(tmp_path / "x.pt") == tmp_path / "x.pt"
    assert main(["eval", "--data", str(tiny_vmrd), "--format", "vmrd"]) == 2
    assert "no --checkpoint given" in capsys.readouterr().err


def _bad_grasp_line(data):
    """Break the grasps file of the test split's last image; the error the reader must give."""
    last = data / "Grasps" / "0008.txt"
    lines = last.read_text().splitlines()
    last.write_text("\n".join([lines[0], "1 2 three 4 5 6 7 8 1", *lines[1:]]) + "\n")
    return f"{last}:2: 'three' is not a number"


def _missing_image(data):
    """Remove the test split's last image (its XML has a size, so its annotation reads without it)."""
    image = data / "JPEGImages" / "0008.jpg"
    image.unlink()
    return f"{image}: no such file"


@pytest.mark.parametrize("breaks", [_bad_grasp_line, _missing_image])
def test_eval_refuses_bad_input_before_the_model_runs(trained_run, tmp_path, monkeypatch, capsys, breaks):
    data = write_tiny_vmrd(tmp_path / "data")
    message = breaks(data)

    def no_model(*args, **kwargs):
        raise AssertionError("the model ran before the annotations and images were checked")

    monkeypatch.setattr(evaluate_module, "predict", no_model)
    assert main(["eval", "--checkpoint", str(trained_run / "latest.pt"), "--data", str(data), "--format", "vmrd",
                 "--split", "test"]) == 2
    assert message in capsys.readouterr().err


def test_train_refuses_a_missing_image_before_the_first_step(tmp_path, monkeypatch, capsys):
    data = write_tiny_vmrd(tmp_path / "data")
    image = data / "JPEGImages" / "0003.jpg"  # a training image

    def no_training(*args, **kwargs):
        raise AssertionError("training began before the images were looked for")

    monkeypatch.setattr(session_module, "train", no_training)
    image.unlink()
    assert main(_train_args(data, tmp_path / "run")) == 2
    assert f"{image}: no such file" in capsys.readouterr().err
    assert not (tmp_path / "run" / "latest.pt").exists()


def test_two_process_ddp_matches_one_process(tiny_vmrd, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    ddp = tmp_path / "ddp"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "roigd.cli.main", "train", *_train_args(tiny_vmrd, ddp, 3)[1:], "--no-val-score"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    single = tmp_path / "single"
    assert main(_train_args(tiny_vmrd, single, 3, "--micro-batch", "1")) == 0
    a = load_checkpoint(ddp / "latest.pt")
    b = load_checkpoint(single / "latest.pt")
    assert a.step == b.step == 3
    torch.manual_seed(1)
    initial = build_model("roigd", 2, ModelConfig.from_dict(a.model_config)).state_dict()
    moved = max(float((a.model[k].double() - initial[k].double()).abs().max()) for k in a.model)
    assert moved > 1e-3
    for key in a.model:
        assert torch.allclose(a.model[key].double(), b.model[key].double(), atol=1e-6, rtol=0), key


def test_resume_from_the_command_line_uses_the_stored_settings(tiny_vmrd, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_args(tiny_vmrd, out, 1)) == 0
    assert main(["train", "--data", str(tiny_vmrd), "--format", "vmrd", "--out", str(out), "--resume",
                 "--steps", "2", "--json"]) == 0
    summary = _json_of(capsys)
    assert summary["step"] == 2 and summary["total_steps"] == 2


def test_single_object_eval_scores_like_roigd_score(tmp_path, capsys):
    data = write_tiny_vmrd(tmp_path / "single", n_train=4, n_test=2, single=True)
    out = tmp_path / "run"
    assert main(_train_args(data, out, 1, "--agnostic-labels")) == 0
    preds = tmp_path / "preds.json"
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(out / "latest.pt"), "--data", str(data), "--format", "vmrd",
                 "--predictions", str(preds), "--json"]) == 0
    from_eval = _json_of(capsys)
    checks = from_eval.pop("checks")
    assert checks["max_blockage"] is None
    assert set(from_eval) == {"grasp_accuracy", "per_image", "images"}
    assert all("label" not in d and "box" not in d
               for image in json.loads(preds.read_text())["images"] for d in image["detections"])
    assert main(["score", "--data", str(data), "--format", "vmrd", "--split", "test",
                 "--predictions", str(preds), "--json"]) == 0
    scored = _json_of(capsys)
    assert scored.pop("made_by")["checks"] == checks
    assert scored == from_eval


def test_eval_of_a_multi_class_model_on_jacquard_scores_grasps_only(shared_data, tiny_checkpoint, tmp_path,
                                                                     capsys):
    """The paper's single-object measure: the best grasp of the top ROI; the model's classes are not scored."""
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt", names=("ball", "mug"), input_mode="rgd")
    preds = tmp_path / "jacquard.json"
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(checkpoint), "--data", str(shared_data / "jacquard-samples"),
                 "--format", "jacquard", "--split", "all", "--predictions", str(preds), "--json"]) == 0
    result = _json_of(capsys)
    checks = result.pop("checks")
    assert checks["min_grasp_height"] is None
    assert set(result) == {"grasp_accuracy", "per_image", "images"} and result["images"] == 48
    written = json.loads(preds.read_text())
    detections = [d for image in written["images"] for d in image["detections"]]
    assert detections and all("label" not in d and "box" not in d for d in detections)
    assert main(["score", "--data", str(shared_data / "jacquard-samples"), "--format", "jacquard",
                 "--split", "all", "--predictions", str(preds), "--json"]) == 0
    scored = _json_of(capsys)
    assert scored.pop("made_by")["checks"] == checks
    assert scored == result
