"""The Python API on every kind of image input, and the grasp choice rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from roigd.api import DetectedObject, DetectionResult, Detector
from roigd.errors import DataError, UsageError
from roigd.evaluation.predictions import read_predictions, write_predictions

NAMES = ("ball", "mug")


@pytest.fixture(scope="module")
def detector(tiny_checkpoint, tmp_path_factory):
    torch.set_num_threads(1)
    return Detector.load(tiny_checkpoint(tmp_path_factory.mktemp("api") / "tiny.pt"))


def _check(result: DetectionResult, height: int, width: int) -> None:
    assert result.image.shape == (height, width, 3)
    assert result.objects, "an untrained model with threshold 0 keeps detections"
    scores = [o.score for o in result.objects]
    assert scores == sorted(scores, reverse=True)
    for obj in result.objects:
        assert obj.name in NAMES and obj.box.shape == (4,) and obj.grasps.shape[1] == 5
        assert obj.grasps.shape[0] == obj.grasp_scores.shape[0]
        assert np.all(np.diff(obj.grasp_scores) <= 0)
        assert 0 <= obj.box[0] <= obj.box[2] <= width and 0 <= obj.box[1] <= obj.box[3] <= height


def test_inputs_of_every_kind(detector, tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "a.png")
    results = [detector(rgb), detector(Image.fromarray(rgb)), detector(tmp_path / "a.png"),
               detector(str(tmp_path / "a.png"))]
    for result in results:
        _check(result, 60, 80)
    np.testing.assert_allclose(results[0].objects[0].box, results[2].objects[0].box)
    rgba = np.concatenate([rgb, np.full((60, 80, 1), 7, np.uint8)], axis=2)
    np.testing.assert_allclose(detector(rgba).objects[0].box, results[0].objects[0].box)
    grey = rgb[..., 0]
    _check(detector(grey), 60, 80)
    _check(detector(Image.fromarray(grey)), 60, 80)


def test_tiny_and_large_images(detector):
    _check(detector(np.full((8, 8, 3), 90, np.uint8)), 8, 8)
    big = np.random.default_rng(1).integers(0, 255, (1500, 2000, 3), dtype=np.uint8)
    _check(detector(big), 1500, 2000)


def test_bad_inputs(detector, tmp_path):
    with pytest.raises(DataError, match="no such file"):
        detector(tmp_path / "missing.png")
    with pytest.raises(UsageError, match="uint8"):
        detector(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(UsageError, match="shape"):
        detector(np.zeros((8, 8, 2), np.uint8))
    with pytest.raises(DataError, match="does not match"):
        detector(np.zeros((8, 8, 3), np.uint8), depth=np.ones((9, 8)))
    with pytest.raises(DataError, match="float array of metres"):
        detector(np.zeros((8, 8, 3), np.uint8), depth=np.full((8, 8), 600, np.uint16))


def test_depth_models_need_depth(tiny_checkpoint, tmp_path):
    det = Detector.load(tiny_checkpoint(tmp_path / "rgd.pt", input_mode="rgd"))
    assert det.needs_depth
    with pytest.raises(UsageError, match="needs a depth"):
        det(np.zeros((32, 32, 3), np.uint8))
    depth = np.full((32, 32), 0.7, np.float32)
    depth[:4] = np.nan
    _check(det(np.zeros((32, 32, 3), np.uint8), depth=depth), 32, 32)
    seeing = Detector.load(tiny_checkpoint(tmp_path / "seeing.pt", grasp_depth=True))
    assert seeing.needs_depth
    with pytest.raises(UsageError, match=r"grasp head sees depth \(grasp_depth\): it needs a depth image"):
        seeing(np.zeros((32, 32, 3), np.uint8))
    _check(seeing(np.zeros((32, 32, 3), np.uint8), depth=depth), 32, 32)


def test_the_reach_check_needs_depth_and_passes_low_grasps_over(tiny_checkpoint, tmp_path):
    path = tiny_checkpoint(tmp_path / "rgb.pt")
    plain, checked = Detector.load(path), Detector.load(path, min_grasp_height=0.006)
    assert not plain.needs_depth and checked.needs_depth
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    with pytest.raises(UsageError, match="reach check"):
        checked(rgb)
    depth = np.full((48, 64), 0.7, np.float32)
    depth[:, :20] -= 0.02  # a block 2 cm high over the left 20 columns; the rest is table
    before, after = plain(rgb, depth=depth), checked(rgb, depth=depth)
    _check(after, 48, 64)
    assert [o.score for o in after.objects] == [o.score for o in before.objects]
    for obj in after.objects:  # reachable grasps first: on the block, unless none of the candidates was
        on_block = obj.grasps[:, 0] < 19.5
        if not on_block[0]:
            assert not on_block.any()
    assert sum(o.grasps[0, 0] < 19.5 for o in after.objects) > sum(o.grasps[0, 0] < 19.5 for o in before.objects)


def test_default_model_missing_is_a_usage_error(monkeypatch, tmp_path):
    import roigd.train.evaluate as evaluate

    monkeypatch.setattr(evaluate, "DEFAULT_CHECKPOINT", tmp_path / "none.pt")
    with pytest.raises(UsageError, match="no default model"):
        Detector.load()


def test_draw_and_predictions_round_trip(detector, tmp_path):
    result = detector(np.full((40, 50, 3), 120, np.uint8))
    picture = result.draw()
    assert picture.size == (50, 40) and picture.mode == "RGB"
    write_predictions(tmp_path / "p.json", [result.to_predictions("img")])
    back = read_predictions(tmp_path / "p.json")["img"]
    assert len(back.detections) == len(result.objects)
    np.testing.assert_allclose(back.detections[0].grasps, result.objects[0].grasps)


def _obj(name, score, box, grasps, grasp_scores):
    return DetectedObject(name=name, score=score, box=np.asarray(box, float), grasps=np.asarray(grasps, float),
                          grasp_scores=np.asarray(grasp_scores, float))


def test_grasp_for_follows_the_paper():
    mug = _obj("mug", 0.9, [0, 0, 100, 100],
               [[10, 10, 20, 10, 0], [45, 50, 20, 10, 30], [52, 52, 20, 10, 0], [50, 50, 20, 10, 10]],
               [0.95, 0.8, 0.6, 0.4])
    weaker_mug = _obj("mug", 0.5, [200, 0, 300, 100], [[250, 50, 20, 10, 0]], [0.99])
    ball = _obj("ball", 0.95, [0, 0, 10, 10], [[5, 5, 4, 4, 0]], [0.3])
    result = DetectionResult(objects=[ball, mug, weaker_mug], image=np.zeros((100, 300, 3), np.uint8),
                             depth=None, class_names=NAMES)
    choice = result.grasp_for("mug")
    assert choice.obj is mug  # the best-scored mug, not the one with the best grasp
    np.testing.assert_allclose(choice.grasp, [52, 52, 20, 10, 0])  # closest to the centre with score > 0.5
    assert choice.score == pytest.approx(0.6)
    np.testing.assert_allclose(result.grasp_for("mug", min_score=0.7).grasp, [45, 50, 20, 10, 30])
    assert result.grasp_for("ball") is None  # no grasp above 0.5
    assert choice.above_threshold
    fallback = result.grasp_for("ball", fallback=True)  # the best-scored grasp, flagged
    assert fallback.obj is ball and not fallback.above_threshold and fallback.score == pytest.approx(0.3)
    bare = _obj("ball", 0.9, [0, 0, 10, 10], np.zeros((0, 5)), [])
    assert DetectionResult([bare], result.image, None, NAMES).grasp_for("ball", fallback=True) is None
    assert DetectionResult([ball], result.image, None, NAMES).grasp_for("mug") is None
    with pytest.raises(UsageError, match="unknown class 'cup'"):
        result.grasp_for("cup")


def test_grasp_for_by_score_takes_the_best_scored_grasp_above_the_threshold():
    mug = _obj("mug", 0.9, [0, 0, 100, 100], [[10, 10, 20, 10, 0], [50, 50, 20, 10, 10], [52, 52, 20, 10, 0]],
               [0.6, 0.4, 0.95])
    result = DetectionResult(objects=[mug], image=np.zeros((100, 100, 3), np.uint8), depth=None, class_names=NAMES)
    np.testing.assert_allclose(result.grasp_for("mug", rule="score").grasp, [52, 52, 20, 10, 0])
    np.testing.assert_allclose(result.grasp_for("mug", min_score=0.96, fallback=True, rule="score").grasp,
                               [10, 10, 20, 10, 0])  # fallback: the first (best-ranked) grasp, as with "centre"
    with pytest.raises(UsageError, match="unknown grasp rule 'nearest'"):
        result.grasp_for("mug", rule="nearest")


def test_grasp_for_leaves_out_objects_below_the_object_score_bound():
    mug = _obj("mug", 0.9, [0, 0, 100, 100], [[50, 50, 20, 10, 0]], [0.8])
    ball = _obj("ball", 0.4, [0, 0, 10, 10], [[5, 5, 4, 4, 0]], [0.9])
    result = DetectionResult(objects=[mug, ball], image=np.zeros((100, 100, 3), np.uint8), depth=None,
                             class_names=NAMES)
    assert result.grasp_for("ball", min_object_score=0.5, fallback=True) is None
    assert result.grasp_for("ball", min_object_score=0.4).obj is ball  # the bound is inclusive
    assert result.grasp_for("mug", min_object_score=0.5).obj is mug


def test_best_grasp_takes_the_highest_object_score_times_grasp_score():
    sure_mug = _obj("mug", 0.9, [0, 0, 100, 100], [[50, 50, 20, 10, 0], [40, 40, 20, 10, 0]], [0.3, 0.2])
    ball = _obj("ball", 0.7, [0, 0, 10, 10], [[5, 5, 4, 4, 0]], [0.8])
    bare = _obj("mug", 0.99, [0, 0, 10, 10], np.zeros((0, 5)), [])
    result = DetectionResult(objects=[bare, sure_mug, ball], image=np.zeros((100, 100, 3), np.uint8), depth=None,
                             class_names=NAMES)
    choice = result.best_grasp()
    assert choice.obj is ball and choice.score == pytest.approx(0.8) and choice.above_threshold
    np.testing.assert_allclose(choice.grasp, [5, 5, 4, 4, 0])
    only_mug = result.best_grasp(min_object_score=0.8)  # the ball is left out; the mug's best grasp, under 0.5
    assert only_mug.obj is sure_mug and not only_mug.above_threshold
    np.testing.assert_allclose(only_mug.grasp, [50, 50, 20, 10, 0])
    assert result.best_grasp(min_object_score=0.95) is None  # the one object left has no grasp
    assert DetectionResult([], result.image, None, NAMES).best_grasp() is None


def test_detector_is_exported_at_the_top_level() -> None:
    import roigd

    assert roigd.Detector is Detector and roigd.DetectionResult is DetectionResult
