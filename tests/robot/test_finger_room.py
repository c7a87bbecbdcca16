"""The finger-room check at evaluation: free grasps first, the cascade's closest free candidate, `roigd eval`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from roigd.cli.main import main
from roigd.data.registry import open_dataset
from roigd.errors import UsageError
from roigd.evaluation.predictions import read_predictions
from roigd.model.factory import build_model
from roigd.model.fcgn import ImageGrasps
from roigd.robot.finger_room import FingerRoom, SceneView, run_with_room, scene_view
from roigd.train.evaluate import EvalRequest
from tests.robot.test_clearance import CAM_TO_WORLD, GRASP, TARGET, K, _table_with_boxes
from tests.train.conftest import HEIGHT, WIDTH, tiny_model_config, write_tiny_vmrd

NEIGHBOUR = (0.028, 0.06, 0.02)  # under the right finger of GRASP (see test_clearance)
ON_TABLE = np.array([20.0, 20.0, 30.0, 10.0, 0.0])  # far from both boxes: both fingers see the table


def _view() -> SceneView:
    return SceneView(depth=_table_with_boxes(TARGET, NEIGHBOUR), K=K, cam_to_world=CAM_TO_WORLD)


def test_a_grasp_beside_a_neighbour_is_blocked_and_one_on_the_open_table_is_free() -> None:
    grasps = torch.tensor(np.stack([GRASP, ON_TABLE]), dtype=torch.float32)
    assert FingerRoom().free(grasps, _view()).tolist() == [False, True]
    alone = SceneView(depth=_table_with_boxes(TARGET), K=K, cam_to_world=CAM_TO_WORLD)
    assert FingerRoom().free(grasps, alone).tolist() == [True, True]
    # a neighbour 1.5 cm above the tips is allowed by a 2 cm limit
    assert FingerRoom(max_blockage=0.02).free(grasps, _view()).tolist() == [True, True]


def test_each_object_s_free_grasps_come_first_and_the_blocked_ones_score_zero() -> None:
    blocked, free = torch.tensor(GRASP, dtype=torch.float32), torch.tensor(ON_TABLE, dtype=torch.float32)
    output = {"boxes": torch.zeros(3, 4), "labels": torch.ones(3, dtype=torch.long), "scores": torch.ones(3),
              "grasps": torch.stack([torch.stack([blocked, free]), torch.stack([free, free]),
                                     torch.stack([blocked, blocked])]),
              "grasp_scores": torch.tensor([[0.9, 0.4], [0.8, 0.7], [0.6, 0.5]])}
    checked = FingerRoom().prefer_free(output, _view())
    torch.testing.assert_close(checked["grasps"][0], torch.stack([free, blocked]))
    torch.testing.assert_close(checked["grasp_scores"][0], torch.tensor([0.4, 0.0]))
    for k in (1, 2):  # none blocked, all blocked: as they were
        torch.testing.assert_close(checked["grasps"][k], output["grasps"][k])
        torch.testing.assert_close(checked["grasp_scores"][k], output["grasp_scores"][k])
    no_grasps = {"boxes": torch.zeros(1, 4), "labels": torch.ones(1, dtype=torch.long), "scores": torch.ones(1)}
    assert FingerRoom().prefer_free(no_grasps, _view()) is no_grasps


def test_a_detection_result_gets_each_object_s_free_grasps_first() -> None:
    from roigd.robot.pose import CAMERA_FRAME_POSE
    from tests.robot.test_clearance import _result

    result = _result(np.stack([GRASP, ON_TABLE]))
    assert SceneView.of_camera(_view().depth, K, CAM_TO_WORLD).pose == CAMERA_FRAME_POSE
    for pose in (SceneView(_view().depth, K, CAM_TO_WORLD).pose, CAMERA_FRAME_POSE):  # straight down, or the normal
        view = SceneView(depth=_view().depth, K=K, cam_to_world=CAM_TO_WORLD, pose=pose)
        answer = FingerRoom().prefer_free_objects(result, view)
        checked = answer.result
        np.testing.assert_allclose(checked.objects[0].grasps, np.stack([ON_TABLE, GRASP]))
        np.testing.assert_allclose(checked.objects[0].grasp_scores, [0.6, 0.0])
        blockage = FingerRoom().blockages(checked.objects[0].grasps, view)
        assert blockage[0] <= 0.005 < blockage[1]
        np.testing.assert_array_equal(answer.blockages[0], blockage)  # in the new order
    alone = SceneView(depth=_table_with_boxes(TARGET), K=K, cam_to_world=CAM_TO_WORLD)
    unchanged = FingerRoom().prefer_free_objects(result, alone).result.objects[0]
    np.testing.assert_allclose(unchanged.grasps, result.objects[0].grasps)
    np.testing.assert_allclose(unchanged.grasp_scores, result.objects[0].grasp_scores)


def test_the_cascade_takes_the_closest_free_candidate(monkeypatch) -> None:
    model = build_model("cascade", 2, tiny_model_config(box_score_thresh=0.0, cascade_grasp_thresh=0.25)).eval()
    # the blocked grasp lies at the image centre, the free one in a corner: the paper's rule takes the closer
    candidates = ImageGrasps(grasps=torch.tensor(np.stack([GRASP, ON_TABLE]), dtype=torch.float32),
                             scores=torch.tensor([0.9, 0.6]))
    monkeypatch.setattr(model.grasper, "all_grasps", lambda imgs, score_thresh=None: [candidates for _ in imgs])
    images = [torch.rand(3, 120, 160)]
    with torch.no_grad():
        plain = model(images)[0]
        checked = run_with_room(model, images, [_view()], FingerRoom())[0]
    assert checked["boxes"].shape[0] > 0
    torch.testing.assert_close(checked["grasps"][:, 0], candidates.grasps[1].expand(checked["boxes"].shape[0], 5))
    centres = (plain["boxes"][:, :2] + plain["boxes"][:, 2:]) / 2
    centre_first = (centres - candidates.grasps[0, :2]).norm(dim=1) <= (centres - candidates.grasps[1, :2]).norm(dim=1)
    assert centre_first.any()  # so the check changed something
    expected = candidates.grasps[0].expand(int(centre_first.sum()), 5)
    torch.testing.assert_close(plain["grasps"][centre_first, 0], expected)


def _scenes_with_cameras(root: Path) -> Path:
    """The tiny drawn scenes (table 0.8 m away, objects 5 cm tall) with a straight-down camera each."""
    write_tiny_vmrd(root, n_train=1, n_test=4)
    f = 100.0
    camera = {"K": [[f, 0.0, (WIDTH - 1) / 2], [0.0, f, (HEIGHT - 1) / 2], [0.0, 0.0, 1.0]],
              "cam_to_world": [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.8], [0, 0, 0, 1.0]]}
    (root / "Scenes").mkdir()
    for image_id in open_dataset(root, "vmrd").ids:
        (root / "Scenes" / f"{image_id}.json").write_text(json.dumps({"image_id": image_id, "camera": camera}))
    return root


def test_eval_puts_free_grasps_first_and_says_what_it_needs(tmp_path: Path, tiny_checkpoint, capsys) -> None:
    data = _scenes_with_cameras(tmp_path / "scenes")
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt", names=("blue", "red"))
    args = ["eval", "--checkpoint", str(checkpoint), "--data", str(data), "--format", "vmrd", "--split", "test"]
    torch.set_num_threads(1)
    assert main([*args, "--predictions", str(tmp_path / "plain.json"), "--json"]) == 0
    assert main([*args, "--predictions", str(tmp_path / "room.json"), "--max-blockage", "0.005", "--json"]) == 0
    checks = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["checks"]
    assert checks == {"min_grasp_height": None, "max_blockage": 0.005, "opening_margin": 0.01, "test_flips": [],
                      "box_test_flips": [], "test_rois": 1, "grasp_roi": "proposal"}
    dataset, room = open_dataset(data, "vmrd"), FingerRoom()
    plain, checked = read_predictions(tmp_path / "plain.json"), read_predictions(tmp_path / "room.json")
    moved = 0
    for image_id, prediction in checked.items():
        view = scene_view(dataset, image_id)
        for before, after in zip(plain[image_id].detections, prediction.detections):
            assert after.score == before.score and after.label == before.label
            free = room.free(torch.tensor(after.grasps), view).numpy()
            if free.any() and not free.all():
                assert not (np.diff(free.astype(int)) > 0).any()  # free ones first
                assert (after.grasp_scores[~free] == 0).all()
                moved += int(not np.allclose(after.grasps[0], before.grasps[0]))
            else:
                np.testing.assert_allclose(after.grasps, before.grasps)
    assert moved > 0  # the check changed some top grasps of the untrained network
    shutil.rmtree(data / "Scenes")
    assert main([*args, "--max-blockage", "0.005"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(data) in err and "Scenes/" in err
    assert main([*args, "--opening-margin", "0.02"]) == 2
    assert "give --max-blockage too" in capsys.readouterr().err


def test_the_request_s_settings_make_the_check() -> None:
    with pytest.raises(UsageError, match="opening margin"):
        EvalRequest(opening_margin=0.01).finger_room()
    assert EvalRequest().finger_room() is None
    assert EvalRequest(max_blockage=0.01).finger_room() == FingerRoom(max_blockage=0.01)
    with pytest.raises(UsageError, match="finite"):
        FingerRoom(max_blockage=float("nan"))


def test_scene_view_names_a_broken_record(tmp_path: Path) -> None:
    data = _scenes_with_cameras(tmp_path / "scenes")
    dataset = open_dataset(data, "vmrd")
    image_id = dataset.ids[0]
    view = scene_view(dataset, image_id)
    assert view.depth.shape == (HEIGHT, WIDTH) and view.K.shape == (3, 3) and view.cam_to_world.shape == (4, 4)
    record = data / "Scenes" / f"{image_id}.json"
    record.write_text(json.dumps({"camera": {"K": [[1, 0], [0, 1]], "cam_to_world": np.eye(4).tolist()}}))
    from roigd.errors import DataError

    with pytest.raises(DataError, match="3x3") as info:
        scene_view(dataset, image_id)
    assert str(record) in str(info.value)
