"""`roigd average`: a checkpoint whose weights lie between two of the same network."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from roigd.cli.main import main
from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, UsageError
from roigd.model.factory import build_model
from roigd.train.average import average_checkpoints
from roigd.train.checkpoint import Checkpoint, load_checkpoint, load_model, save_checkpoint
from tests.train.conftest import tiny_model_config

NAMES = LabelMap(("red", "blue"))


def _save(path: Path, seed: int, step: int, kind: str = "roigd", names: LabelMap = NAMES, **changes) -> Path:
    torch.manual_seed(seed)
    config = tiny_model_config(**changes)
    model = build_model(kind, names.num_classes, config)
    save_checkpoint(path, Checkpoint(model_kind=kind, model_config=config.to_dict(), label_map=names.to_dict(),
                                     step=step, model=model.state_dict(), optimizer={"state": {}}))
    return path


def test_halfway_on_the_grasp_head_and_the_first_checkpoint_elsewhere(tmp_path: Path) -> None:
    a = _save(tmp_path / "a.pt", 0, 30, grasp_score_calibration=(1.2, 0.3))
    b = _save(tmp_path / "b.pt", 1, 20, grasp_ignore_near=True)
    done = average_checkpoints(a, b, tmp_path / "g.pt", parts="grasp-head")
    first, second, out = load_checkpoint(a).model, load_checkpoint(b).model, load_checkpoint(tmp_path / "g.pt")
    head = [k for k in first if k.startswith("grasp_head.")]
    assert head and done.averaged == sum(first[k].is_floating_point() for k in head)
    assert done.averaged + done.kept == len(first)
    for key, value in out.model.items():
        if key in head and value.is_floating_point():
            assert torch.allclose(value, (first[key] + second[key]) / 2, atol=1e-6)
            assert not torch.equal(value, first[key]) or torch.equal(first[key], second[key])
        else:
            assert torch.equal(value, first[key]), key
    # A's settings (its calibration, its training-only fields), the shipped form, and what was done
    assert out.model_config == load_checkpoint(a).model_config and out.step == 30
    assert out.optimizer is None and out.train_config is None
    assert out.metrics["averaged"] == {"a": str(a), "b": str(b), "weight": 0.5, "parts": "grasp-head",
                                       "a_step": 30, "b_step": 20}
    loaded = load_model(tmp_path / "g.pt")
    assert loaded.config.grasp_score_calibration == (1.2, 0.3)
    with torch.no_grad():
        result = loaded.model([torch.rand(3, 72, 96)])
    assert set(result[0]) >= {"boxes", "labels", "scores", "grasps", "grasp_scores"}


@pytest.mark.parametrize("parts, moved", [("detector", ("rpn.", "roi_heads.")), ("rpn", ("rpn.",)),
                                          ("object-head", ("roi_heads.",))])
def test_weights_zero_and_one_give_either_network(tmp_path: Path, parts: str, moved: tuple[str, ...]) -> None:
    a, b = _save(tmp_path / "a.pt", 0, 1), _save(tmp_path / "b.pt", 1, 1)
    average_checkpoints(a, b, tmp_path / "w0.pt", weight=0.0)
    done = average_checkpoints(a, b, tmp_path / "w1.pt", weight=1.0, parts=parts)
    first, second = load_checkpoint(a).model, load_checkpoint(b).model
    w0, w1 = load_checkpoint(tmp_path / "w0.pt").model, load_checkpoint(tmp_path / "w1.pt").model
    assert all(torch.equal(w0[k], first[k]) for k in first)
    assert done.averaged == sum(k.startswith(moved) and v.is_floating_point() for k, v in first.items()) > 0
    for key in first:  # the parts B's outright (either half of the detector alone too), A's elsewhere
        want = second if key.startswith(moved) and first[key].is_floating_point() else first
        assert torch.equal(w1[key], want[key]), key
    with torch.no_grad():
        result = load_model(tmp_path / "w1.pt").model.eval()([torch.rand(3, 72, 96)])
    assert set(result[0]) >= {"boxes", "labels", "scores", "grasps", "grasp_scores"}


def test_other_networks_and_bad_options_are_refused_before_writing(tmp_path: Path) -> None:
    a = _save(tmp_path / "a.pt", 0, 1)
    out = tmp_path / "out.pt"
    cases = [(_save(tmp_path / "fcgn.pt", 1, 1, kind="fcgn"), "fcgn.pt: holds a fcgn network, not roigd"),
             (_save(tmp_path / "wide.pt", 1, 1, grasp_head_channels=32),
              "wide.pt: model config differs from the first checkpoint's in grasp_head_channels"),
             (_save(tmp_path / "names.pt", 1, 1, names=LabelMap(("red", "green"))), "names.pt: has other classes")]
    for other, message in cases:
        with pytest.raises(DataError, match=message):
            average_checkpoints(a, other, out)
    with pytest.raises(UsageError, match=r"must lie in \[0, 1\], got 1.5"):
        average_checkpoints(a, a, out, weight=1.5)
    with pytest.raises(UsageError, match="parts must be one of"):
        average_checkpoints(a, a, out, parts="backbone")
    fcgn = tmp_path / "fcgn.pt"
    with pytest.raises(DataError, match="a fcgn network has no detector to average"):
        average_checkpoints(fcgn, fcgn, out, parts="detector")
    assert not out.exists()


def test_cli_writes_the_average_and_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    a, b = _save(tmp_path / "a.pt", 0, 5), _save(tmp_path / "b.pt", 1, 7)
    assert main(["average", str(a), str(b), str(tmp_path / "g.pt"), "--parts", "grasp-head", "--weight", "0.25"]) == 0
    out = capsys.readouterr().out
    assert "tensors of grasp-head averaged (0.75 x" in out and "run roigd calibrate" in out
    assert load_checkpoint(tmp_path / "g.pt").metrics["averaged"]["weight"] == 0.25
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    assert main(["average", str(a), str(tmp_path / "broken.pt"), str(tmp_path / "h.pt")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "broken.pt" in err and not (tmp_path / "h.pt").exists()
