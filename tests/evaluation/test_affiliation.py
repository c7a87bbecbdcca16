"""Affiliation by instance masks: on whose pixels the found objects' top grasps lie (API and `roigd score`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from roigd.cli.main import main
from roigd.data.registry import open_dataset, open_datasets
from roigd.data.vmrd import write_image_sets, write_sample
from roigd.errors import DataError
from roigd.evaluation.predictions import Detection, ImagePredictions, write_predictions
from roigd.evaluation.scoring import score
from roigd.records import Annotation, GraspObject, Sample, centre_covered, mask_value_at

H, W = 40, 60
BOXES = {"box": [5.0, 5.0, 35.0, 34.0], "mug": [15.0, 15.0, 25.0, 25.0], "pen": [45.0, 5.0, 55.0, 15.0],
         "ball": [40.0, 25.0, 50.0, 35.0]}
OWN_GRASP = {"box": [10.0, 30.0, 8.0, 4.0, 0.0], "mug": [20.0, 20.0, 8.0, 4.0, 0.0], "pen": [50.0, 10.0, 8.0, 4.0, 0.0]}


def _scene(image_id: str, with_mask: bool = True) -> Sample:
    """A box with a mug lying over its centre, a pen apart, a ball without grasps."""
    names = list(BOXES)
    objects = tuple(GraspObject(index=i + 1, name=n, box=np.array(BOXES[n])) for i, n in enumerate(names))
    mask = np.zeros((H, W), dtype=np.int32)
    for i, name in enumerate(names):
        x1, y1, x2, y2 = (int(v) for v in BOXES[name])
        mask[y1:y2 + 1, x1:x2 + 1] = i + 1
    grasps = np.array([OWN_GRASP[n] for n in names if n in OWN_GRASP])
    ann = Annotation(image_id=image_id, size=(H, W), objects=objects, grasps=grasps,
                     grasp_owner=np.arange(grasps.shape[0], dtype=np.int64))
    image = np.full((H, W, 3), 120, dtype=np.uint8)
    return Sample(annotation=ann, image=image, mask=mask if with_mask else None)


def _predictions(image_id: str) -> ImagePredictions:
    """box: its own grasp (right, its centre covered by the mug); mug: the box's grasp (on another
    object); pen: a grasp off every object; ball: found, but it has no grasps to judge."""
    top = {"box": OWN_GRASP["box"], "mug": OWN_GRASP["box"], "pen": [58.0, 38.0, 8.0, 4.0, 0.0],
           "ball": [45.0, 30.0, 8.0, 4.0, 0.0]}
    dets = [Detection(label=n, score=0.9 - 0.1 * i, box=np.array(BOXES[n]), grasps=np.array([top[n]]),
                      grasp_scores=np.array([0.8])) for i, n in enumerate(BOXES)]
    return ImagePredictions(image_id=image_id, detections=dets)


def _folder(root: Path, ids: list[str], with_mask: bool = True) -> Path:
    for image_id in ids:
        write_sample(root, _scene(image_id, with_mask))
    write_image_sets(root, {"test": ids})
    return root


def test_each_found_object_is_counted_where_its_top_grasp_lies(tmp_path: Path) -> None:
    root = _folder(tmp_path / "set", ["s0", "s1"])
    result = score(open_dataset(root, "vmrd"), {i: _predictions(i) for i in ("s0", "s1")})
    aff = result.affiliation
    assert aff is not None and aff.found == 6 == result.found  # three objects with grasps, twice
    assert aff.on_owner == pytest.approx(1 / 3) and aff.on_other == pytest.approx(1 / 3)
    assert aff.on_background == pytest.approx(1 / 3)
    assert aff.covered == 2 and aff.covered_accuracy == 1.0  # the box, under the mug
    assert aff.covered_on_other == 0.0  # its grasp is its own
    assert aff.free_accuracy == 0.0  # the mug (another's grasp) and the pen (off every object)
    assert result.found_grasp_accuracy == pytest.approx(1 / 3)


def test_a_covered_object_given_its_neighbours_grasp(tmp_path: Path) -> None:
    root = _folder(tmp_path / "set", ["s0"])
    preds = _predictions("s0")
    box = preds.detections[0]
    given = Detection(label=box.label, score=box.score, box=box.box, grasps=np.array([OWN_GRASP["mug"]]),
                      grasp_scores=box.grasp_scores)
    changed = ImagePredictions(image_id="s0", detections=[given, *preds.detections[1:]])
    aff = score(open_dataset(root, "vmrd"), {"s0": changed}).affiliation
    assert aff.covered == 1 and aff.covered_on_other == 1.0 and aff.covered_accuracy == 0.0
    assert aff.on_other == pytest.approx(2 / 3)  # the box and the mug now hold another's grasp


def test_score_prints_the_affiliation_in_tables_and_json(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = _folder(tmp_path / "set", ["s0"])
    preds = tmp_path / "p.json"
    write_predictions(preds, [_predictions("s0")])
    args = ["score", "--data", str(root), "--format", "vmrd", "--predictions", str(preds)]
    assert main(args + ["--json"]) == 0
    aff = json.loads(capsys.readouterr().out)["affiliation"]
    assert aff["found"] == 3 and aff["covered"] == 1 and aff["on_owner"] == pytest.approx(1 / 3)
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "top grasp centred on its own object" in table and "on another 33.3%" in table
    assert "box centre on another object" in table


def test_no_masks_no_affiliation(tmp_path: Path) -> None:
    root = _folder(tmp_path / "set", ["s0"], with_mask=False)
    result = score(open_dataset(root, "vmrd"), {"s0": _predictions("s0")})
    assert result.affiliation is None and "affiliation" not in result.to_dict()
    assert not open_dataset(root, "vmrd").has_masks()
    assert result.found == 3


def test_joined_data_sets_read_their_parts_masks(tmp_path: Path) -> None:
    roots = [_folder(tmp_path / "a", ["s0"]), _folder(tmp_path / "b", ["s0"])]
    joined = open_datasets(roots, "vmrd")
    assert joined.load_mask("b/s0").shape == (H, W)
    result = score(joined, {i: _predictions(i) for i in ("a/s0", "b/s0")})
    assert result.affiliation.found == 6 and result.affiliation.covered == 2


def test_joined_with_an_unmasked_set_has_no_affiliation(tmp_path: Path) -> None:
    joined = open_datasets([_folder(tmp_path / "a", ["s0"]), _folder(tmp_path / "b", ["s0"], with_mask=False)], "vmrd")
    assert not joined.has_masks() and joined.load_mask("b/s0") is None
    result = score(joined, {i: _predictions(i) for i in ("a/s0", "b/s0")})
    assert result.affiliation is None and result.found == 6


def test_a_missing_or_misfit_mask_is_named(tmp_path: Path) -> None:
    root = _folder(tmp_path / "set", ["s0", "s1"])
    (root / "Masks" / "s1.png").unlink()
    with pytest.raises(DataError, match="s1.png"):
        score(open_dataset(root, "vmrd"), {i: _predictions(i) for i in ("s0", "s1")})
    Image.fromarray(np.zeros((H, W + 1), dtype=np.uint8)).save(root / "Masks" / "s1.png")
    with pytest.raises(DataError, match=r"s1.png.*does not match annotation size 40x60"):
        open_dataset(root, "vmrd").load_mask("s1")


def test_mask_lookup_rounds_to_the_nearest_pixel_and_is_zero_off_the_image() -> None:
    mask = _scene("s0").mask
    assert mask_value_at(mask, 20.4, 19.6) == 2 and mask_value_at(mask, 14.4, 20.0) == 1  # mug / box
    assert mask_value_at(mask, 14.6, 20.0) == 2
    assert mask_value_at(mask, -0.6, 5.0) == 0 and mask_value_at(mask, 60.0, 5.0) == 0
    assert mask_value_at(mask, float("nan"), 5.0) == 0
    box, mug, pen, _ = _scene("s0").annotation.objects
    assert centre_covered(mask, box) and not centre_covered(mask, mug) and not centre_covered(mask, pen)


def _off_grasps(image_id: str) -> ImagePredictions:
    """The same detections, every top grasp off every object."""
    dets = [Detection(label=d.label, score=d.score, box=d.box, grasps=np.array([[58.0, 38.0, 8.0, 4.0, 0.0]]),
                      grasp_scores=d.grasp_scores) for d in _predictions(image_id).detections]
    return ImagePredictions(image_id=image_id, detections=dets)


def test_compare_bootstraps_the_covered_and_the_other_objects(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = _folder(tmp_path / "set", ["s0", "s1", "s2"])
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_predictions(a, [_off_grasps(i) for i in ("s0", "s1", "s2")])
    write_predictions(b, [_predictions(i) for i in ("s0", "s1", "s2")])
    args = ["compare", str(a), str(b), "--data", str(root), "--format", "vmrd", "--resamples", "50"]
    assert main(args + ["--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)["metrics"]
    covered, free = metrics["covered_grasp_accuracy"], metrics["free_grasp_accuracy"]
    assert (covered["a"], covered["b"], covered["low"], covered["high"]) == (0.0, 1.0, 1.0, 1.0)
    assert (free["a"], free["b"], free["difference"]) == (0.0, 0.0, 0.0)
    assert metrics["found_grasp_accuracy"]["b"] == pytest.approx(1 / 3)
    assert main(args) == 0
    assert "covered_grasp_accuracy" in capsys.readouterr().out


def test_compare_without_masks_has_no_covered_rows(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = _folder(tmp_path / "set", ["s0"], with_mask=False)
    preds = tmp_path / "p.json"
    write_predictions(preds, [_predictions("s0")])
    assert main(["compare", str(preds), str(preds), "--data", str(root), "--format", "vmrd", "--resamples", "5",
                 "--json"]) == 0
    assert set(json.loads(capsys.readouterr().out)["metrics"]) == {"map_grasp", "map_object",
                                                                   "found_grasp_accuracy", "grasp_accuracy"}
