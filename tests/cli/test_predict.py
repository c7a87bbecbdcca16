"""``roigd predict``: pictures, the predictions JSON with 3-D poses, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from roigd.cli.main import main
from roigd.evaluation.predictions import parse_predictions, read_predictions_file

H, W = 48, 64


@pytest.fixture(scope="module")
def files(tiny_checkpoint, tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("predict")
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(root / f"{name}.png")
        np.save(root / f"{name}.npy", np.full((H, W), 0.6, np.float32))
    (root / "K.json").write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5, "width": W,
                                             "height": H}))
    return root, tiny_checkpoint(root / "tiny.pt")


def test_json_pictures_and_poses(files, tmp_path, capsys):
    root, ckpt = files
    code = main(["predict", str(root / "a.png"), str(root / "b.png"), "--depth", str(root / "a.npy"),
                 str(root / "b.npy"), "--intrinsics", str(root / "K.json"), "--checkpoint", str(ckpt),
                 "--out", str(tmp_path / "out"), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"images", "poses", "made_by"}
    assert out["made_by"]["command"] == "roigd predict" and out["made_by"]["checkpoint"] == str(ckpt)
    assert out["made_by"]["checks"]["test_flips"] == [] and out["made_by"]["checks"]["max_blockage"] is None
    parsed = parse_predictions({"images": out["images"]}, "stdout")
    assert set(parsed) == {"a", "b"} and parsed["a"].detections
    written_file = read_predictions_file(tmp_path / "out" / "predictions.json")
    assert written_file.made_by == out["made_by"]
    written = written_file.images
    np.testing.assert_allclose(written["a"].detections[0].grasps, parsed["a"].detections[0].grasps)
    for image_id in ("a", "b"):
        assert Image.open(tmp_path / "out" / f"{image_id}.png").size == (W, H)
        poses = out["poses"][image_id]
        assert len(poses) == len(parsed[image_id].detections)
        assert [len(p) for p in poses] == [len(d.grasps) for d in parsed[image_id].detections]
        pose = next(p for rows in poses for p in rows if p is not None)
        assert pose["position"][2] == pytest.approx(0.6)
        assert np.asarray(pose["matrix"]).shape == (4, 4)


def test_table_for_people(files, capsys):
    root, ckpt = files
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--min-score", "0"]) == 0
    text = capsys.readouterr().out
    assert "best grasp" in text and ("ball" in text or "mug" in text)


@pytest.mark.parametrize("extra, message", [
    (["missing.png"], "no such file"),
    (["a.png", "--depth", "a.npy", "b.npy"], "one file per image"),
    (["a.png", "--intrinsics", "K.json"], "needs --depth"),
    (["a.png", "--min-grasp-height", "0.006"], "--min-grasp-height needs --depth"),
    (["a.png", "--depth", "a.npy", "--min-grasp-height", "0"], "grasp_min_height must be in (0, 0.1]"),
    (["a.png", "--depth", "small.npy"], "does not match"),
    (["a.png", "--depth", "a.npy", "--intrinsics", "badK.json"], "badK.json"),
    (["a.png", "--depth", "a.npy", "--intrinsics", "otherK.json"], "intrinsics are for 32x48"),
])
def test_errors(files, capsys, extra, message):
    root, ckpt = files
    np.save(root / "small.npy", np.full((H, W - 1), 0.6, np.float32))
    (root / "badK.json").write_text('{"fx": 1}')
    (root / "otherK.json").write_text(json.dumps({"fx": 60, "fy": 60, "cx": 10, "cy": 10, "width": 32, "height": 48}))
    args = [str(root / a) if a.endswith((".png", ".npy", ".json")) else a for a in extra]
    assert main(["predict", *args, "--checkpoint", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_target_grasp_and_its_pose(files, capsys):
    root, ckpt = files
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--json"]) == 0
    name = json.loads(capsys.readouterr().out)["images"][0]["detections"][0]["label"]
    assert main(["predict", str(root / "a.png"), "--depth", str(root / "a.npy"), "--intrinsics", str(root / "K.json"),
                 "--checkpoint", str(ckpt), "--target", name, "--min-score", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    record = out["targets"]["a"]
    detection = out["images"][0]["detections"][record["detection"]]
    assert record["class"] == detection["label"] == name
    # the chosen grasp is one of that detection's and the best-scored detection of the class
    assert any(np.allclose(record["grasp"], [g[k] for k in ("x", "y", "w", "h", "theta")], atol=1e-3)
               for g in detection["grasps"])
    assert detection is next(d for d in out["images"][0]["detections"] if d["label"] == name)
    assert record["pose"]["position"][2] == pytest.approx(0.6)
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", name, "--min-score", "0"]) == 0
    assert f"target {name}: detection {record['detection']}" in capsys.readouterr().out
    # an object below --min-score is not offered: the untrained model scores nothing 0.99
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", name, "--min-score", "0.99",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["targets"] == {"a": None}


def test_target_any_takes_the_highest_object_score_times_grasp_score(files, capsys):
    root, ckpt = files
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", "any", "--min-score", "0",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    detections = out["images"][0]["detections"]
    record = out["targets"]["a"]
    joint = [d["score"] * d["grasps"][0]["score"] if d["grasps"] else -1.0 for d in detections]
    assert record["detection"] == int(np.argmax(joint))
    chosen = detections[record["detection"]]
    assert record["class"] == chosen["label"] and record["object_score"] == pytest.approx(chosen["score"])
    assert record["grasp"] == pytest.approx([chosen["grasps"][0][k] for k in ("x", "y", "w", "h", "theta")],
                                            abs=1e-3)
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", "any", "--min-score", "0"]) == 0
    assert f"target any: detection {record['detection']} ({record['class']})" in capsys.readouterr().out


def test_target_not_found_and_unknown(files, capsys):
    from roigd.api import DetectionResult
    from roigd.cli.predict import target_line, target_record

    empty = DetectionResult(objects=[], image=np.zeros((H, W, 3), np.uint8), depth=None, class_names=("ball", "mug"))
    assert target_record(empty, "mug", 0.0, None, None, None) is None
    assert target_line("mug", None) == "target mug: not found"
    root, ckpt = files
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", "giraffe"]) == 2
    err = capsys.readouterr().err
    assert "unknown class 'giraffe'" in err and "ball, mug" in err and err.count("\n") == 1


def test_target_any_is_refused_for_a_model_with_a_class_named_any(files, tiny_checkpoint, capsys):
    root, _ = files
    ckpt = tiny_checkpoint(root / "any.pt", ("any", "mug"))
    assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--target", "any"]) == 2
    err = capsys.readouterr().err
    assert "class named 'any'" in err and err.count("\n") == 1


def test_poses_in_a_robot_frame_with_the_finger_room_check(files, tmp_path, capsys):
    root, ckpt = files
    depth = np.full((H, W), 0.6, np.float32)
    depth[:, W // 2:] = 0.55  # a block 5 cm tall on the right half of the table (1 px = 1 cm there)
    np.save(tmp_path / "step.npy", depth)
    down = [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.6], [0, 0, 0, 1.0]]  # 0.6 m above the table top
    (tmp_path / "T.json").write_text(json.dumps({"cam_to_world": down}))
    common = ["predict", str(root / "a.png"), "--depth", str(tmp_path / "step.npy"), "--intrinsics",
              str(root / "K.json"), "--extrinsics", str(tmp_path / "T.json"), "--checkpoint", str(ckpt), "--json"]
    assert main(common) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*common, "--max-blockage", "0.005"]) == 0
    checked = json.loads(capsys.readouterr().out)
    mixed = on_table = 0
    for before, after, poses in zip(plain["images"][0]["detections"], checked["images"][0]["detections"],
                                    checked["poses"]["a"]):
        rects = [[g[k] for k in ("x", "y", "w", "h", "theta")] for g in after["grasps"]]
        assert sorted(rects) == sorted([g[k] for k in ("x", "y", "w", "h", "theta")] for g in before["grasps"])
        free = [p is None or p["blockage"] is None or p["blockage"] <= 0.005 for p in poses]
        assert all(p is None or set(p) >= {"position", "matrix", "blockage"} for p in poses)
        if any(free) and not all(free):
            mixed += 1
            assert free == sorted(free, reverse=True)  # free grasps first
            assert all(g["score"] == 0 for g, ok in zip(after["grasps"], free) if not ok)
        for pose, rect in zip(poses, rects):
            if pose is not None and rect[0] + (rect[2] + rect[3]) / 2 < W // 2:  # wholly left of the block
                on_table += 1
                assert pose["position"][2] == pytest.approx(0.0, abs=1e-6)  # on the table, robot frame
    assert mixed > 0 and on_table > 0  # the untrained network has grasps beside the block and away from it
    assert main([*common[:-1], "--max-blockage", "0.005", "--min-score", "0"]) == 0
    assert "blockage (m)" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--extrinsics", "T.json"], "--extrinsics needs --intrinsics"),
    (["--depth", "a.npy", "--intrinsics", "K.json", "--max-blockage", "0.005"], "--max-blockage needs"),
    (["--opening-margin", "0.01"], "give --max-blockage too"),
    (["--depth", "a.npy", "--intrinsics", "K.json", "--extrinsics", "noT.json"], "noT.json"),
])
def test_robot_frame_errors(files, capsys, extra, message):
    root, ckpt = files
    (root / "T.json").write_text(json.dumps({"cam_to_world": np.eye(4).tolist()}))
    (root / "noT.json").write_text(json.dumps({"cam_to_world": np.zeros((4, 4)).tolist()}))
    args = [str(root / a) if a.endswith((".npy", ".json")) else a for a in extra]
    assert main(["predict", str(root / "a.png"), *args, "--checkpoint", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_test_flips_keep_the_objects_and_move_the_grasps(files, capsys):
    root, ckpt = files
    runs = {}
    for flips in ("none", "all"):
        assert main(["predict", str(root / "a.png"), "--checkpoint", str(ckpt), "--min-score", "0",
                     "--test-flips", flips, "--json"]) == 0
        runs[flips] = json.loads(capsys.readouterr().out)["images"][0]["detections"]
    plain, flipped = runs["none"], runs["all"]
    assert [(d["label"], d["score"], d["box"]) for d in plain] == [(d["label"], d["score"], d["box"]) for d in flipped]
    assert any(a["grasps"] != b["grasps"] for a, b in zip(plain, flipped))
