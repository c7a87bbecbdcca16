"""Fine-tuning (``roigd train --init``) and training on several folders (``--data A --data B``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from roigd.cli.main import main
from roigd.data.concat import ConcatGraspDataset
from roigd.data.registry import open_datasets
from roigd.data.vmrd import VMRDDataset, write_image_sets, write_sample
from roigd.errors import DataError, UsageError
from roigd.records import Annotation, GraspObject, Sample
from roigd.train.checkpoint import load_checkpoint

from .conftest import HEIGHT, WIDTH, write_tiny_vmrd
from .test_cli import TINY, _json_of, _train_args


@pytest.fixture(scope="module")
def source_run(tiny_vmrd, tmp_path_factory):
    """A 2-step ROI-GD run to fine-tune from."""
    out = tmp_path_factory.mktemp("finetune") / "source"
    torch.set_num_threads(1)
    assert main(_train_args(tiny_vmrd, out, 2)) == 0
    return out


def _finetune_args(data, out, init, steps=1, *extra):
    return ["train", *sum((["--data", str(d)] for d in (data if isinstance(data, list) else [data])), []),
            "--format", "vmrd", "--out", str(out), "--init", str(init), "--steps", str(steps), *TINY, *extra]


def test_a_fine_tuning_run_starts_from_the_checkpoint_weights(source_run, tiny_vmrd, tmp_path):
    out = tmp_path / "tuned"
    assert main(_finetune_args(tiny_vmrd, out, source_run / "latest.pt", 1, "--lr", "1e-12")) == 0
    before, after = load_checkpoint(source_run / "latest.pt"), load_checkpoint(out / "latest.pt")
    assert after.step == 1 and after.model_kind == "roigd"
    assert after.model_config == before.model_config and after.label_map == before.label_map
    for key in before.model:
        assert torch.allclose(before.model[key].double(), after.model[key].double(), atol=1e-6, rtol=0), key
    spec = json.loads((out / "run.json").read_text())
    assert spec["init"] == str(source_run / "latest.pt")


def test_a_fine_tuning_run_learns_and_resumes_with_its_own_settings(source_run, tiny_vmrd, tmp_path, capsys):
    out = tmp_path / "tuned"
    assert main(_finetune_args(tiny_vmrd, out, source_run / "latest.pt", 1)) == 0
    assert main(["train", "--data", str(tiny_vmrd), "--format", "vmrd", "--out", str(out), "--resume",
                 "--steps", "2", "--json"]) == 0
    assert _json_of(capsys)["step"] == 2
    before, after = load_checkpoint(source_run / "latest.pt"), load_checkpoint(out / "latest.pt")
    moved = max(float((before.model[k].double() - after.model[k].double()).abs().max()) for k in before.model)
    assert moved > 1e-4
    assert json.loads((out / "run.json").read_text())["init"] == str(source_run / "latest.pt")


def test_an_rgb_checkpoint_starts_an_rgbd_run(source_run, tiny_vmrd, tmp_path):
    """--input-mode rgbd from an RGB network: its weights, a depth filter = mean of RGB; then depth is learnt."""
    init = source_run / "latest.pt"
    out = tmp_path / "rgbd"
    assert main(_finetune_args(tiny_vmrd, out, init, 1, "--input-mode", "rgbd", "--lr", "1e-12")) == 0
    before, after = load_checkpoint(init), load_checkpoint(out / "latest.pt")
    assert after.model_config["input_mode"] == "rgbd"
    key = "backbone.0._conv_stem.weight"
    assert before.model[key].shape[1] == 3 and after.model[key].shape[1] == 4
    torch.testing.assert_close(after.model[key][:, 3], before.model[key].mean(dim=1), atol=1e-6, rtol=0)
    for k in before.model:
        old, new = before.model[k].double(), after.model[k].double()
        assert torch.allclose(old, new[:, :3] if k == key else new, atol=1e-6, rtol=0), k
    # with a real learning rate the depth filter (in the otherwise frozen stem) moves
    learnt = tmp_path / "learnt"
    assert main(_finetune_args(tiny_vmrd, learnt, init, 2, "--input-mode", "rgbd", "--depth-encoding", "height")) == 0
    tuned = load_checkpoint(learnt / "latest.pt")
    assert tuned.model_config["depth_encoding"] == "height"
    moved = tuned.model[key][:, 3] - before.model[key].mean(dim=1)
    assert float(moved.abs().max()) > 1e-6
    # the other way round is refused: an RGB-D network does not fit an RGB run
    assert main(_finetune_args(tiny_vmrd, tmp_path / "back", out / "latest.pt", 1, "--input-mode", "rgb")) == 2


def _write_unknown_class(root) -> None:
    image = np.full((HEIGHT, WIDTH, 3), 90, dtype=np.uint8)
    obj = GraspObject(index=1, name="green", box=np.array([10.0, 10.0, 40.0, 30.0]))
    ann = Annotation(image_id="0000", size=(HEIGHT, WIDTH), objects=(obj,),
                     grasps=np.array([[25.0, 20.0, 26.0, 8.0, 0.0]]), grasp_owner=np.array([0]))
    write_sample(root, Sample(annotation=ann, image=image))
    write_image_sets(root, {"trainval": ["0000"], "test": ["0000"]})


def test_fine_tuning_refuses_what_does_not_fit(source_run, tiny_vmrd, tmp_path, capsys):
    init = source_run / "latest.pt"
    assert main(_finetune_args(tiny_vmrd, tmp_path / "a", init, 1, "--model", "fcgn")) == 2
    assert "holds a roigd network, not fcgn" in capsys.readouterr().err
    _write_unknown_class(tmp_path / "green")
    assert main(_finetune_args(tmp_path / "green", tmp_path / "b", init)) == 2
    assert "does not know: green" in capsys.readouterr().err
    assert main(_finetune_args(tiny_vmrd, tmp_path / "c", init, 1, "--backbone", "resnet34", "--weights", "none")) != 0
    err = capsys.readouterr().err
    assert str(init) in err and "do not fit this network" in err
    assert main(_finetune_args(tiny_vmrd, tmp_path / "d", tmp_path / "missing.pt")) != 0
    assert "no such checkpoint file" in capsys.readouterr().err


def test_a_fine_tune_may_scale_its_anchors_with_the_input(source_run, tiny_vmrd, tmp_path, capsys):
    init = source_run / "latest.pt"
    sizes = load_checkpoint(init).model_config["rpn_anchor_sizes"]
    scaled = ",".join(str(int(size * 1.5)) for size in sizes)
    out = tmp_path / "scaled"
    assert main(_finetune_args(tiny_vmrd, out, init, 1, "--rpn-anchor-sizes", scaled,
                               "--grasp-anchor-size", "18")) == 0
    config = load_checkpoint(out / "latest.pt").model_config
    assert list(config["rpn_anchor_sizes"]) == [int(size * 1.5) for size in sizes]
    assert config["grasp_anchor_size"] == 18.0
    capsys.readouterr()
    assert main(_finetune_args(tiny_vmrd, tmp_path / "fewer", init, 1, "--rpn-anchor-sizes", "48")) == 2
    err = capsys.readouterr().err
    assert f"has {len(sizes)} RPN anchor sizes, not 1" in err and str(init) in err
    assert not (tmp_path / "fewer" / "latest.pt").exists()
    with pytest.raises(SystemExit):
        main(_finetune_args(tiny_vmrd, tmp_path / "text", init, 1, "--rpn-anchor-sizes", "48,-2"))
    assert "anchor sizes must be > 0" in capsys.readouterr().err


def test_several_data_folders_are_read_as_one(tmp_path):
    first = write_tiny_vmrd(tmp_path / "multi", n_train=3, n_test=1)
    second = write_tiny_vmrd(tmp_path / "single", n_train=2, n_test=1, single=True)
    joined = open_datasets([first, second], "vmrd", split="trainval")
    assert isinstance(joined, ConcatGraspDataset)
    assert joined.ids == ["multi/0000", "multi/0001", "multi/0002", "single/0000", "single/0001"]
    own = VMRDDataset(second, split="trainval").load_sample("0001")
    sample = joined.load_sample("single/0001")
    assert sample.annotation.image_id == "single/0001"
    assert np.array_equal(sample.image, own.image)
    assert np.array_equal(sample.annotation.grasps, own.annotation.grasps)
    assert joined.load_annotation("multi/0002").image_id == "multi/0002"
    assert open_datasets([first, second], "vmrd", split="test").ids == ["multi/0003", "single/0002"]
    assert joined.subset(["single/0000"]).load_annotation("single/0000").image_id == "single/0000"
    assert open_datasets([first], "vmrd").ids == VMRDDataset(first).ids
    with pytest.raises(DataError, match="no image 'other/0000'"):
        joined.load_annotation("other/0000")
    joined.check_annotations()
    (second / "JPEGImages" / "0001.jpg").unlink()
    with pytest.raises(DataError, match="0001.jpg: no such file"):
        joined.check_annotations()
    with pytest.raises(UsageError, match="both called 'multi'"):
        ConcatGraspDataset([VMRDDataset(first), VMRDDataset(first)])


def test_training_on_two_folders_from_the_command_line(tmp_path, capsys):
    first = write_tiny_vmrd(tmp_path / "multi", n_train=3, n_test=1)
    second = write_tiny_vmrd(tmp_path / "single", n_train=2, n_test=1, single=True)
    out = tmp_path / "run"
    assert main(["train", "--data", str(first), "--data", str(second), "--format", "vmrd", "--out", str(out),
                 "--steps", "2", "--val-split", "test", "--val-every", "2", *TINY, "--json"]) == 0
    summary = _json_of(capsys)
    assert summary["step"] == 2 and "val_loss" in summary["validation"]
    assert json.loads((out / "run.json").read_text())["data"]["root"] == [str(first), str(second)]


def test_a_detector_run_may_start_from_a_cascade_detector(tiny_vmrd, tmp_path):
    cascade = tmp_path / "cascade"
    assert main(["train", "--data", str(tiny_vmrd), "--format", "vmrd", "--model", "cascade", "--out", str(cascade),
                 "--steps", "1", *TINY]) == 0
    out = tmp_path / "detector"
    assert main(_finetune_args(tiny_vmrd, out, cascade / "latest.pt", 1, "--model", "faster-rcnn",
                               "--lr", "1e-12")) == 0
    source, tuned = load_checkpoint(cascade / "latest.pt"), load_checkpoint(out / "latest.pt")
    assert tuned.model_kind == "faster-rcnn"
    for key, value in tuned.model.items():
        assert torch.allclose(value.double(), source.model[f"detector.{key}"].double(), atol=1e-6, rtol=0), key


def test_the_validation_subset_draws_from_every_joined_folder():
    from roigd.train.validation import spread_ids

    ids = [f"multi/{i}" for i in range(6)] + [f"single/{i}" for i in range(6)]
    assert spread_ids(ids, 4) == ["multi/0", "multi/3", "single/0", "single/3"]
    assert spread_ids(ids, 12) == ids and spread_ids(ids, 50) == ids
    assert spread_ids(ids, 1) == ["multi/0"]


def test_a_new_grasp_head_width_trains_a_new_head_on_the_checkpoint_layers(source_run, tiny_vmrd, tmp_path):
    """--grasp-head-channels with --init: a fresh narrower head; --train-only grasp-head moves only it."""
    init = source_run / "latest.pt"
    before = load_checkpoint(init)
    width = before.model["grasp_head.blocks.0.conv1.weight"].shape[0] // 2
    out = tmp_path / "narrow"
    assert main(_finetune_args(tiny_vmrd, out, init, 2, "--grasp-head-channels", str(width),
                               "--train-only", "grasp-head")) == 0
    after = load_checkpoint(out / "latest.pt")
    assert after.model_config["grasp_head_channels"] == width
    assert after.model["grasp_head.blocks.0.conv1.weight"].shape[:2] == (width, width)
    head = [k for k in after.model if k.startswith("grasp_head.")]
    rest = [k for k in after.model if not k.startswith("grasp_head.")]
    assert set(rest) == {k for k in before.model if not k.startswith("grasp_head.")}
    for key in rest:
        assert torch.equal(before.model[key], after.model[key]), key
    # the same run with a learning rate of almost 0 shows the head's starting weights: training moved them
    fresh = tmp_path / "fresh"
    assert main(_finetune_args(tiny_vmrd, fresh, init, 1, "--grasp-head-channels", str(width),
                               "--train-only", "grasp-head", "--lr", "1e-12")) == 0
    start = load_checkpoint(fresh / "latest.pt")
    assert max(float((start.model[k] - after.model[k]).abs().max()) for k in head) > 1e-6
    # the same width as the checkpoint's keeps its grasp head
    same = tmp_path / "same"
    assert main(_finetune_args(tiny_vmrd, same, init, 1, "--grasp-head-channels",
                               str(before.model_config["grasp_head_channels"]), "--lr", "1e-12")) == 0
    kept = load_checkpoint(same / "latest.pt")
    for key in before.model:
        assert torch.allclose(before.model[key].double(), kept.model[key].double(), atol=1e-6, rtol=0), key


def test_a_narrower_head_distils_the_checkpoint_head(source_run, tiny_vmrd, tmp_path, capsys):
    """--grasp-distill-weight: the init checkpoint's head is the teacher; its loss is logged; refused without --init."""
    init = source_run / "latest.pt"
    out = tmp_path / "distilled"
    assert main(_finetune_args(tiny_vmrd, out, init, 2, "--grasp-head-channels", "16", "--train-only", "grasp-head",
                               "--grasp-distill-weight", "1")) == 0
    header, *rows = (out / "log.csv").read_text().splitlines()
    column = header.split(",").index("loss_grasp_distill")
    values = [float(row.split(",")[column]) for row in rows if row.split(",")[column]]
    assert values and all(np.isfinite(values)) and max(values) > 0
    assert load_checkpoint(out / "latest.pt").model_config["grasp_distill_weight"] == 1.0
    again = tmp_path / "again"  # a fine-tune of the distilled network does not distil unless asked
    assert main(_finetune_args(tiny_vmrd, again, out / "latest.pt", 1)) == 0
    assert load_checkpoint(again / "latest.pt").model_config["grasp_distill_weight"] == 0.0
    capsys.readouterr()
    assert main(_train_args(tiny_vmrd, tmp_path / "alone", 1, "--grasp-distill-weight", "1")) == 2
    assert "needs --init" in capsys.readouterr().err


def test_the_teacher_averaged_over_mirrors_trains_the_one_pass_head(source_run, tiny_vmrd, tmp_path, capsys):
    """--grasp-distill-flips: stored for the run, its loss logged, reset for the runs tuned from it, refused alone."""
    out = tmp_path / "flip-distilled"
    assert main(_finetune_args(tiny_vmrd, out, source_run / "latest.pt", 2, "--train-only", "grasp-head",
                               "--grasp-distill-weight", "1", "--grasp-distill-flips", "mirrors")) == 0
    header, *rows = (out / "log.csv").read_text().splitlines()
    column = header.split(",").index("loss_grasp_distill")
    assert any(row.split(",")[column] for row in rows)
    before, after = load_checkpoint(source_run / "latest.pt"), load_checkpoint(out / "latest.pt")
    assert after.model_config["grasp_distill_flips"] == ["h", "v", "hv"]
    changed = [k for k in before.model if not torch.equal(before.model[k], after.model[k])]
    assert changed and all(k.startswith("grasp_head.") for k in changed)
    again = tmp_path / "again"
    assert main(_finetune_args(tiny_vmrd, again, out / "latest.pt", 1)) == 0
    assert load_checkpoint(again / "latest.pt").model_config["grasp_distill_flips"] == []
    capsys.readouterr()
    assert main(_finetune_args(tiny_vmrd, tmp_path / "alone", source_run / "latest.pt", 1,
                               "--grasp-distill-flips", "h")) == 2
    assert "needs --grasp-distill-weight" in capsys.readouterr().err


LAST_LAYER = {"height": 2, "fine": 2, "finer": 4}
"""The position of each grasp-head branch's last layer (the one that starts at zero)."""


@pytest.mark.parametrize("option, branch, refused, what", [
    ("--grasp-depth", "height", "fcgn", "depth"), ("--grasp-fine", "fine", "cascade", "stride-8 features"),
    ("--grasp-finer", "finer", "faster-rcnn", "stride-4 features")])
def test_a_grasp_head_with_a_new_branch_starts_as_the_checkpoint_and_learns_it(source_run, tiny_vmrd, tmp_path,
                                                                                capsys, option, branch, refused, what):
    """--grasp-depth / --grasp-fine / --grasp-finer with --init: the checkpoint's weights, a branch that starts at
    zero, then learns; the model evaluates (with the test-time mirrors: the branch's input pooled in each view);
    ROI-GD's only."""
    init = source_run / "latest.pt"
    before = load_checkpoint(init)
    start = tmp_path / "start"
    assert main(_finetune_args(tiny_vmrd, start, init, 1, option, "--train-only", "grasp-head", "--lr", "1e-12")) == 0
    first = load_checkpoint(start / "latest.pt")
    assert first.model_config[option[2:].replace("-", "_")] is True
    keys = [k for k in first.model if k.startswith(f"grasp_head.{branch}.")]
    assert keys and set(first.model) == set(before.model) | set(keys)
    for key in before.model:
        assert torch.allclose(before.model[key].double(), first.model[key].double(), atol=1e-6, rtol=0), key
    last = f"grasp_head.{branch}.{LAST_LAYER[branch]}.weight"
    assert float(first.model[last].abs().max()) < 1e-9
    learnt = tmp_path / "learnt"
    assert main(_finetune_args(tiny_vmrd, learnt, init, 2, option, "--train-only", "grasp-head",
                               "--val-split", "test", "--val-every", "2")) == 0
    tuned = load_checkpoint(learnt / "latest.pt")
    assert float(tuned.model[last].abs().max()) > 1e-6
    for key in before.model:
        if not key.startswith("grasp_head."):
            assert torch.equal(before.model[key], tuned.model[key]), key
    assert main(["eval", "--checkpoint", str(learnt / "latest.pt"), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", "--test-flips", "mirrors", "--json"]) == 0
    assert "grasp_accuracy" in _json_of(capsys)
    assert main(_finetune_args(tiny_vmrd, tmp_path / refused, init, 1, option, "--model", refused)) == 2
    assert main(_finetune_args(tiny_vmrd, tmp_path / "taught", init, 1, option, "--grasp-distill-weight", "1")) == 2
    assert f"teacher's head sees no {what}" in capsys.readouterr().err


def test_a_grasp_head_on_a_grid_of_its_own_starts_from_the_checkpoints_weights(source_run, tiny_vmrd, tmp_path,
                                                                             capsys):
    """--grasp-grid N with --init: the same weights (the head has none that depend on the grid) on an N x N grid,
    kept in the checkpoint's config, read back by eval (with the test-time mirrors); ROI-GD's only."""
    init = source_run / "latest.pt"
    before = load_checkpoint(init)
    out = tmp_path / "grid"
    assert main(_finetune_args(tiny_vmrd, out, init, 1, "--grasp-grid", "9", "--train-only", "grasp-head",
                               "--lr", "1e-12")) == 0
    after = load_checkpoint(out / "latest.pt")
    assert after.model_config["grasp_grid"] == 9 and before.model_config["grasp_grid"] is None
    assert set(after.model) == set(before.model)
    for key in before.model:
        assert torch.allclose(before.model[key].double(), after.model[key].double(), atol=1e-6, rtol=0), key
    assert main(["eval", "--checkpoint", str(out / "latest.pt"), "--data", str(tiny_vmrd), "--format", "vmrd",
                 "--split", "test", "--test-flips", "mirrors", "--json"]) == 0
    assert "grasp_accuracy" in _json_of(capsys)
    assert main(_train_args(tiny_vmrd, tmp_path / "fcgn", 1, "--model", "fcgn", "--grasp-grid", "9")) == 2
    assert "--grasp-grid 9) is ROI-GD's; this is a fcgn network" in capsys.readouterr().err


@pytest.mark.parametrize("branch, option", [("height", "--grasp-depth"), ("fine", "--grasp-fine"),
                                            ("finer", "--grasp-finer")])
def test_a_new_branch_may_learn_faster_than_the_rest(source_run, tiny_vmrd, tmp_path, branch, option):
    """--branch-lr-factor F (or its older name --height-lr-factor): on the first step the zero-started branch
    moves F times as far, the rest alike."""
    init = source_run / "latest.pt"
    moved = {}
    for factor, name in (("1", "--branch-lr-factor"), ("10", "--height-lr-factor"), ("10b", "--branch-lr-factor")):
        out = tmp_path / f"x{factor}"
        assert main(_finetune_args(tiny_vmrd, out, init, 1, option, "--train-only", "grasp-head",
                                   name, factor.rstrip("b"))) == 0
        moved[factor] = load_checkpoint(out / "latest.pt").model
    last = f"grasp_head.{branch}.{LAST_LAYER[branch]}.weight"
    assert float(moved["1"][last].abs().max()) > 0
    torch.testing.assert_close(moved["10"][last], 10 * moved["1"][last], rtol=1e-4, atol=1e-9)
    torch.testing.assert_close(moved["10"]["grasp_head.classifier.weight"], moved["1"]["grasp_head.classifier.weight"])
    torch.testing.assert_close(moved["10b"][last], moved["10"][last])
