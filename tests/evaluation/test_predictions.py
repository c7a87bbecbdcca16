"""Predictions file: round trip, and a one-line DataError for each kind of bad file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roigd.errors import DataError
from roigd.evaluation.predictions import (
    Detection,
    ImagePredictions,
    joint_pick,
    read_predictions,
    read_predictions_file,
    to_json_dict,
    write_predictions,
)


def example() -> list[ImagePredictions]:
    mug = Detection(label="mug", score=0.9, box=[10, 20, 110, 90],
                    grasps=[[50, 50, 30, 10, 45], [60, 55, 20, 10, 200]], grasp_scores=[0.8, 0.7])
    bare = Detection(label=None, score=0.4, box=None, grasps=np.zeros((0, 5)), grasp_scores=[])
    return [ImagePredictions("a", [mug, bare]), ImagePredictions("b", [])]


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "preds.json"
    write_predictions(path, example())
    back = read_predictions(path)
    assert list(back) == ["a", "b"]
    mug, bare = back["a"].detections
    assert mug.label == "mug" and mug.score == 0.9
    np.testing.assert_array_equal(mug.box, [10, 20, 110, 90])
    np.testing.assert_allclose(mug.grasps, [[50, 50, 30, 10, 45], [60, 55, 20, 10, 20]])  # 200 -> 20
    np.testing.assert_array_equal(mug.grasp_scores, [0.8, 0.7])
    assert bare.label is None and bare.box is None and bare.top_grasp is None
    assert back["b"].detections == ()
    assert json.loads(path.read_text()) == to_json_dict(back)
    write_predictions(path, back)  # a dict works too
    assert list(read_predictions(path)) == ["a", "b"]
    assert read_predictions_file(path).made_by is None


def test_made_by_goes_first_and_comes_back(tmp_path: Path) -> None:
    path = tmp_path / "preds.json"
    made_by = {"command": "roigd eval", "model": "roigd", "step": 3, "checkpoint": None,
               "checks": {"test_flips": ["h", "t"], "max_blockage": 0.005}}
    write_predictions(path, example(), made_by)
    assert path.read_text().startswith('{"made_by": {"command": "roigd eval"')
    back = read_predictions_file(path)
    assert back.made_by == made_by and list(back.images) == ["a", "b"]
    assert json.loads(path.read_text()) == to_json_dict(back.images, made_by)
    write_predictions(path, [], made_by)
    assert read_predictions_file(path) == type(back)(images={}, made_by=made_by)


def test_best_detection_is_highest_score_first_of_equals() -> None:
    g = np.array([[1.0, 1, 1, 1, 0]])
    dets = [Detection(label=None, score=s, box=None, grasps=g * (i + 1), grasp_scores=[1.0])
            for i, s in enumerate([0.2, 0.7, 0.7])]
    best = ImagePredictions("x", dets).best()
    assert best is dets[1]
    assert ImagePredictions("x", []).best() is None


def test_writer_refuses_repeated_image(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_predictions(tmp_path / "p.json", [ImagePredictions("a", []), ImagePredictions("a", [])])
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize("kwargs", [
    {"score": float("nan")},
    {"box": [1, 2, 3]},
    {"box": [10, 0, 5, 5]},
    {"grasps": [[0, 0, -1, 1, 0]]},
    {"grasp_scores": [0.5, 0.6]},
    {"grasp_scores": [0.5]},
    {"label": 3},
])
def test_detection_rejects_bad_values(kwargs: dict) -> None:
    base = {"label": "mug", "score": 0.5, "box": [0, 0, 1, 1], "grasps": [[0, 0, 1, 1, 0], [1, 1, 1, 1, 0]],
            "grasp_scores": [0.9, 0.8]}
    with pytest.raises(ValueError):
        Detection(**{**base, **kwargs})


def good_grasp(score: float = 0.9) -> dict:
    return {"x": 1, "y": 2, "w": 3, "h": 4, "theta": 5, "score": score}


def good_detection(**change: object) -> dict:
    return {"label": "mug", "score": 0.5, "box": [0, 0, 10, 10], "grasps": [good_grasp()], **change}


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.json"
    path.write_text(text)
    return path


def images(*entries: dict) -> str:
    return json.dumps({"images": list(entries)})


BAD_FILES = {
    "not json": ('{"images": [\n  {"image": "a",\n   "detections": [}\n]}', r"bad\.json:3: not valid JSON"),
    "empty": ("", r"bad\.json:1: not valid JSON"),
    "top not object": ("[]", r"expected an object, got an array"),
    "no images key": ('{"imgs": []}', r"missing key 'images'"),
    "extra top key": ('{"images": [], "x": 1}', r"unknown key 'x'"),
    "made_by not object": ('{"made_by": "me", "images": []}', r"made_by: expected an object, got a string"),
    "images not list": ('{"images": {}}', r"images: expected an array, got an object"),
    "missing detections": (images({"image": "a"}), r"images\[0\]: missing key 'detections'"),
    "id not string": (images({"image": 7, "detections": []}), r"images\[0\]\.image: expected a non-empty string"),
    "empty id": (images({"image": "", "detections": []}), r"images\[0\]\.image: expected a non-empty string"),
    "listed twice": (images({"image": "a", "detections": []}, {"image": "b", "detections": []},
                            {"image": "a", "detections": []}),
                     r"images\[2\]: image 'a' listed twice \(first at images\[0\]\)"),
    "score string": (images({"image": "a", "detections": [good_detection(score="high")]}),
                     r"images\[0\]\.detections\[0\]\.score: expected a number, got a string"),
    "score bool": (images({"image": "a", "detections": [good_detection(score=True)]}),
                   r"\.score: expected a number, got true/false"),
    "score nan": ('{"images": [{"image": "a", "detections": [{"score": NaN, "grasps": []}]}]}',
                  r"\.score: not a finite number \(nan\)"),
    "theta infinite": ('{"images": [{"image": "a", "detections": [{"score": 1, "grasps": '
                       '[{"x": 1, "y": 2, "w": 3, "h": 4, "theta": Infinity, "score": 1}]}]}]}',
                       r"grasps\[0\]\.theta: not a finite number"),
    "huge number": ('{"images": [{"image": "a", "detections": [{"score": 1e999, "grasps": []}]}]}',
                    r"\.score: not a finite number"),
    "box length": (images({"image": "a", "detections": [good_detection(box=[0, 0, 10])]}),
                   r"\.box: expected 4 numbers \[x1, y1, x2, y2\], got 3"),
    "box inverted": (images({"image": "a", "detections": [good_detection(box=[10, 0, 0, 10])]}),
                     r"\.box: needs x1 <= x2 and y1 <= y2"),
    "box entry string": (images({"image": "a", "detections": [good_detection(box=[0, "0", 1, 1])]}),
                         r"\.box\[1\]: expected a number, got a string"),
    "label number": (images({"image": "a", "detections": [good_detection(label=3)]}),
                     r"\.label: expected a string or null, got a number"),
    "grasp missing key": (images({"image": "a", "detections": [good_detection(grasps=[{"x": 1}])]}),
                          r"grasps\[0\]: missing key 'y'"),
    "grasp typo": (images({"image": "a", "detections": [good_detection(grasps=[{**good_grasp(), "thetha": 1}])]}),
                   r"grasps\[0\]: unknown key 'thetha'"),
    "grasps not list": (images({"image": "a", "detections": [good_detection(grasps={})]}),
                        r"\.grasps: expected an array, got an object"),
    "negative w": (images({"image": "a", "detections": [good_detection(grasps=[{**good_grasp(), "w": -3}])]}),
                   r"grasps\[0\]: w and h must be >= 0"),
    "not best first": (images({"image": "a",
                                "detections": [good_detection(grasps=[good_grasp(0.2), good_grasp(0.5)])]}),
                       r"grasps\[1\]: grasps must be best first"),
    "detection not object": (images({"image": "a", "detections": [3]}),
                             r"detections\[0\]: expected an object, got a number"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_file_gives_one_line_data_error(tmp_path: Path, name: str) -> None:
    text, pattern = BAD_FILES[name]
    path = write(tmp_path, text)
    with pytest.raises(DataError, match=pattern) as info:
        read_predictions(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))


def test_missing_and_undecodable_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no such file"):
        read_predictions(tmp_path / "nope.json")
    path = tmp_path / "latin.json"
    path.write_bytes(b'{"images": ["\xff"]}')
    with pytest.raises(DataError, match="cannot read"):
        read_predictions(path)


def test_label_and_box_may_be_null_or_left_out(tmp_path: Path) -> None:
    path = write(tmp_path, images({"image": "a", "detections": [
        {"score": 1, "grasps": [good_grasp()]}, {"label": None, "box": None, "score": 0.5, "grasps": []}]}))
    dets = read_predictions(path)["a"].detections
    assert [(d.label, d.box) for d in dets] == [(None, None), (None, None)]


def test_errors_name_the_right_grasp_after_empty_detections(tmp_path: Path) -> None:
    empty = good_detection(grasps=[])
    later = good_detection(grasps=[good_grasp(0.9), {**good_grasp(0.8), "h": -1}])
    path = write(tmp_path, images({"image": "a", "detections": [good_detection(), empty]},
                                  {"image": "b", "detections": [empty, empty, later]}))
    with pytest.raises(DataError, match=r"images\[1\]\.detections\[2\]\.grasps\[1\]: w and h must be >= 0"):
        read_predictions(path)


def test_grasp_order_is_checked_within_each_detection_only(tmp_path: Path) -> None:
    low = good_detection(grasps=[good_grasp(0.2), good_grasp(0.1)])
    high = good_detection(grasps=[good_grasp(0.9), good_grasp(0.8)])
    path = write(tmp_path, images({"image": "a", "detections": [low, high]}))
    dets = read_predictions(path)["a"].detections
    assert [d.grasp_scores.tolist() for d in dets] == [[0.2, 0.1], [0.9, 0.8]]


def test_huge_integer_is_not_finite(tmp_path: Path) -> None:
    huge = "1" + "0" * 400
    path = write(tmp_path, '{"images": [{"image": "a", "detections": [{"score": 1, "grasps": '
                           '[{"x": 1, "y": 2, "w": ' + huge + ', "h": 4, "theta": 0, "score": 1}]}]}]}')
    with pytest.raises(DataError, match=r"grasps\[0\]\.w: not a finite number"):
        read_predictions(path)


def test_detections_are_read_only(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    write_predictions(path, example())
    for det in [*read_predictions(path)["a"].detections, *example()[0].detections]:
        with pytest.raises(ValueError):
            det.grasps[0, 0] = 5.0


def test_pick_rules_choose_the_detection_a_robot_executes() -> None:
    def det(score, grasp_scores):
        n = len(grasp_scores)
        return Detection(label="mug", score=score, box=[0, 0, 10, 10], grasps=np.full((n, 5), 5.0),
                         grasp_scores=grasp_scores)

    sure_object_bad_grasp, good_both, no_grasp = det(0.9, [0.2]), det(0.7, [0.8, 0.1]), det(0.95, [])
    image = ImagePredictions("a", [sure_object_bad_grasp, good_both, no_grasp])
    assert image.pick() is no_grasp and image.pick("object") is image.best()
    assert image.pick("joint") is good_both  # 0.7 * 0.8 > 0.9 * 0.2; no grasp, no part
    tie = ImagePredictions("t", [det(0.5, [0.4]), det(0.4, [0.5])])
    assert tie.pick("joint") is tie.detections[0]  # the first of equals
    assert ImagePredictions("e", [no_grasp]).pick("joint") is None
    assert ImagePredictions("f", []).pick("joint") is None and ImagePredictions("f", []).pick() is None
    with pytest.raises(ValueError, match="unknown pick rule 'grasp'"):
        image.pick("grasp")
    assert joint_pick([], []) is None and joint_pick([0.5, 0.6], [np.array([0.2]), np.array([0.1])]) == 0
