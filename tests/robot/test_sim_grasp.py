"""The simulated robot experiment: oracle runs succeed, a network run keeps the schema."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from roigd.api import Detector
from roigd.cli.main import main
from roigd.data.torch_dataset import LabelMap
from roigd.errors import UsageError
from roigd.model.config import ModelConfig
from roigd.model.factory import build_model
from roigd.robot.defaults import DEFAULT_MAX_BLOCKAGE, DEFAULT_MIN_HEIGHT, DEFAULT_OPENING_MARGIN
from roigd.robot.sim_grasp import NO_MATCH, SimGraspConfig, sim_grasp
from roigd.synth.objects import CATEGORIES
from roigd.train.checkpoint import Checkpoint, save_checkpoint

pytest.importorskip("pybullet")

SUMMARY_KEYS = {"trials", "prediction_success", "grasp_success"}


def _check_schema(summary: dict, trials: int) -> None:
    assert SUMMARY_KEYS <= set(summary) and summary["trials"] == trials
    assert sum(row["trials"] for row in summary["by_class"].values()) == trials
    assert sum(summary["outcomes"].values()) == trials and len(summary["trial_list"]) == trials
    for row in summary["by_class"].values():
        assert set(row) == SUMMARY_KEYS and 0 <= row["grasp_success"] <= row["trials"]


def test_oracle_single_and_multi_grasp_their_targets():
    single = sim_grasp(SimGraspConfig(scenes="single", trials=2, width=160, height=120, oracle=True, pictures=2),
                       progress=False)
    summary = single.report.to_dict()
    _check_schema(summary, 2)
    assert summary["prediction_success"] == 1.0 and summary["grasp_success"] == 1.0
    assert single.picture.size == (320, 120)
    multi = sim_grasp(SimGraspConfig(scenes="multi", trials=1, width=160, height=120, oracle=True, pictures=0),
                      progress=False).report
    assert multi.trials[0].objects >= 2 and multi.trials[0].predicted
    again = sim_grasp(SimGraspConfig(scenes="single", trials=2, width=160, height=120, oracle=True, pictures=0),
                      progress=False).report
    assert [t.grasp for t in again.trials] == [t.grasp for t in single.report.trials]  # deterministic


def test_untrained_network_run_and_cli(tiny_checkpoint, tmp_path, capsys):
    torch.set_num_threads(1)
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt", CATEGORIES)
    assert main(["sim-grasp", "--trials", "2", "--size", "160x120", "--checkpoint", str(ckpt), "--json",
                 "--picture", str(tmp_path / "trials.png")]) == 0
    summary = json.loads(capsys.readouterr().out)
    _check_schema(summary, 2)
    assert summary["mode"] == "model" and (tmp_path / "trials.png").is_file()
    assert summary["opening_margin"] == DEFAULT_OPENING_MARGIN and summary["min_height"] == DEFAULT_MIN_HEIGHT
    assert summary["max_blockage"] == DEFAULT_MAX_BLOCKAGE
    for trial in summary["trial_list"]:
        assert trial["predicted"] in (True, False) and (trial["grasp"] is None or len(trial["grasp"]) == 5)
    # an untrained model's grasp scores sit near 0.5 or below: with a threshold of 1 nothing passes, so
    # every executed grasp is a flagged fallback, and without the fallback no grasp is chosen at all
    assert main(["sim-grasp", "--trials", "2", "--size", "160x120", "--checkpoint", str(ckpt), "--json",
                 "--min-score", "1.0"]) == 0
    fallback = json.loads(capsys.readouterr().out)
    executed = [t for t in fallback["trial_list"] if t["grasp"] is not None]
    assert fallback["below_threshold"] == len(executed) and not any(t["above_threshold"] for t in executed)
    assert main(["sim-grasp", "--trials", "2", "--size", "160x120", "--checkpoint", str(ckpt), "--json",
                 "--min-score", "1.0", "--no-fallback"]) == 0
    strict = json.loads(capsys.readouterr().out)
    assert strict["outcomes"] == {"no grasp chosen": 2} and strict["below_threshold"] == 0


def test_the_opening_margin_widens_the_executed_opening(monkeypatch):
    from roigd.synth import gripper

    widths = []
    execute = gripper.Gripper.execute

    def recording(self, matrix, width, owner, others):
        widths.append(width)
        return execute(self, matrix, width, owner, others)

    monkeypatch.setattr(gripper.Gripper, "execute", recording)
    for margin in (0.0, 0.01):
        sim_grasp(SimGraspConfig(scenes="single", trials=1, width=160, height=120, oracle=True, pictures=0,
                                 opening_margin=margin), progress=False)
    assert widths[1] - widths[0] == pytest.approx(0.01)


def test_bad_arguments(tmp_path, capsys):
    assert main(["sim-grasp", "--oracle", "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err
    assert main(["sim-grasp", "--oracle", "--opening-margin", "-0.01"]) == 2
    assert "--opening-margin" in capsys.readouterr().err
    assert main(["sim-grasp", "--oracle", "--min-height", "-1"]) == 2
    assert "--min-height" in capsys.readouterr().err
    assert main(["sim-grasp", "--oracle", "--max-blockage", "0.5"]) == 2
    assert "--max-blockage" in capsys.readouterr().err
    assert main(["sim-grasp", "--oracle", "--max-blockage", "0.01", "--no-blockage-check"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    names = LabelMap(("ball", "mug"))
    config = ModelConfig(backbone="resnet18", weights=None, norm_layer="gn", min_size=64, max_size=96,
                         object_head="light", light_channels=16, light_representation=32)
    path = tmp_path / "other.pt"
    save_checkpoint(path, Checkpoint(model_kind="roigd", model_config=config.to_dict(), label_map=names.to_dict(),
                                     step=0, model=build_model("roigd", 2, config).state_dict()))
    with pytest.raises(UsageError, match="does not know the synthetic classes"):
        sim_grasp(SimGraspConfig(trials=1), Detector.load(path), progress=False)


def test_the_help_writes_the_defaults_the_run_uses(capsys):
    with pytest.raises(SystemExit):
        main(["sim-grasp", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for value in (DEFAULT_OPENING_MARGIN, DEFAULT_MIN_HEIGHT, DEFAULT_MAX_BLOCKAGE):
        assert f"(default {value:g}" in text


def test_grasps_on_parts_lower_than_the_fingers_reach_are_dropped():
    from types import SimpleNamespace

    import numpy as np

    from roigd.api import DetectedObject, DetectionResult
    from roigd.robot.sim_grasp import drop_low_grasps

    # a camera 1 m above the floor looking straight down: world z = 1 - depth
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    cam_to_world = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1], [0, 0, 0, 1]])
    depth = np.full((80, 100), 1.0, np.float32)
    depth[:, :30] = 0.997   # a 3 mm blade
    depth[:, 30:60] = 0.985  # a 15 mm handle
    depth[:, 90:] = np.nan   # no depth
    knife = DetectedObject("knife", 0.9, np.array([0, 0, 60, 80.0]),
                           np.array([[10, 40, 20, 8, 0], [45, 40, 20, 8, 0], [95, 40, 20, 8, 0.0]]),
                           np.array([0.9, 0.8, 0.7]))
    blade_only = DetectedObject("pen", 0.8, np.array([0, 0, 30, 80.0]), np.array([[5, 10, 20, 8, 0.0]]),
                                np.array([0.9]))
    result = DetectionResult([knife, blade_only], np.zeros((80, 100, 3), np.uint8), depth, ("knife", "pen"))
    trial = SimpleNamespace(scene=SimpleNamespace(camera=SimpleNamespace(K=K, cam_to_world=cam_to_world)),
                            rendering=SimpleNamespace(depth=depth))
    kept = drop_low_grasps(result, trial, min_height=0.006, floor_z=0.0)
    np.testing.assert_allclose(kept.objects[0].grasps[:, 0], [45, 95])  # the blade's grasp goes; no depth stays
    np.testing.assert_allclose(kept.objects[0].grasp_scores, [0.8, 0.7])
    assert kept.objects[1] is blade_only  # nothing higher to choose: all kept
    assert drop_low_grasps(result, trial, min_height=0.002, floor_z=0.0).objects[0] is knife


def test_the_blockage_check_can_be_turned_off(capsys):
    assert main(["sim-grasp", "--oracle", "--trials", "1", "--size", "160x120", "--json", "--no-blockage-check"]) == 0
    assert json.loads(capsys.readouterr().out)["max_blockage"] is None
    assert main(["sim-grasp", "--oracle", "--trials", "1", "--size", "160x120", "--json",
                 "--max-blockage", "0.01"]) == 0
    assert json.loads(capsys.readouterr().out)["max_blockage"] == 0.01


def test_picking_any_object_with_the_oracle_and_a_network(tiny_checkpoint, tmp_path, capsys):
    config = SimGraspConfig(scenes="multi", trials=4, width=160, height=120, oracle=True, pictures=0, pick="any")
    report = sim_grasp(config, progress=False).report
    summary = report.to_dict()
    _check_schema(summary, 4)
    assert summary["pick"] == "any" and summary["min_score"] is None and summary["rule"] is None
    # the oracle's objects all score 1 with their labels: it executes the first object's first label, which is
    # on that object; the object may lie under another (then both rise: "lifted another object")
    assert summary["prediction_success"] == 1.0 and summary["grasp_success"] > 0
    assert set(summary["outcomes"]) <= {"lifted", "lifted another object", "not held", "lifted too little"}
    target = sim_grasp(replace(config, pick="target", trials=2), progress=False).report
    assert [t.objects for t in target.trials] == [t.objects for t in report.trials[:2]]  # the same scenes
    torch.set_num_threads(1)
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt", CATEGORIES)
    assert main(["sim-grasp", "--scenes", "multi", "--pick", "any", "--trials", "2", "--size", "160x120",
                 "--checkpoint", str(ckpt), "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    _check_schema(run, 2)
    for trial in run["trial_list"]:  # an untrained network: found nothing, or a named object's outcome
        if trial["reason"] == NO_MATCH:
            assert trial["target"] == "none" and not trial["success"] and not trial["predicted"]
        else:
            assert trial["target"] in CATEGORIES
    assert main(["sim-grasp", "--scenes", "multi", "--pick", "any", "--trials", "1", "--size", "160x120",
                 "--checkpoint", str(ckpt)]) == 0
    assert "object picked" in capsys.readouterr().out
    for extra in (["--rule", "score"], ["--min-score", "0.3"], ["--no-fallback"]):
        assert main(["sim-grasp", "--oracle", "--pick", "any", *extra]) == 2
        assert "--pick any takes the highest object score x grasp score" in capsys.readouterr().err
