"""``roigd eval --min-grasp-height`` on rendered RGB-D scenes: reachable grasps first, `score` agreeing."""

from __future__ import annotations

import json
import shutil

import numpy as np
import torch

from roigd.cli.main import main
from roigd.data.vmrd import VMRDDataset
from roigd.evaluation.predictions import read_predictions
from roigd.model.reach import reachable, surface_heights


def _json_of(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_eval_with_the_reach_check_on_synthetic_scenes(small_set, tiny_checkpoint, tmp_path, capsys):
    torch.set_num_threads(1)
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    runs = {}
    for name, extra in (("plain", []), ("checked", ["--min-grasp-height", "0.006"])):
        preds = tmp_path / f"{name}.json"
        assert main(["eval", "--checkpoint", str(ckpt), "--data", str(small_set), "--format", "vmrd",
                     "--split", "all", "--predictions", str(preds), "--json", *extra]) == 0
        runs[name] = (_json_of(capsys), read_predictions(preds))
        reach = runs[name][0].pop("checks")["min_grasp_height"]
        assert reach == (0.006 if extra else None)
        assert main(["score", "--data", str(small_set), "--format", "vmrd", "--split", "all",
                     "--predictions", str(preds), "--json"]) == 0
        scored = _json_of(capsys)
        assert scored.pop("made_by")["checks"]["min_grasp_height"] == reach
        assert scored == runs[name][0]
    data = VMRDDataset(small_set)
    plain, checked = runs["plain"][1], runs["checked"][1]
    low_before = low_after = 0
    for image_id, pred in checked.items():
        heights = surface_heights(torch.as_tensor(data[data.position(image_id)].depth, dtype=torch.float32))
        assert [d.score for d in pred.detections] == [d.score for d in plain[image_id].detections]
        for before, after in zip(plain[image_id].detections, pred.detections):
            assert after.grasps.shape == before.grasps.shape
            ok_before = reachable(torch.tensor(before.grasps), heights, 0.006).numpy()
            ok_after = reachable(torch.tensor(after.grasps), heights, 0.006).numpy()
            low_before += int(not ok_before[0])
            low_after += int(not ok_after[0])
            if not ok_after[0]:  # reachable grasps go first: so none of its candidates was reachable
                assert not ok_after.any()
                np.testing.assert_allclose(after.grasps, before.grasps, atol=1e-4)  # float noise of a larger top-k
    assert low_after < low_before  # an untrained network puts many grasps on the table; the check moves them


def test_the_reach_check_without_depth_names_the_image(small_set, tmp_path, tiny_checkpoint, capsys):
    data = tmp_path / "no-depth"
    shutil.copytree(small_set, data)
    shutil.rmtree(data / "Depth")
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    assert main(["eval", "--checkpoint", str(ckpt), "--data", str(data), "--format", "vmrd", "--split", "all",
                 "--min-grasp-height", "0.006"]) == 2
    err = capsys.readouterr().err
    assert "the reach check (or a grasp head that sees depth) needs depth; none found" in err and err.count("\n") == 1
    assert main(["eval", "--checkpoint", str(ckpt), "--data", str(data), "--format", "vmrd",
                 "--min-grasp-height", "0.5"]) == 2
    assert "grasp_min_height must be in (0, 0.1]" in capsys.readouterr().err
