"""Relabelling a synthetic set: same scenes and pixels, new (denser) grasps, deterministic, guarded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roigd.cli.main import main
from roigd.data.vmrd import VMRDDataset
from roigd.errors import DataError, UsageError
from roigd.synth.grasps import LabelConfig
from roigd.synth.relabel import labels_with, relabel, source_labels


def _grasp_files(root: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted((root / "Grasps").glob("*.txt"))}


@pytest.fixture(scope="module")
def dense_set(small_set, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("relabel") / "dense"
    relabel(small_set, out, labels_with(LabelConfig(), 400, 40), progress=False)
    return out


def test_relabelling_keeps_the_scenes_and_adds_grasps(small_set, dense_set):
    before, after = VMRDDataset(small_set), VMRDDataset(dense_set)
    assert before.ids == after.ids
    assert before.split_ids("test") == after.split_ids("test")
    for i in range(len(before)):
        old, new = before[i], after[i]
        same = [(o.index, o.name, o.parents) for o in old.objects]
        assert same == [(o.index, o.name, o.parents) for o in new.objects]
        np.testing.assert_array_equal(old.annotation.boxes, new.annotation.boxes)
        np.testing.assert_array_equal(old.mask, new.mask)
        np.testing.assert_array_equal(old.image, new.image)
        # Every new grasp's centre lies on its owner's visible pixels.
        for g, owner in zip(new.grasps, new.grasp_owner):
            x, y = int(round(g[0])), int(round(g[1]))
            assert new.mask[y, x] == new.objects[owner].index
    n_before = sum(before.annotation(i).grasps.shape[0] for i in range(len(before)))
    n_after = sum(after.annotation(i).grasps.shape[0] for i in range(len(after)))
    assert n_after > 1.5 * n_before
    meta = json.loads((dense_set / "meta.json").read_text())
    assert meta["labels"]["tries_per_object"] == 400 and meta["labels"]["max_per_object"] == 40
    assert meta["relabelled_from"]["labels"]["tries_per_object"] == 100
    _, recorded = source_labels(dense_set)
    assert recorded.give_up_after == 120


def test_relabelling_is_deterministic_and_independent_of_workers(small_set, tmp_path):
    labels = labels_with(LabelConfig(), 120, 20)
    relabel(small_set, tmp_path / "one", labels, split="test", progress=False)
    relabel(small_set, tmp_path / "two", labels, split="test", workers=2, progress=False)
    one = _grasp_files(tmp_path / "one")
    assert one == _grasp_files(tmp_path / "two")
    assert set(one) == {f"{i}.txt" for i in VMRDDataset(small_set).split_ids("test")}
    assert not (tmp_path / "one" / "ImageSets" / "Main" / "trainval.txt").exists()


def test_the_default_settings_are_the_labellers(small_run):
    assert labels_with(LabelConfig(), 100, 14) == LabelConfig()
    assert small_run.labels == LabelConfig()
    with pytest.raises(UsageError):
        labels_with(LabelConfig(), 0, 14)


def test_a_scene_that_no_longer_renders_as_written_is_refused(small_set, tmp_path, capsys):
    import shutil

    src = tmp_path / "edited"
    shutil.copytree(small_set, src)
    first = VMRDDataset(src).ids[0]
    record_path = src / "Scenes" / f"{first}.json"
    record = json.loads(record_path.read_text())
    visible = next(item for item in record["objects"] if item["index"])
    visible["position"][0] += 0.05
    record_path.write_text(json.dumps(record))
    with pytest.raises(DataError, match="differs from the written mask"):
        relabel(src, tmp_path / "out", LabelConfig(), progress=False)
    assert main(["synth-relabel", str(src), str(tmp_path / "out2"), "--label-tries", "20"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("roigd:")]
    assert len(err) == 1 and f"{first}.json" in err[0] and "differs from the written mask" in err[0]


def test_cli_json_and_refusals(small_set, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["synth-relabel", str(small_set), str(out), "--split", "test", "--label-tries", "30",
                 "--label-max", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    test_ids = VMRDDataset(small_set).split_ids("test")
    assert result["scenes"] == len(test_ids) and result["grasps_after"] >= 0
    relabelled = VMRDDataset(out)
    for i in range(len(relabelled)):
        owners = relabelled.annotation(i).grasp_owner
        assert owners.size == 0 or np.bincount(owners).max() <= 3
    assert main(["synth-relabel", str(small_set), str(out)]) == 2  # not empty
    assert main(["synth-relabel", str(tmp_path / "nowhere"), str(tmp_path / "x")]) == 2
    assert main(["synth-relabel", str(small_set), str(tmp_path / "y"), "--label-max", "0"]) == 2
    capsys.readouterr()


def test_synth_caps_grasps_per_object(tmp_path, capsys):
    out = tmp_path / "capped"
    assert main(["synth", str(out), "--scenes", "1", "--seed", "3", "--objects", "2-2", "--size", "320x240",
                 "--label-max", "2", "--label-tries", "60"]) == 0
    capsys.readouterr()
    owners = VMRDDataset(out).annotation(0).grasp_owner
    assert owners.size > 0 and np.bincount(owners).max() <= 2
    meta = json.loads((out / "meta.json").read_text())
    assert meta["labels"]["max_per_object"] == 2 and meta["labels"]["give_up_after"] == 18


def test_another_draw_labels_the_same_scenes_from_other_candidates(small_set, tmp_path, capsys):
    labels = labels_with(LabelConfig(), 100, 14)
    relabel(small_set, tmp_path / "d0", labels, split="test", progress=False)
    relabel(small_set, tmp_path / "d1", labels, split="test", progress=False, draw=1)
    assert main(["synth-relabel", str(small_set), str(tmp_path / "d1-cli"), "--split", "test", "--label-tries", "100",
                 "--label-max", "14", "--draw", "1", "--json"]) == 0
    capsys.readouterr()
    d0, d1 = _grasp_files(tmp_path / "d0"), _grasp_files(tmp_path / "d1")
    assert d1 == _grasp_files(tmp_path / "d1-cli")
    assert set(d0) == set(d1) and d0 != d1
    one, other = VMRDDataset(tmp_path / "d0"), VMRDDataset(tmp_path / "d1")
    for i in range(len(one)):
        # Same objects and pixels; only the grasps differ.
        assert [o.name for o in one[i].objects] == [o.name for o in other[i].objects]
        np.testing.assert_array_equal(one[i].image, other[i].image)
    assert json.loads((tmp_path / "d1" / "meta.json").read_text())["relabelled_from"]["draw"] == 1
    assert main(["synth-relabel", str(small_set), str(tmp_path / "bad"), "--draw", "-1"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("roigd:")]
    assert len(err) == 1 and "--draw" in err[0]
