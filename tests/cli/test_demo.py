"""``roigd demo``: a scene, the model's objects, a picture; a clear error without a model."""

from __future__ import annotations

import json

import pytest
import torch
from PIL import Image

from roigd.cli.main import main
from roigd.synth.objects import CATEGORIES

pytest.importorskip("pybullet")


def test_demo_writes_a_picture_and_a_table(tiny_checkpoint, tmp_path, capsys):
    torch.set_num_threads(1)
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt", CATEGORIES)
    out = tmp_path / "demo.png"
    assert main(["demo", "--checkpoint", str(ckpt), "--out", str(out), "--seed", "3", "--min-score", "0"]) == 0
    text = capsys.readouterr().out
    assert "best grasp" in text and f"wrote {out}" in text
    assert Image.open(out).size == (640, 480)
    assert main(["demo", "--checkpoint", str(ckpt), "--out", str(out), "--seed", "3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["scene_objects"] and all(name in CATEGORIES for name in data["scene_objects"])
    assert data["image"] == "demo-3" and isinstance(data["detections"], list)


def test_demo_without_a_default_model_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import roigd.train.evaluate as evaluate

    monkeypatch.setattr(evaluate, "DEFAULT_CHECKPOINT", tmp_path / "default.pt")
    assert main(["demo", "--out", str(tmp_path / "demo.png")]) == 2
    err = capsys.readouterr().err
    assert "no default model is installed" in err and err.count("\n") == 1
    assert not (tmp_path / "demo.png").exists()
