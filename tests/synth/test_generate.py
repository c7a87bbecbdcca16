"""Generated scenes: the VMRD reader reads them; boxes, masks, grasps agree; runs repeat."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from roigd.data.vmrd import VMRDDataset
from roigd.errors import UsageError
from roigd.synth.generate import SynthConfig, generate, validate
from roigd.synth.objects import CATEGORIES
from roigd.synth.scene import SceneConfig


def test_reader_reads_every_scene(small_set, small_run):
    dataset = VMRDDataset(small_set)
    assert len(dataset) == small_run.scenes
    assert len(dataset.split_ids("test")) == 1 and len(dataset.split_ids("trainval")) == 2
    for sample in dataset:
        assert sample.image.shape == (small_run.scene.height, small_run.scene.width, 3)
        assert sample.depth is not None and sample.mask is not None
        assert len(sample.objects) >= 1
        assert all(o.name in CATEGORIES for o in sample.objects)


def test_boxes_enclose_the_visible_mask_exactly(small_set):
    for sample in VMRDDataset(small_set):
        for obj in sample.objects:
            vs, us = np.nonzero(sample.mask == obj.index)
            assert us.size > 0
            np.testing.assert_allclose(obj.box, [us.min(), vs.min(), us.max(), vs.max()])


def test_grasp_centres_lie_on_their_owner(small_set):
    total = 0
    for sample in VMRDDataset(small_set):
        for grasp, owner in zip(sample.grasps, sample.grasp_owner):
            u, v = int(round(grasp[0])), int(round(grasp[1]))
            assert sample.mask[v, u] == sample.objects[owner].index
            total += 1
    assert total > 0


def test_depth_is_metres_on_the_table(small_set):
    sample = VMRDDataset(small_set)[0]
    table = sample.depth[sample.mask == 0]
    finite = table[np.isfinite(table)]
    assert 0.4 < np.median(finite) < 1.3


def test_relations_are_consistent(small_set):
    for sample in VMRDDataset(small_set):
        by_index = {o.index: o for o in sample.objects}
        for obj in sample.objects:
            for parent in obj.parents:
                assert obj.index in by_index[parent].children


def test_scene_records_and_meta(small_set, small_run):
    meta = json.loads((small_set / "meta.json").read_text())
    assert meta["seed"] == small_run.seed and meta["categories"] == list(CATEGORIES)
    record = json.loads((small_set / "Scenes" / "000000.json").read_text())
    assert np.asarray(record["camera"]["K"]).shape == (3, 3)
    assert np.asarray(record["camera"]["cam_to_world"]).shape == (4, 4)
    for item in record["objects"]:
        assert item["spec"]["parts"] and len(item["orientation"]) == 4


def _annotation_bytes(root):
    files = sorted(p for sub in ("Annotations", "Grasps", "ImageSets", "Scenes") for p in (root / sub).rglob("*")
                   if p.is_file())
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


def test_same_seed_same_files_with_two_workers(small_set, small_run, tmp_path):
    again = dataclasses.replace(small_run, scenes=2, workers=2)
    generate(tmp_path / "again", again, progress=False)
    first = _annotation_bytes(small_set)
    second = _annotation_bytes(tmp_path / "again")
    for name in ("Annotations/000000.xml", "Annotations/000001.xml", "Grasps/000000.txt", "Grasps/000001.txt",
                 "Scenes/000000.json", "Scenes/000001.json"):
        assert first[name] == second[name], name


@pytest.mark.parametrize("change, message", [
    ({"scene": SceneConfig(min_objects=0, max_objects=0)}, "impossible"),
    ({"scene": SceneConfig(min_objects=5, max_objects=3)}, "impossible"),
    ({"scene": SceneConfig(width=0, height=240)}, "size"),
    ({"scenes": 0}, "scenes"),
    ({"test_fraction": 1.5}, "test-fraction"),
])
def test_bad_arguments(change, message, tmp_path):
    config = dataclasses.replace(SynthConfig(scenes=1), **change)
    with pytest.raises(UsageError, match=message):
        validate(config, tmp_path / "new")


def test_output_that_is_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(UsageError, match="is a file"):
        generate(target, SynthConfig(scenes=1), progress=False)
