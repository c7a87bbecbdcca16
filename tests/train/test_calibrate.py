"""`roigd calibrate`: the fitted calibration lands in the checkpoint and in the model's grasp scores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import roigd.train.calibrate as calibrate_module
from roigd.cli.main import main
from roigd.data.torch_dataset import GraspTorchDataset
from roigd.data.vmrd import VMRDDataset
from roigd.evaluation.calibration import GraspOutcomes, apply_platt
from roigd.model.grasp_head import calibrate_scores
from roigd.model.inference_options import InferenceOptions
from roigd.train.calibrate import calibrate_checkpoint
from roigd.train.checkpoint import load_checkpoint, load_model
from tests.train.test_combine import _save


def test_calibration_is_written_and_applied(tmp_path, tiny_vmrd, monkeypatch) -> None:
    source = _save(tmp_path / "roigd.pt", "roigd", 0, 3, box_score_thresh=0.0)
    rng = np.random.default_rng(0)
    scores = rng.uniform(0.1, 0.5, 400)
    right = rng.random(400) < apply_platt(scores, (2.0, 1.5))
    seen = {}

    def outcomes(dataset, predictions, ids):
        seen["images"] = sorted(predictions)
        return GraspOutcomes(scores, right, np.arange(400) % 5 == 0, 80)

    monkeypatch.setattr(calibrate_module, "grasp_outcomes", outcomes)
    data = VMRDDataset(tiny_vmrd, split=None)
    ids = data.split_ids("test")
    result = calibrate_checkpoint(source, data, ids, tmp_path / "cal.pt", progress=False)
    assert seen["images"] == sorted(ids)
    a, b = result.calibration
    assert abs(a - 2.0) < 0.5 and abs(b - 1.5) < 0.7
    best = np.arange(400) % 5 == 0
    assert result.best_above_half_before == 0.0
    assert result.best_above_half_after == np.mean(apply_platt(scores[best], (a, b)) > 0.5) > 0
    written = load_checkpoint(tmp_path / "cal.pt")
    assert tuple(written.model_config["grasp_score_calibration"]) == (a, b)
    image = [torch.rand(3, 72, 96)]
    raw, cal = load_model(source).model, load_model(tmp_path / "cal.pt").model
    with torch.no_grad():
        torch.manual_seed(0)
        before = raw(image)[0]
        after = cal(image)[0]
    assert torch.equal(before["boxes"], after["boxes"]) and torch.equal(before["grasps"], after["grasps"])
    torch.testing.assert_close(after["grasp_scores"], calibrate_scores(before["grasp_scores"], (a, b)))


#: (calibrate_checkpoint's option, its value, the config field it writes, the value written as the checkpoint
#: stores it, the CLI option and value, the JSON key and value the CLI reports)
INFERENCE_SETTINGS = [
    ("test_flips", ("h", "v"), "grasp_test_flips", ["h", "v"], ["--test-flips", "h"], "test_flips", ["h"]),
    ("grasp_roi", "box", "grasp_test_roi", "box", ["--grasp-roi", "box"], "grasp_roi", "box"),
]


@pytest.mark.parametrize("argument,value,field,stored,cli,key,reported", INFERENCE_SETTINGS)
def test_calibration_fits_the_scores_of_the_head_as_it_will_run(tmp_path, tiny_vmrd, monkeypatch, capsys, argument,
                                                                value, field, stored, cli, key, reported) -> None:
    # with flips the grasp head's logits are averages over the views, on the refined box they come from another
    # ROI: the fit must see those scores, and the written checkpoint must run with the setting it was fitted for
    source = _save(tmp_path / "roigd.pt", "roigd", 0, 3, box_score_thresh=0.0)
    rng = np.random.default_rng(1)
    scores = rng.uniform(0.1, 0.5, 400)
    right = rng.random(400) < apply_platt(scores, (2.0, 1.5))
    runs = []

    def outcomes(dataset, predictions, ids):
        runs.append(predictions)
        return GraspOutcomes(scores, right, np.arange(400) % 5 == 0, 80)

    monkeypatch.setattr(calibrate_module, "grasp_outcomes", outcomes)
    data = VMRDDataset(tiny_vmrd, split=None)
    ids = data.split_ids("test")
    plain = calibrate_checkpoint(source, data, ids, tmp_path / "plain.pt", progress=False)
    changed = calibrate_checkpoint(source, data, ids, tmp_path / "changed.pt", progress=False,
                                   options=InferenceOptions(**{argument: value}))
    assert (plain.test_flips, plain.grasp_roi) == ((), "proposal") and getattr(changed, argument) == value
    fitted = runs[1][ids[0]].detections
    assert fitted and any(not np.array_equal(a.grasp_scores, b.grasp_scores)
                          for a, b in zip(fitted, runs[0][ids[0]].detections))
    assert load_checkpoint(tmp_path / "changed.pt").model_config[field] == stored
    assert load_checkpoint(tmp_path / "plain.pt").model_config[field] == load_checkpoint(source).model_config[field]
    raw = load_model(source, changes={field: value})
    image = GraspTorchDataset(data.subset(ids[:1]), raw.label_map, raw.config.input_mode, with_targets=False)[0][0]
    with torch.no_grad():
        before = raw.model([image])[0]
        after = load_model(tmp_path / "changed.pt").model([image])[0]
    assert np.allclose(before["grasp_scores"][0].numpy(), fitted[0].grasp_scores, atol=1e-5)
    torch.testing.assert_close(after["grasp_scores"], calibrate_scores(before["grasp_scores"],
                                                                       changed.calibration))
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", *cli, str(tmp_path / "cli.pt"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[key] == reported
    assert load_checkpoint(tmp_path / "cli.pt").model_config[field] == reported


def test_only_roigd_and_enough_grasps(tmp_path, tiny_vmrd, capsys) -> None:
    fcgn = _save(tmp_path / "fcgn.pt", "fcgn", 0, 1)
    args = ["calibrate", "--data", str(tiny_vmrd), "--format", "vmrd", "--split", "test"]
    assert main(args + ["--checkpoint", str(fcgn), str(tmp_path / "out.pt")]) == 2
    assert "or the cascade's grasp threshold; this is a fcgn model" in capsys.readouterr().err
    untrained = _save(tmp_path / "roigd.pt", "roigd", 0, 1)
    assert main(args + ["--checkpoint", str(untrained), str(tmp_path / "out.pt")]) == 2
    assert "calibration needs at least 20 judged grasps" in capsys.readouterr().err
    assert not (tmp_path / "out.pt").exists()
