"""`roigd score` through roigd.cli.main.main: real samples, a VMRD-layout folder, bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roigd.cli.main import main
from roigd.data.registry import open_dataset
from roigd.data.vmrd import write_image_sets, write_sample
from roigd.evaluation.predictions import Detection, ImagePredictions, ground_truth_predictions, write_predictions
from roigd.records import Annotation, GraspObject, Sample


def gt_predictions(root: Path, fmt: str, out: Path, with_objects: bool = False) -> Path:
    dataset = open_dataset(root, fmt)
    write_predictions(out, [ground_truth_predictions(dataset.annotation(i), with_objects) for i in range(len(dataset))])
    return out


def score_json(capsys: pytest.CaptureFixture, *args: str) -> dict:
    assert main(["score", *args, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    return json.loads(out)


@pytest.mark.parametrize("folder, fmt, n_images",
                         [("cornell-samples", "cornell", 2), ("jacquard-samples", "jacquard", 48)])
def test_ground_truth_scores_one_on_real_samples(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                                 folder: str, fmt: str, n_images: int) -> None:
    preds = gt_predictions(shared_data / folder, fmt, tmp_path / "p.json")
    result = score_json(capsys, "--data", str(shared_data / folder), "--format", fmt, "--predictions", str(preds))
    assert set(result) == {"grasp_accuracy", "per_image", "images", "made_by"}
    assert result["grasp_accuracy"] == 1.0 and result["images"] == n_images and result["made_by"] is None
    assert all(result["per_image"].values()) and len(result["per_image"]) == n_images


def test_cornell_off_by_a_quarter_turn_scores_zero(shared_data: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    dataset = open_dataset(shared_data / "cornell-samples", "cornell")
    preds = []
    for i in range(len(dataset)):
        grasps = dataset.annotation(i).grasps[:1].copy()
        grasps[:, 4] += 90.0
        preds.append(ImagePredictions(dataset.ids[i], [Detection(label=None, score=1.0, box=None, grasps=grasps,
                                                                 grasp_scores=[1.0])]))
    write_predictions(tmp_path / "p.json", preds)
    result = score_json(capsys, "--data", str(shared_data / "cornell-samples"), "--format", "cornell",
                        "--predictions", str(tmp_path / "p.json"))
    assert result["grasp_accuracy"] == 0.0


def vmrd_folder(root: Path) -> Path:
    """Three small scenes: mug + box (box without grasps), mug, cup."""
    scenes = [
        [("mug", [10, 10, 60, 50], [[35, 30, 30, 10, 0]]), ("box", [80, 20, 140, 70], [])],
        [("mug", [20, 30, 80, 70], [[50, 50, 30, 10, 45], [50, 50, 30, 10, -45]])],
        [("cup", [30, 10, 70, 60], [[50, 35, 20, 8, 90]])],
    ]
    ids = []
    for n, objects in enumerate(scenes):
        image_id = f"{n:05d}"
        grasps = [g for _, _, gs in objects for g in gs]
        owner = [k for k, (_, _, gs) in enumerate(objects) for _ in gs]
        ann = Annotation(image_id=image_id, size=(90, 160),
                         objects=tuple(GraspObject(index=k + 1, name=name, box=np.array(b, dtype=float))
                                       for k, (name, b, _) in enumerate(objects)),
                         grasps=np.array(grasps, dtype=float).reshape(-1, 5), grasp_owner=owner)
        write_sample(root, Sample(annotation=ann, image=np.zeros((90, 160, 3), dtype=np.uint8)))
        ids.append(image_id)
    write_image_sets(root, {"trainval": ids[:1], "test": ids[1:]})
    return root


def test_vmrd_ground_truth_scores_one(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    preds = gt_predictions(data, "vmrd", tmp_path / "p.json", with_objects=True)
    result = score_json(capsys, "--data", str(data), "--format", "vmrd", "--predictions", str(preds))
    assert list(result) == ["grasp_accuracy", "map_grasp", "map_object", "map_grasp_rank", "found_grasp_accuracy",
                            "per_class", "per_image", "images", "made_by"]
    assert result["map_grasp_rank"] == "object"
    paired = score_json(capsys, "--data", str(data), "--format", "vmrd", "--predictions", str(preds), "--rank", "pair")
    assert paired["map_grasp_rank"] == "pair" and paired["map_grasp"] == 1.0
    assert result["map_grasp"] == 1.0 and result["map_object"] == 1.0 and result["images"] == 3
    assert result["per_class"] == {
        "box": {"ap": 1.0, "ap_grasp": None, "found": 0, "found_grasp_accuracy": None},
        "cup": {"ap": 1.0, "ap_grasp": 1.0, "found": 1, "found_grasp_accuracy": 1.0},
        "mug": {"ap": 1.0, "ap_grasp": 1.0, "found": 2, "found_grasp_accuracy": 1.0}}
    split = score_json(capsys, "--data", str(data), "--format", "vmrd", "--predictions", str(preds),
                       "--split", "test")
    assert split["images"] == 2 and sorted(split["per_image"]) == ["00001", "00002"]
    assert sorted(split["per_class"]) == ["cup", "mug"]


def test_vmrd_human_table(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    preds = gt_predictions(data, "vmrd", tmp_path / "p.json", with_objects=True)
    dataset = open_dataset(data, "vmrd")
    first = ground_truth_predictions(dataset.load_annotation("00000"), True)
    write_predictions(preds, [first])  # only the first scene predicted
    assert main(["score", "--data", str(data), "--format", "vmrd", "--predictions", str(preds)]) == 0
    out = capsys.readouterr().out
    assert "mAP with grasp" in out and "object mAP" in out
    assert "1/3 images" in out
    mug_row = next(line for line in out.splitlines() if line.startswith("mug"))
    assert mug_row.split()[1:3] == ["0.5000", "0.5000"]
    box_row = next(line for line in out.splitlines() if line.startswith("box"))
    assert box_row.split()[1:3] == ["1.0000", "-"]


def run_bad(capsys: pytest.CaptureFixture, data: Path, fmt: str, preds: Path) -> str:
    code = main(["score", "--data", str(data), "--format", fmt, "--predictions", str(preds), "--json"])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


@pytest.mark.parametrize("text, expected", [
    ('{"images": [\n{"image": "pcd0100", "detections": [}]}', "p.json:2: not valid JSON"),
    ('{"images": [{"image": "pcd0100"}]}', "images[0]: missing key 'detections'"),
    ('{"images": [{"image": "pcd0100", "detections": [{"score": "x", "grasps": []}]}]}',
     "images[0].detections[0].score: expected a number"),
    ('{"images": [{"image": "pcd9999", "detections": []}]}', "p.json: image 'pcd9999' is not in the cornell data set"),
])
def test_bad_predictions_give_one_line_and_exit_2(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  text: str, expected: str) -> None:
    path = tmp_path / "p.json"
    path.write_text(text)
    line = run_bad(capsys, shared_data / "cornell-samples", "cornell", path)
    assert line.startswith("roigd: error: ") and expected in line


def test_missing_label_beside_labelled_detections_gives_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    path = tmp_path / "p.json"
    path.write_text('{"images": [{"image": "00001", "detections": [{"label": "mug", "score": 1, "box": [0, 0, 9, 9], '
                    '"grasps": []}, {"score": 0.5, "grasps": []}]}]}')
    assert "image '00001', detection 1: has no label" in run_bad(capsys, data, "vmrd", path)


def test_class_agnostic_predictions_on_scenes_score_grasps_only(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    path = tmp_path / "p.json"
    path.write_text('{"images": [{"image": "00001", "detections": [{"score": 1, "grasps": []}]}]}')
    assert main(["score", "--data", str(data), "--format", "vmrd", "--predictions", str(path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert "map_grasp" not in result and "grasp_accuracy" in result


def test_unknown_split_gives_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    preds = gt_predictions(data, "vmrd", tmp_path / "p.json", with_objects=True)
    code = main(["score", "--data", str(data), "--format", "vmrd", "--predictions", str(preds), "--split", "nope"])
    assert code == 2 and "unknown split 'nope'" in capsys.readouterr().err


def test_rank_choices_are_the_metrics_rankings() -> None:
    import argparse

    from roigd.cli.args import add_rank_arg
    from roigd.evaluation.metrics import RANKINGS

    parser = argparse.ArgumentParser()
    add_rank_arg(parser)
    assert tuple(parser._option_string_actions["--rank"].choices) == RANKINGS


def test_made_by_line_says_what_wrote_the_file() -> None:
    from roigd.cli.score import made_by_line

    checks = {"min_grasp_height": 0.006, "max_blockage": None, "opening_margin": None, "test_flips": ["h", "t"],
              "box_test_flips": []}
    record = {"command": "roigd eval", "model": "roigd", "step": 30, "checkpoint": "run/best.pt", "checks": checks}
    assert made_by_line(record) == ("made by: roigd eval, roigd model at step 30 from run/best.pt; grasp checks: "
                                    "reach check 0.006 m, finger-room check off, test-time flips h,t, "
                                    "object flips off, ROI votes off, grasp ROI proposal")  # an older file's
    newer = {**record, "checks": {**checks, "test_rois": 2, "grasp_roi": "box"}}
    assert made_by_line(newer).endswith("object flips off, ROI votes 2 ROIs, grasp ROI box")
    assert made_by_line(None) == "made by: not recorded in the file"
    assert made_by_line({"tool": "theirs"}) == 'made by: {"tool": "theirs"}'
    assert made_by_line({**record, "checks": {"x": 1}}).endswith('grasp checks: {"x": 1}')


def test_score_prints_who_made_the_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    preds = gt_predictions(data, "vmrd", tmp_path / "p.json", with_objects=True)
    assert main(["score", "--data", str(data), "--format", "vmrd", "--predictions", str(preds)]) == 0
    assert capsys.readouterr().out.startswith("made by: not recorded in the file\n")
