"""Labels checked in simulation: labelled grasps lift their owner, random ones mostly do not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roigd.cli.main import main
from roigd.data.vmrd import VMRDDataset
from roigd.errors import UsageError
from roigd.evaluation.predictions import Detection, ImagePredictions, ground_truth_predictions, write_predictions
from roigd.synth.verify import NO_GRASP, NO_MATCH, OFF_OBJECTS, verify, verify_predictions


def test_small_verify_run(small_set):
    report = verify(small_set, sample=8, seed=1)
    assert report.count("label") == 8 and report.count("random") == 8
    assert report.share("label") >= 0.75
    assert report.share("label") > report.share("random")


def test_verify_cli_json(small_set, capsys):
    assert main(["synth-verify", str(small_set), "--sample", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["labels"] == 3 and 0.0 <= result["label_success"] <= 1.0


def _labelled_as_predictions(annotation, with_objects):
    """The image's ground truth as predictions, objects without grasps left out (so the top-1 grasp is a label)."""
    truth = ground_truth_predictions(annotation, with_objects=with_objects)
    return ImagePredictions(annotation.image_id, [d for d in truth.detections if d.grasps.shape[0]])


def _write(path, preds):
    write_predictions(path, preds)
    return path


def test_predicted_grasps_are_executed_on_the_object_under_them(small_set, tmp_path, capsys):
    dataset = VMRDDataset(small_set)
    labelled = [dataset.annotation(i) for i in range(len(dataset)) if dataset.annotation(i).grasps.shape[0]]
    truth = {a.image_id: _labelled_as_predictions(a, with_objects=False) for a in labelled}
    report = verify_predictions(small_set, truth).to_dict()
    assert report["images"] == len(labelled) and report["rectangle_accuracy"] == 1.0
    assert report["lift_success"] >= 0.5
    assert sum(row["images"] for row in report["by_category"].values()) == len(labelled)
    # A grasp at the image corner lies on no object; an image without a prediction has no grasp.
    first = labelled[0].image_id
    corner = Detection(label=None, score=1.0, box=None, grasps=np.array([[1.0, 1.0, 30.0, 10.0, 0.0]]),
                       grasp_scores=np.ones(1))
    off = verify_predictions(small_set, {first: ImagePredictions(first, [corner])}).to_dict()
    assert off["lift_success"] == 0.0 and off["outcomes"][OFF_OBJECTS] == 1
    assert off["outcomes"][NO_GRASP] == len(labelled) - 1
    path = _write(tmp_path / "truth.json", truth)
    assert main(["synth-verify", str(small_set), "--predictions", str(path), "--split", "test", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    test_ids = [i for i in dataset.split_ids("test") if dataset.annotation(dataset.position(i)).grasps.shape[0]]
    assert result["images"] == len(test_ids) and result["rectangle_accuracy"] == 1.0
    assert main(["synth-verify", str(small_set), "--predictions", str(path)]) == 0
    assert "wrong by the rectangle metric" in capsys.readouterr().out


def test_a_detection_s_grasp_is_executed_on_the_object_its_box_found(small_set):
    dataset = VMRDDataset(small_set)
    labelled = [dataset.annotation(i) for i in range(len(dataset)) if dataset.annotation(i).grasps.shape[0]]
    with_boxes = {a.image_id: _labelled_as_predictions(a, with_objects=True) for a in labelled}
    report = verify_predictions(small_set, with_boxes).to_dict()
    assert report["rectangle_accuracy"] == 1.0 and report["lift_success"] >= 0.5
    # The right object's grasp under a box that found no object: not executed, a failure.
    first = labelled[0]
    own = first.grasps_of(int(first.grasp_owner[0]))
    lost = Detection(label=first.objects[0].name, score=1.0, box=np.array([0.0, 0.0, 5.0, 5.0]), grasps=own,
                     grasp_scores=np.ones(own.shape[0]))
    result = verify_predictions(small_set, {first.image_id: ImagePredictions(first.image_id, [lost])}).to_dict()
    assert result["outcomes"][NO_MATCH] == 1 and result["by_category"]["(none)"]["rectangle_right"] == 1


def test_the_joint_pick_executes_the_detection_with_the_best_object_times_grasp_score(small_set, tmp_path, capsys):
    dataset = VMRDDataset(small_set)
    first = next(dataset.annotation(i) for i in range(len(dataset)) if dataset.annotation(i).grasps.shape[0])
    own = first.grasps_of(int(first.grasp_owner[0]))
    obj = first.objects[int(first.grasp_owner[0])]
    right = Detection(label=obj.name, score=0.6, box=obj.box, grasps=own[:1], grasp_scores=np.full(1, 0.9))
    lost = Detection(label=obj.name, score=0.9, box=np.array([0.0, 0.0, 5.0, 5.0]), grasps=own[:1],
                     grasp_scores=np.full(1, 0.1))
    predictions = {first.image_id: ImagePredictions(first.image_id, [lost, right])}
    # (the other labelled images have no prediction: no grasp, a failure, nothing executed)
    by_object = verify_predictions(small_set, predictions).to_dict()
    assert by_object["pick"] == "object" and by_object["outcomes"][NO_MATCH] == 1  # the best-scored box found none
    joint = verify_predictions(small_set, predictions, pick="joint").to_dict()
    assert joint["pick"] == "joint" and NO_MATCH not in joint["outcomes"]  # 0.6 x 0.9 > 0.9 x 0.1: the real one
    assert joint["by_category"][obj.name] == {"images": 1, "lifted": int(joint["lift_success"] > 0),
                                               "rectangle_right": 1}
    path = _write(tmp_path / "two.json", predictions)
    assert main(["synth-verify", str(small_set), "--predictions", str(path), "--pick", "joint", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["outcomes"] == joint["outcomes"]
    assert main(["synth-verify", str(small_set), "--sample", "2", "--pick", "joint"]) == 2
    assert "--pick goes with --predictions" in capsys.readouterr().err
    with pytest.raises(UsageError, match="unknown pick rule 'box'"):
        verify_predictions(small_set, predictions, pick="box")


def test_bad_prediction_runs(small_set, tmp_path, capsys):
    alien = _write(tmp_path / "alien.json", [ImagePredictions("no-such-image", [])])
    assert main(["synth-verify", str(small_set), "--predictions", str(alien)]) == 2
    err = capsys.readouterr().err
    assert "alien.json" in err and "no-such-image" in err
    assert main(["synth-verify", str(small_set), "--sample", "2", "--split", "test"]) == 2
    assert "--split goes with --predictions" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["synth-verify", str(small_set), "--sample", "2", "--predictions", str(alien)])
