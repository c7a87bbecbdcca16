"""`roigd combine`: a cascade checkpoint from a separately trained detector and grasper."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from roigd.cli.main import main
from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.model.factory import build_model
from roigd.train.checkpoint import Checkpoint, load_checkpoint, load_model, save_checkpoint
from roigd.train.combine import combine_cascade
from tests.train.conftest import tiny_model_config

NAMES = LabelMap(("red", "blue"))


def _save(path: Path, kind: str, seed: int, step: int, **changes) -> Path:
    torch.manual_seed(seed)
    config = tiny_model_config(**changes)
    model = build_model(kind, NAMES.num_classes, config)
    save_checkpoint(path, Checkpoint(model_kind=kind, model_config=config.to_dict(), label_map=NAMES.to_dict(),
                                     step=step, model=model.state_dict()))
    return path


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_parts_keep_their_weights_and_the_grasper_its_training_fields(tmp_path) -> None:
    det = _save(tmp_path / "det.pt", "faster-rcnn", 0, 30)
    grasp = _save(tmp_path / "fcgn.pt", "fcgn", 1, 20, grasp_ignore_near=True)
    out = tmp_path / "cascade.pt"
    combined = combine_cascade(det, grasp, out)
    assert combined.metrics["detector_step"] == 30 and combined.metrics["grasper_step"] == 20
    loaded = load_model(out)
    assert loaded.kind == "cascade" and loaded.config.grasp_ignore_near and loaded.step == 30
    assert _same(loaded.model.detector.state_dict(), load_checkpoint(det).model)
    assert _same(loaded.model.grasper.state_dict(), load_checkpoint(grasp).model)
    # A cascade checkpoint gives its parts too: swapping the grasper back gives the same weights.
    again = combine_cascade(out, out, tmp_path / "again.pt")
    assert _same(again.model, combined.model)
    with torch.no_grad():
        result = loaded.model([torch.rand(3, 72, 96)])
    assert set(result[0]) >= {"boxes", "labels", "scores", "grasps", "grasp_scores"}


def test_parts_must_share_the_network_config(tmp_path) -> None:
    det = _save(tmp_path / "det.pt", "faster-rcnn", 0, 1)
    grasp = _save(tmp_path / "fcgn.pt", "fcgn", 1, 1, min_size=80)
    with pytest.raises(UsageError, match="fcgn.pt: model config differs from the detector's in min_size"):
        combine_cascade(det, grasp, tmp_path / "out.pt")
    assert not (tmp_path / "out.pt").exists()


def test_wrong_kinds_are_refused(tmp_path, capsys) -> None:
    roigd = _save(tmp_path / "roigd.pt", "roigd", 0, 1)
    grasp = _save(tmp_path / "fcgn.pt", "fcgn", 1, 1)
    with pytest.raises(DataError, match="roigd.pt.*a roigd checkpoint has no detector"):
        combine_cascade(roigd, grasp, tmp_path / "out.pt")
    assert main(["combine", "--detector", str(grasp), "--grasper", str(grasp), str(tmp_path / "out.pt")]) == 2
    assert "fcgn checkpoint has no detector" in capsys.readouterr().err
    det = _save(tmp_path / "det.pt", "faster-rcnn", 0, 1)
    with pytest.raises(DataError, match="a roigd checkpoint has no grasper"):
        combine_cascade(det, roigd, tmp_path / "out.pt")


def test_cli_writes_a_cascade(tmp_path, capsys) -> None:
    det = _save(tmp_path / "det.pt", "faster-rcnn", 0, 5)
    grasp = _save(tmp_path / "fcgn.pt", "fcgn", 1, 7)
    assert main(["combine", "--detector", str(det), "--grasper", str(grasp), str(tmp_path / "c.pt")]) == 0
    assert "cascade of a detector after 5 steps and a grasper after 7 steps" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "c.pt").model_kind == "cascade"


def test_grasp_threshold_is_set_and_checked(tmp_path, capsys) -> None:
    det = _save(tmp_path / "det.pt", "faster-rcnn", 0, 5)
    grasp = _save(tmp_path / "fcgn.pt", "fcgn", 1, 7)
    combine_cascade(det, grasp, tmp_path / "a.pt")
    assert load_model(tmp_path / "a.pt").config.cascade_grasp_thresh == 0.25
    assert main(["combine", "--detector", str(det), "--grasper", str(grasp), "--grasp-thresh", "0.2",
                 str(tmp_path / "b.pt")]) == 0
    assert "grasp threshold 0.2," in capsys.readouterr().out
    assert load_model(tmp_path / "b.pt").config.cascade_grasp_thresh == 0.2
    with pytest.raises(UsageError, match="grasp threshold must be in"):
        combine_cascade(det, grasp, tmp_path / "c.pt", grasp_thresh=1.5)
    assert not (tmp_path / "c.pt").exists()
