"""score(): single-object and multi-object results on a small in-memory data set."""

from __future__ import annotations

import numpy as np
import pytest

from roigd.data.base import GraspDataset
from roigd.errors import DataError
from roigd.evaluation.predictions import Detection, ImagePredictions, ground_truth_predictions
from roigd.evaluation.scoring import score
from roigd.records import Annotation, GraspObject, Sample


class MemoryDataset(GraspDataset):
    """Annotations held in memory; no pixels."""

    format_name = "memory"

    def __init__(self, annotations: list[Annotation]) -> None:
        self._annotations = {a.image_id: a for a in annotations}
        super().__init__("/nowhere", [a.image_id for a in annotations])

    def load_annotation(self, image_id: str) -> Annotation:
        return self._annotations[image_id]

    def load_sample(self, image_id: str) -> Sample:
        raise AssertionError("scoring must not read pixels")


def obj(index: int, name: str, x: float) -> GraspObject:
    return GraspObject(index=index, name=name, box=np.array([x, 0.0, x + 60.0, 60.0]))


def centre_grasp(x: float, theta: float = 0.0) -> list[float]:
    return [x + 30.0, 30.0, 30.0, 10.0, theta]


def single_object_set() -> MemoryDataset:
    anns = [Annotation(image_id=f"im{i}", size=(480, 640), objects=(obj(1, "object", 100.0 * i),),
                       grasps=[centre_grasp(100.0 * i), centre_grasp(100.0 * i, 60.0)], grasp_owner=[0, 0])
            for i in range(4)]
    return MemoryDataset(anns)


def scene_set() -> MemoryDataset:
    a = Annotation(image_id="s0", size=(480, 640), objects=(obj(1, "mug", 0.0), obj(2, "box", 200.0)),
                   grasps=[centre_grasp(0.0)], grasp_owner=[0])
    b = Annotation(image_id="s1", size=(480, 640), objects=(obj(1, "mug", 300.0),),
                   grasps=[centre_grasp(300.0)], grasp_owner=[0])
    return MemoryDataset([a, b])


def grasp_only(image_id: str, grasps: list[list[float]], score: float = 0.9) -> ImagePredictions:
    det = Detection(label=None, score=score, box=None, grasps=grasps,
                    grasp_scores=np.linspace(1.0, 0.5, len(grasps)))
    return ImagePredictions(image_id, [det])


def test_single_object_ground_truth_scores_one() -> None:
    data = single_object_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i), with_objects=False) for i in data.ids}
    result = score(data, preds)
    assert result.to_dict() == {"grasp_accuracy": 1.0, "per_image": {i: True for i in data.ids}, "images": 4}


def test_single_object_top1_and_missing_images() -> None:
    data = single_object_set()
    preds = {
        "im0": grasp_only("im0", [centre_grasp(0.0, -45.0), centre_grasp(0.0)]),  # only the 2nd is right
        "im1": ImagePredictions("im1", [
            Detection(label=None, score=0.2, box=None, grasps=[centre_grasp(100.0, 90.0)], grasp_scores=[1.0]),
            Detection(label=None, score=0.8, box=None, grasps=[centre_grasp(100.0, 70.0)], grasp_scores=[1.0])]),
        "im2": ImagePredictions("im2", []),
    }
    result = score(data, preds)
    assert result.per_image == {"im0": False, "im1": True, "im2": False, "im3": False}
    assert result.grasp_accuracy == 0.25
    assert not result.multi_object


def test_split_ids_limit_the_images_and_other_predictions_are_ignored() -> None:
    data = single_object_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i), with_objects=False) for i in data.ids}
    result = score(data, preds, split_ids=["im3", "im1"])
    assert result.images == 2 and result.per_image == {"im3": True, "im1": True}


def test_unknown_image_names_the_predictions_file_and_id() -> None:
    with pytest.raises(DataError, match=r"^preds\.json: image 'im9' is not in the memory data set"):
        score(single_object_set(), {"im9": grasp_only("im9", [centre_grasp(0.0)])}, source="preds.json")


def test_scene_ground_truth_scores_one_and_no_grasp_class_is_null() -> None:
    data = scene_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i)) for i in data.ids}
    result = score(data, preds).to_dict()
    assert list(result) == ["grasp_accuracy", "map_grasp", "map_object", "map_grasp_rank", "found_grasp_accuracy",
                            "per_class", "per_image", "images"]
    assert result["map_grasp"] == 1.0 and result["map_object"] == 1.0 and result["grasp_accuracy"] == 1.0
    assert result["found_grasp_accuracy"] == 1.0
    assert result["per_class"]["mug"] == {"ap": 1.0, "ap_grasp": 1.0, "found": 2, "found_grasp_accuracy": 1.0}
    assert result["per_class"]["box"]["ap"] == 1.0 and np.isnan(result["per_class"]["box"]["ap_grasp"])
    assert result["per_class"]["box"]["found"] == 0 and np.isnan(result["per_class"]["box"]["found_grasp_accuracy"])
    assert result["per_image"] == {"s0": True, "s1": True} and result["images"] == 2


def test_scene_missing_image_leaves_its_objects_unmatched() -> None:
    data = scene_set()
    preds = {"s0": ground_truth_predictions(data.load_annotation("s0"))}
    result = score(data, preds)
    assert result.per_class["mug"].ap == 0.5 and result.per_class["mug"].n_gt == 2
    assert result.per_class["box"].ap == 1.0
    assert result.map_object == 0.75 and result.map_grasp == 0.5
    assert result.per_image == {"s0": True, "s1": False}


def test_labels_on_single_object_data_switch_to_object_scoring() -> None:
    data = single_object_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i)) for i in data.ids}
    result = score(data, preds)
    assert result.multi_object and result.map_grasp == 1.0 and list(result.per_class) == ["object"]


def test_class_agnostic_scene_predictions_score_grasps_only() -> None:
    data = scene_set()
    preds = {"s1": grasp_only("s1", [centre_grasp(300.0)])}
    result = score(data, preds, source="p.json")
    assert not result.multi_object and "map_grasp" not in result.to_dict()


def test_scene_detection_without_label_beside_labelled_ones_is_an_error() -> None:
    data = scene_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i)) for i in data.ids}
    preds["s1"] = ImagePredictions("s1", [*preds["s1"].detections, *grasp_only("s1", [centre_grasp(300.0)]).detections])
    with pytest.raises(DataError, match=r"p\.json: image 's1', detection \d+: has no label"):
        score(data, preds, source="p.json")


def test_predicted_class_without_ground_truth_is_not_listed() -> None:
    data = scene_set()
    preds = {i: ground_truth_predictions(data.load_annotation(i)) for i in data.ids}
    knife = Detection(label="knife", score=0.99, box=[0, 0, 60, 60], grasps=[centre_grasp(0.0)], grasp_scores=[1])
    preds["s0"] = ImagePredictions("s0", [*preds["s0"].detections, knife])
    result = score(data, preds)
    assert sorted(result.per_class) == ["box", "mug"] and result.map_object == 1.0
    assert result.per_image["s0"]  # the knife's grasp lies on the mug's grasp
