"""``roigd predict``: pictures, the predictions JSON with 3-D poses, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from roigd.cli.main import main
from roigd.evaluation.predictions import parse_predictions, read_predictions

H, W = 48, 64


@pytest.fixture(scope="module")
def files(tiny_checkpoint, tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("predict")
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(root / f"{name}.png")
        np.save(root / f"{name}.npy", np.full((H, W), 0.6, np.float32))
    (root / "K.json").write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5, "width": W,
                                             "height": H}))
    return root, tiny_checkpoint(root / "tiny.pt")


def test_json_pictures_and_poses(files, tmp_path, capsys):
    root, ckpt = files
    code = main(["predict", str(root / "a.png"), str(root / "b.png"), "--depth", str(root / "a.npy"),
                 str(root / "b.npy"), "--intrinsics", str(root / "K.json"), "--checkpoint", str(ckpt),
                 "--out", str(tmp_path / "out"), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"images", "poses"}
    parsed = parse_predictions({"images": out["images"]}, "stdout")
    assert set(parsed) == {"a", "b"} and parsed["a"].detections
    written = read_predictions(tmp_path / "out" / "predictions.json")
    np.testing.assert_allclose(written["a"].detections[0].grasps, parsed["a"].detections[0].grasps)
    for image_id in ("a", "b"):
        assert Image.open(tmp_path / "out" / f"{image_id}.png").size == (W, H)
        poses = out["poses"][image_id]
        assert len(poses) == len(parsed[image_id].detections)
        assert [len(p) for p in poses] == [len(d.grasps) for d in parsed[image_id].detections]
        pose = next(p for rows in poses for p in rows if p is not None)
        assert pose["position"][2] == pytest.approx(0.6)
        assert np.asarray(pose["matrix"]).shape == (4, 4)


def test_table_for_people(files, capsys):
    root, ckpt = files
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--min-score", "0"]) == 0
    text = capsys.readouterr().out
    assert "best grasp" in text and ("ball" in text or "mug" in text)


@pytest.mark.parametrize("extra, message", [
    (["missing.png"], "no such file"),
    (["a.png", "--depth", "a.npy", "b.npy"], "one file per image"),
    (["a.png", "--intrinsics", "K.json"], "needs --depth"),
    (["a.png", "--depth", "small.npy"], "does not match"),
    (["a.png", "--depth", "a.npy", "--intrinsics", "badK.json"], "badK.json"),
    (["a.png", "--depth", "a.npy", "--intrinsics", "otherK.json"], "intrinsics are for 32x48"),
])
def test_errors(files, capsys, extra, message):
    root, ckpt = files
    np.save(root / "small.npy", np.full((H, W - 1), 0.6, np.float32))
    (root / "badK.json").write_text('{"fx": 1}')
    (root / "otherK.json").write_text(json.dumps({"fx": 60, "fy": 60, "cx": 10, "cy": 10, "width": 32, "height": 48}))
    args = [str(root / a) if a.endswith((".png", ".npy", ".json")) else a for a in extra]
    assert main(["predict", *args, "--checkpoint", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
