"""`roigd calibrate` on a cascade: the grasp threshold is chosen by replaying the cascade's own rule."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from roigd.cli.main import main
from roigd.data.jacquard import JacquardDataset
from roigd.data.torch_dataset import GraspTorchDataset
from roigd.data.vmrd import VMRDDataset
from roigd.errors import UsageError
from roigd.train.cascade_threshold import _run_once, choose_cascade_threshold, replay_cascade
from roigd.train.checkpoint import load_checkpoint, load_model, save_checkpoint
from roigd.train.combine import combine_cascade
from tests.train.test_combine import _save


def test_replay_is_the_cascade_at_that_threshold(tmp_path, tiny_vmrd) -> None:
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3, box_score_thresh=0.0)
    loaded = load_model(source)
    data = VMRDDataset(tiny_vmrd, split="test")
    torch_set = GraspTorchDataset(data, loaded.label_map, loaded.config.input_mode, with_targets=False)
    outputs = _run_once(loaded, torch_set, 0.0, progress=False)
    scores = torch.cat([o.scores for o in outputs])
    assert scores.numel() > 0
    for threshold in (0.0, float(scores.median()), float(scores.max())):
        combine_cascade(source, source, tmp_path / "t.pt", grasp_thresh=threshold)
        model = load_model(tmp_path / "t.pt").model
        for rule in ("closest", "best-of-closest"):
            model.config = model.config.replace(cascade_grasp_rule=rule)
            for i, out in enumerate(outputs):
                with torch.no_grad():
                    direct = model([torch_set[i][0]])[0]
                replayed = replay_cascade(out, threshold, model.config)
                assert direct.keys() == replayed.keys()
                for key in direct:
                    torch.testing.assert_close(direct[key], replayed[key])


def test_the_best_threshold_is_written(tmp_path, tiny_vmrd, monkeypatch) -> None:
    import roigd.train.cascade_threshold as module

    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3, box_score_thresh=0.0)
    data = VMRDDataset(tiny_vmrd, split=None)
    real_score = module.score
    fake = {0.1: 0.2, 0.2: 0.5, 0.27: 0.5, 0.4: 0.1}
    seen = []

    def score(dataset, predictions, ids):
        result = real_score(dataset, predictions, ids)
        threshold = sorted(fake)[len(seen)]
        seen.append(threshold)
        return dataclasses.replace(result, map_grasp=fake[threshold])

    monkeypatch.setattr(module, "score", score)
    choice = choose_cascade_threshold(source, data, data.split_ids("test"), tmp_path / "out.pt",
                                      grid=(0.4, 0.1, 0.27, 0.2), progress=False)
    assert seen == [0.1, 0.2, 0.27, 0.4] and [r.threshold for r in choice.rows] == seen
    assert choice.threshold == 0.27 and choice.before == 0.25  # of two equal, the closer to the paper's 0.25
    written = load_checkpoint(tmp_path / "out.pt")
    assert written.model_config["cascade_grasp_thresh"] == 0.27
    assert all(torch.equal(v, load_checkpoint(source).model[k]) for k, v in written.model.items())


def test_refusals(tmp_path, tiny_vmrd, capsys) -> None:
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3)
    data = VMRDDataset(tiny_vmrd, split=None)
    with pytest.raises(UsageError, match="thresholds must lie in"):
        choose_cascade_threshold(source, data, None, tmp_path / "out.pt", grid=(0.2, 1.0), progress=False)
    fcgn = _save(tmp_path / "fcgn.pt", "fcgn", 0, 1)
    with pytest.raises(UsageError, match="choosing a grasp threshold is for the cascade; this is a fcgn model"):
        choose_cascade_threshold(fcgn, data, None, tmp_path / "out.pt", progress=False)
    assert main(["calibrate", "--checkpoint", str(fcgn), "--data", str(tiny_vmrd), "--format", "vmrd",
                 str(tmp_path / "out.pt")]) == 2
    assert "fcgn.pt: calibrate fits ROI-GD's grasp scores or the cascade's" in capsys.readouterr().err
    assert not (tmp_path / "out.pt").exists()


def test_a_cascade_with_the_reach_check_is_calibrated_with_it(tmp_path, tiny_vmrd, capsys) -> None:
    # The replay applies the check (tests/model/test_reach.py); the written checkpoint keeps it.
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3)
    checked = tmp_path / "checked.pt"
    ckpt = load_checkpoint(source)
    save_checkpoint(checked, dataclasses.replace(ckpt, model_config={**ckpt.model_config, "grasp_min_height": 0.006}))
    data = VMRDDataset(tiny_vmrd, split=None)
    choice = choose_cascade_threshold(checked, data, None, tmp_path / "out.pt", grid=(0.1, 0.2), progress=False)
    written = load_checkpoint(tmp_path / "out.pt").model_config
    assert written["grasp_min_height"] == 0.006 and written["cascade_grasp_thresh"] == choice.threshold
    assert choice.min_grasp_height == 0.006
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--min-grasp-height", "0.008", str(tmp_path / "cli.pt"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["min_grasp_height"] == 0.008
    assert load_checkpoint(tmp_path / "cli.pt").model_config["grasp_min_height"] == 0.008
    roigd = _save(tmp_path / "roigd.pt", "roigd", 0, 3)
    assert main(["calibrate", "--checkpoint", str(roigd), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--min-grasp-height", "0.006", str(tmp_path / "no.pt")]) == 2
    assert "--min-grasp-height is for a cascade" in capsys.readouterr().err
    assert not (tmp_path / "no.pt").exists()
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--grasp-roi", "box", str(tmp_path / "no.pt")]) == 2
    assert "--grasp-roi is for ROI-GD" in capsys.readouterr().err
    assert not (tmp_path / "no.pt").exists()


def test_single_object_data_is_refused(tmp_path, shared_data) -> None:
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3)
    data = JacquardDataset(shared_data / "jacquard-samples")
    with pytest.raises(UsageError, match="needs objects"):
        choose_cascade_threshold(source, data, None, tmp_path / "out.pt", progress=False)


def test_cli_json(tmp_path, tiny_vmrd, capsys) -> None:
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3, box_score_thresh=0.0)
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", str(tmp_path / "out.pt"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "cascade" and len(out["rows"]) == 46 and out["before"] == 0.25
    assert load_checkpoint(tmp_path / "out.pt").model_config["cascade_grasp_thresh"] == out["threshold"]


def test_the_threshold_is_chosen_for_the_rule_asked_for(tmp_path, tiny_vmrd, capsys) -> None:
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3, box_score_thresh=0.0)
    data = VMRDDataset(tiny_vmrd, split=None)
    paper = choose_cascade_threshold(source, data, data.split_ids("test"), tmp_path / "paper.pt", progress=False)
    best = choose_cascade_threshold(source, data, data.split_ids("test"), tmp_path / "best.pt", progress=False,
                                    rule="best-of-closest")
    assert paper.rule == "closest" and best.rule == "best-of-closest"
    assert load_checkpoint(tmp_path / "paper.pt").model_config.get("cascade_grasp_rule", "closest") == "closest"
    assert load_checkpoint(tmp_path / "best.pt").model_config["cascade_grasp_rule"] == "best-of-closest"
    # Each row is the mAP with grasp the written model gets at that threshold under its own rule.
    loaded = load_model(tmp_path / "best.pt")
    assert loaded.config.cascade_grasp_rule == "best-of-closest"
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", "--grasp-rule", "best-of-closest", str(tmp_path / "cli.pt"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rule"] == "best-of-closest"
    assert [r["map_grasp"] for r in out["rows"]] == [r.map_grasp for r in best.rows]
    roigd = _save(tmp_path / "roigd.pt", "roigd", 0, 1)
    assert main(["calibrate", "--checkpoint", str(roigd), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--grasp-rule", "closest", str(tmp_path / "r.pt")]) == 2
    assert "--grasp-rule is for a cascade" in capsys.readouterr().err
    assert not (tmp_path / "r.pt").exists()


def test_a_cascade_with_test_flips_is_calibrated_with_them(tmp_path, tiny_vmrd, capsys) -> None:
    # FCGN's scores with flips are averages over the views: the replay sees those, exactly as the cascade does
    source = _save(tmp_path / "cascade.pt", "cascade", 0, 3, box_score_thresh=0.0)
    data = VMRDDataset(tiny_vmrd, split="test")
    flipped = load_model(source, changes={"grasp_test_flips": ("h", "v")})
    torch_set = GraspTorchDataset(data, flipped.label_map, flipped.config.input_mode, with_targets=False)
    outputs = _run_once(flipped, torch_set, 0.0, progress=False)
    plain = _run_once(load_model(source), torch_set, 0.0, progress=False)
    assert any(not torch.equal(a.scores, b.scores) for a, b in zip(outputs, plain))
    threshold = float(torch.cat([o.scores for o in outputs]).median())
    model = load_model(source, changes={"grasp_test_flips": ("h", "v"), "cascade_grasp_thresh": threshold}).model
    for i, out in enumerate(outputs):
        with torch.no_grad():
            direct = model([torch_set[i][0]])[0]
        replayed = replay_cascade(out, threshold, model.config)
        for key in direct:
            torch.testing.assert_close(direct[key], replayed[key])
    assert main(["calibrate", "--checkpoint", str(source), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--test-flips", "h,v", str(tmp_path / "cli.pt"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["test_flips"] == ["h", "v"]
    assert load_checkpoint(tmp_path / "cli.pt").model_config["grasp_test_flips"] == ["h", "v"]
