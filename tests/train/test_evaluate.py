"""Converting model outputs into predictions."""

from __future__ import annotations

import torch

from roigd.data.torch_dataset import LabelMap
from roigd.train.evaluate import to_image_predictions


def _output(labels, scores, grasp_scores):
    n, k = len(labels), len(grasp_scores[0]) if grasp_scores else 0
    return {"boxes": torch.tensor([[1.0, 2.0, 30.0, 40.0]] * n), "labels": torch.tensor(labels),
            "scores": torch.tensor(scores), "grasp_scores": torch.tensor(grasp_scores).reshape(n, k),
            "grasps": torch.arange(n * k * 5, dtype=torch.float32).reshape(n, k, 5) + 1.0}


def test_detections_best_first_with_class_names():
    out = to_image_predictions(_output([2, 1], [0.3, 0.9], [[0.5, 0.7], [0.9, 0.1]]), "img", LabelMap(("a", "b")))
    assert out.image_id == "img"
    assert [round(d.score, 6) for d in out.detections] == [0.9, 0.3]
    assert [d.label for d in out.detections] == ["a", "b"]
    second = out.detections[1]
    assert second.grasp_scores.tolist() == [0.699999988079071, 0.5]
    assert second.grasps[0, 0] == 6.0 and second.box.tolist() == [1.0, 2.0, 30.0, 40.0]


def test_class_agnostic_detections_have_no_label_or_box():
    fcgn = to_image_predictions(_output([0], [1.0], [[0.8, 0.2]]), "img", LabelMap(("a",)))
    agnostic = to_image_predictions(_output([1], [0.5], [[0.8]]), "img", LabelMap(("object",), agnostic=True))
    for pred in (fcgn, agnostic):
        assert pred.detections[0].label is None and pred.detections[0].box is None


def test_objects_without_grasps_and_images_without_objects():
    empty = to_image_predictions(_output([], [], []), "none", LabelMap(("a",)))
    assert empty.detections == ()
    boxes_only = to_image_predictions(_output([1], [0.4], [[]]), "x", LabelMap(("a",)))
    assert boxes_only.detections[0].grasps.shape == (0, 5)
