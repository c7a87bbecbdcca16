"""`roigd ensemble`: ROI-GD grasp heads trained apart on one detector, averaged at inference."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import roigd.model.roigd_net as roigd_net
from roigd.cli.main import main
from roigd.data.torch_dataset import LabelMap
from roigd.errors import DataError, RoigdError, UsageError
from roigd.model.factory import build_model
from roigd.train.average import average_checkpoints
from roigd.train.checkpoint import Checkpoint, load_checkpoint, load_model, save_checkpoint
from roigd.train.ensemble import ensemble_checkpoints
from roigd.train.finetune import load_init
from tests.train.conftest import tiny_model_config

NAMES = LabelMap(("red", "blue"))
IMAGES = [torch.rand(3, 72, 96, generator=torch.Generator().manual_seed(3)),
          torch.rand(3, 64, 80, generator=torch.Generator().manual_seed(4))]


def _network(seed: int, kind: str = "roigd", **changes) -> tuple[torch.nn.Module, dict]:
    torch.manual_seed(seed)
    config = tiny_model_config(box_score_thresh=0.0, **changes)
    return build_model(kind, NAMES.num_classes, config), config.to_dict()


def _save(path: Path, state: dict, config: dict, kind: str = "roigd", names: LabelMap = NAMES,
          step: int = 10) -> Path:
    save_checkpoint(path, Checkpoint(model_kind=kind, model_config=config, label_map=names.to_dict(), step=step,
                                     model=state, optimizer={"state": {}}))
    return path


def _member(tmp_path: Path, name: str, head_seed: int, detector_seed: int = 0, **changes) -> Path:
    """A checkpoint with the detector of seed ``detector_seed`` and a grasp head of seed ``head_seed``; with
    ``grasp_fine``, its stride-8 branch is not at zero (a trained one)."""
    detector, _ = _network(detector_seed)
    head, config = _network(head_seed, **changes)
    if changes.get("grasp_fine"):
        with torch.no_grad():
            for p in head.grasp_head.fine.parameters():
                p.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(head_seed))
    state = {**detector.state_dict(),
             **{k: v for k, v in head.state_dict().items() if k.startswith("grasp_head.")}}
    return _save(tmp_path / name, state, config, step=10 + head_seed)


def _outputs(path: Path, **changes) -> list[dict[str, torch.Tensor]]:
    model = load_model(path, changes=changes or None).model
    with torch.no_grad():
        return model(IMAGES)


def test_the_grasps_are_decoded_from_the_heads_averaged_outputs(tmp_path: Path, monkeypatch) -> None:
    a, b = _member(tmp_path, "a.pt", 1), _member(tmp_path, "b.pt", 2)
    done = ensemble_checkpoints([a, b], tmp_path / "e.pt")
    assert done.heads == (str(a), str(b)) and done.zero_filled == 0
    model = load_model(tmp_path / "e.pt").model
    assert model.config.grasp_heads == 2 and len(model.extra_grasp_heads) == 1
    seen, decoded = [], []
    for head in (model.grasp_head, model.extra_grasp_heads[0]):
        head.register_forward_hook(lambda module, args, out: seen.append(out))
    real_decode = roigd_net.decode_top_grasps

    def recording_decode(coder, class_logits, deltas, *rest):
        decoded.append((class_logits, deltas))
        return real_decode(coder, class_logits, deltas, *rest)

    monkeypatch.setattr(roigd_net, "decode_top_grasps", recording_decode)
    with torch.no_grad():
        out = model(IMAGES)
    assert len(seen) == 2 and len(decoded) == 1
    torch.testing.assert_close(decoded[0][0], (seen[0][0] + seen[1][0]) / 2)
    torch.testing.assert_close(decoded[0][1], (seen[0][1] + seen[1][1]) / 2)
    # the objects are the first member's detector's; the grasps are neither member's alone
    alone_a, alone_b = _outputs(a), _outputs(b)
    for ens, first in zip(out, alone_a):
        for key in ("boxes", "labels", "scores"):
            torch.testing.assert_close(ens[key], first[key])
    assert any(not torch.equal(e["grasp_scores"], x["grasp_scores"]) for e, x in zip(out, alone_a))
    assert any(not torch.equal(e["grasp_scores"], x["grasp_scores"]) for e, x in zip(out, alone_b))


@pytest.mark.parametrize("changes", [{}, {"grasp_test_flips": ("h", "v", "hv")}, {"grasp_test_rois": 2}])
def test_an_ensemble_of_one_head_twice_is_that_head(tmp_path: Path, changes) -> None:
    a = _member(tmp_path, "a.pt", 1)
    ensemble_checkpoints([a, a], tmp_path / "aa.pt")
    for twice, once in zip(_outputs(tmp_path / "aa.pt", **changes), _outputs(a, **changes)):
        for key in ("boxes", "labels", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(twice[key], once[key])


def test_a_head_without_a_branch_gets_it_at_zero_and_keeps_its_outputs(tmp_path: Path) -> None:
    plain, fine = _member(tmp_path, "plain.pt", 1), _member(tmp_path, "fine.pt", 2, grasp_fine=True)
    done = ensemble_checkpoints([plain, fine], tmp_path / "e.pt")
    out = load_checkpoint(tmp_path / "e.pt")
    assert out.model_config["grasp_fine"] and out.model_config["grasp_heads"] == 2
    filled = [k for k in out.model if k.startswith("grasp_head.fine.")]
    assert filled and done.zero_filled == len(filled) and all(not out.model[k].any() for k in filled)
    fine_state = load_checkpoint(fine).model
    for key, value in fine_state.items():
        if key.startswith("grasp_head."):
            assert torch.equal(out.model["extra_grasp_heads.0." + key[len("grasp_head."):]], value), key
    # the first head alone, with its zero branch, is the plain member
    first = {k: v for k, v in out.model.items() if not k.startswith("extra_grasp_heads.")}
    alone = _save(tmp_path / "first.pt", first, {**out.model_config, "grasp_heads": 1})
    for a, b in zip(_outputs(alone), _outputs(plain)):
        for key in ("boxes", "labels", "scores", "grasps", "grasp_scores"):
            torch.testing.assert_close(a[key], b[key])


def test_an_ensemble_as_a_member_gives_all_its_heads(tmp_path: Path) -> None:
    a, b, c = (_member(tmp_path, f"{n}.pt", s) for n, s in (("a", 1), ("b", 2), ("c", 3)))
    ensemble_checkpoints([a, b], tmp_path / "ab.pt")
    done = ensemble_checkpoints([tmp_path / "ab.pt", c], tmp_path / "abc.pt")
    assert done.heads == (f"{tmp_path / 'ab.pt'}#0", f"{tmp_path / 'ab.pt'}#1", str(c))
    out = load_checkpoint(tmp_path / "abc.pt")
    assert out.model_config["grasp_heads"] == 3 and out.step == 13 and out.optimizer is None
    assert out.metrics["ensemble"]["members"] == [str(tmp_path / "ab.pt"), str(c)]
    for prefix, source in (("extra_grasp_heads.0.", b), ("extra_grasp_heads.1.", c)):
        for key, value in load_checkpoint(source).model.items():
            if key.startswith("grasp_head."):
                assert torch.equal(out.model[prefix + key[len("grasp_head."):]], value)


def test_members_that_are_not_one_detectors_heads_are_refused_before_writing(tmp_path: Path) -> None:
    a = _member(tmp_path, "a.pt", 1)
    fcgn, fcgn_config = _network(1, kind="fcgn")
    other_names_net, config = _network(0)
    cases = [(_member(tmp_path, "other.pt", 2, detector_seed=5), "other.pt: parameter backbone.* differs from the "
                                                                 "first member's: an ensemble's grasp heads must "
                                                                 "share one detector"),
             (_save(tmp_path / "fcgn.pt", fcgn.state_dict(), fcgn_config, kind="fcgn"), "fcgn.pt: holds a fcgn"),
             (_save(tmp_path / "names.pt", other_names_net.state_dict(), config, names=LabelMap(("red", "green"))),
              "names.pt: has other classes"),
             (_member(tmp_path, "wide.pt", 2, grasp_head_channels=32),
              "wide.pt: model config differs from the first member's in grasp_head_channels"),
             (_member(tmp_path, "grid.pt", 2, grasp_grid=10),
              "grid.pt: model config differs from the first member's in grasp_grid")]
    out = tmp_path / "out.pt"
    for other, message in cases:
        with pytest.raises(DataError, match=message.replace("*", r"\S*")):
            ensemble_checkpoints([a, other], out)
    with pytest.raises(DataError, match="fcgn.pt: holds a fcgn network"):
        ensemble_checkpoints([tmp_path / "fcgn.pt", a], out)
    with pytest.raises(UsageError, match="at least two checkpoints, got 1"):
        ensemble_checkpoints([a], out)
    assert not out.exists()


def test_an_ensemble_is_for_inference_only(tmp_path: Path) -> None:
    a, b = _member(tmp_path, "a.pt", 1), _member(tmp_path, "b.pt", 2)
    ensemble = tmp_path / "e.pt"
    ensemble_checkpoints([a, b], ensemble)
    model = load_model(ensemble).model.train()
    with pytest.raises(RoigdError, match="an ensemble of 2 grasp heads .* is for inference"):
        model(IMAGES, [{"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.int64),
                        "grasps": torch.zeros(0, 5), "grasp_owner": torch.zeros(0, dtype=torch.int64)}] * 2)
    fresh, _ = _network(0)
    with pytest.raises(DataError, match="e.pt: holds an ensemble of 2 grasp heads .* which --init cannot take"):
        load_init(ensemble, "roigd", fresh, torch.device("cpu"))
    with pytest.raises(DataError, match="which roigd average cannot take"):
        average_checkpoints(ensemble, ensemble, tmp_path / "avg.pt")
    with pytest.raises(UsageError, match="grasp_heads 2.* is ROI-GD's; this is a fcgn network"):
        build_model("fcgn", 2, tiny_model_config(grasp_heads=2))
    with pytest.raises(UsageError, match="grasp_heads must be >= 1, got 0"):
        tiny_model_config(grasp_heads=0)


def test_the_command_writes_an_ensemble_that_eval_reads(tmp_path: Path, tiny_vmrd: Path, capsys) -> None:
    a, b = _member(tmp_path, "a.pt", 1), _member(tmp_path, "b.pt", 2, grasp_fine=True)
    assert main(["ensemble", str(a), str(b), "--out", str(tmp_path / "e.pt")]) == 0
    said = capsys.readouterr().out
    assert "e.pt: roigd with 2 grasp heads" in said and "missing branches set to zero" in said
    assert main(["eval", "--checkpoint", str(tmp_path / "e.pt"), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", "--test-flips", "mirrors", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert 0.0 <= report["map_grasp"] <= 1.0
    assert main(["ensemble", str(a), "--out", str(tmp_path / "one.pt")]) == 2
    assert "at least two checkpoints" in capsys.readouterr().err
