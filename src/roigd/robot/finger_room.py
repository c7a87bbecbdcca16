"""Room for the fingers: the simulated robot's blockage check on a network's grasps.

Beyond the paper; off by default (``roigd eval --max-blockage M``, ``roigd
predict --max-blockage M`` with depth, intrinsics and the camera's pose in the
robot's frame: :meth:`FingerRoom.prefer_free_objects`). A grasp
whose fingers come down on something (a neighbour beside the target, or the
target itself under a finger) is not held, and the labeller of ``roigd synth``
never labels one. :func:`roigd.robot.clearance.grasp_blockages` sees that in
the depth image before any motion; here it chooses among the grasps a network
proposes, with each image's depth and camera (intrinsics and pose: a
``roigd synth`` set records them in ``Depth/`` and ``Scenes/<id>.json``):

- ROI-GD and FCGN: each object's free grasps first (best first), the blocked
  ones after with score 0; an object all or none of whose grasps are blocked
  keeps them as they were (the rule of :func:`roigd.model.reach.prefer_reachable`);
- the cascade: each object takes the closest of FCGN's free candidates above
  the threshold (all of them in an image where none is free), through
  :class:`roigd.model.cascade.Cascade`'s ``candidate_check`` (closest first:
  only the candidates the assignment needs are checked);
- Faster R-CNN alone has no grasps and is left as it is.

A grasp is blocked when a surface inside a finger's footprint rises more than
``max_blockage`` metres above the finger tips' target, the gripper opened
``opening_margin`` beyond the grasp's width (the robot's defaults, chosen on
its tuning seeds: :mod:`roigd.robot.defaults`). A grasp without valid depth
under its rectangle counts as free. The networks do not change.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor, nn

from roigd.data.base import GraspDataset
from roigd.data.vmrd import DEPTH_DIR
from roigd.errors import DataError, UsageError
from roigd.model.cascade import Cascade
from roigd.model.reach import prefer_reachable, reachable_order
from roigd.robot.clearance import grasp_blockages
from roigd.robot.defaults import DEFAULT_MAX_BLOCKAGE, DEFAULT_OPENING_MARGIN
from roigd.robot.pose import CAMERA_FRAME_POSE, matrix_field
from roigd.synth.pose import PoseConfig
from roigd.synth.writer import SCENES_DIR, read_scene_record

if TYPE_CHECKING:
    from roigd.api import DetectionResult


@dataclass(frozen=True)
class SceneView:
    """What the check needs of one image: depth (H, W) metres (NaN: missing), intrinsics K (3, 3), the
    camera-to-world transform (4, 4) of a world whose z points up from the table top at z = 0, and how
    its grasps become poses (``pose``: straight down by default, as the simulated robot)."""

    depth: np.ndarray
    K: np.ndarray
    cam_to_world: np.ndarray
    pose: PoseConfig = PoseConfig()

    @classmethod
    def of_camera(cls, depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> "SceneView":
        """A real camera's view: its grasps posed as :func:`roigd.robot.pose.camera_grasp_pose` poses them
        (against the surface normal), so the check sees the poses ``roigd predict`` reports."""
        return cls(depth=depth, K=K, cam_to_world=cam_to_world, pose=CAMERA_FRAME_POSE)


@dataclass(frozen=True)
class FreeFirst:
    """:meth:`FingerRoom.prefer_free_objects`' answer: the result with each object's free grasps first, and
    for each object (G,) the blockages (metres, :func:`roigd.robot.clearance.grasp_blockages`) of its grasps
    in that order."""

    result: "DetectionResult"
    blockages: list[np.ndarray]


@dataclass(frozen=True)
class FingerRoom:
    """The check's settings, metres (module docstring)."""

    max_blockage: float = DEFAULT_MAX_BLOCKAGE
    opening_margin: float = DEFAULT_OPENING_MARGIN

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_blockage) and np.isfinite(self.opening_margin) and self.opening_margin >= 0):
            raise UsageError(f"finger room: max_blockage must be finite and opening_margin finite and >= 0, "
                             f"got {self.max_blockage} and {self.opening_margin}")

    def blockages(self, grasps: np.ndarray, view: SceneView) -> np.ndarray:
        """(G,) metres: :func:`roigd.robot.clearance.grasp_blockages` of grasps (G, 5) in the view's pixels."""
        return grasp_blockages(np.asarray(grasps, dtype=np.float64).reshape(-1, 5), view.depth, view.K,
                               view.cam_to_world, self.opening_margin, pose_config=view.pose)

    def is_free(self, blockages: np.ndarray) -> np.ndarray:
        """Bool, the shape of ``blockages`` (metres; NaN: nothing to check): which leave room for the fingers."""
        return ~(blockages > self.max_blockage)

    def free(self, grasps: Tensor, view: SceneView) -> Tensor:
        """Bool (...,): which grasps (..., 5), in the view's pixels, leave room for both fingers."""
        free = self.is_free(self.blockages(grasps.detach().cpu().double().numpy(), view))
        return torch.from_numpy(free).reshape(grasps.shape[:-1]).to(grasps.device)

    def prefer_free_objects(self, result: "DetectionResult", view: SceneView) -> FreeFirst:
        """A :class:`roigd.api.DetectionResult` with each object's free grasps first (as :meth:`prefer_free`),
        and each object's grasps' blockages in their new order."""
        objects, blockages = [], []
        for obj in result.objects:
            blockage = self.blockages(obj.grasps, view)
            if len(obj.grasps):
                free = torch.from_numpy(self.is_free(blockage))[None]
                order, scores = reachable_order(torch.tensor(np.asarray(obj.grasp_scores))[None], free)
                order = order[0].numpy()
                blockage = blockage[order]
                obj = replace(obj, grasps=np.asarray(obj.grasps)[order], grasp_scores=scores[0].numpy()[order])
            objects.append(obj)
            blockages.append(blockage)
        return FreeFirst(result=replace(result, objects=objects), blockages=blockages)

    def prefer_free(self, output: dict[str, Tensor], view: SceneView) -> dict[str, Tensor]:
        """One image's eval output (``grasps`` (N, K, 5), ``grasp_scores`` (N, K)) with each object's free
        grasps first; unchanged without grasps (Faster R-CNN)."""
        if "grasps" not in output or output["grasps"].numel() == 0:
            return output
        grasps, scores = prefer_reachable(output["grasps"], output["grasp_scores"], self.free(output["grasps"], view))
        return {**output, "grasps": grasps, "grasp_scores": scores}


def asked_finger_room(max_blockage: float | None, opening_margin: float | None) -> FingerRoom | None:
    """The check ``--max-blockage`` / ``--opening-margin`` ask for (metres; None: off; the margin defaults to
    the robot's), or UsageError for a margin without the check."""
    if max_blockage is None:
        if opening_margin is not None:
            raise UsageError("an opening margin (--opening-margin) is for the finger-room check: "
                             "give --max-blockage too")
        return None
    margin = DEFAULT_OPENING_MARGIN if opening_margin is None else opening_margin
    return FingerRoom(max_blockage=max_blockage, opening_margin=margin)


def check_scene_views(dataset: GraspDataset) -> None:
    """UsageError unless ``dataset`` has depth images and the scenes' cameras (``Scenes/``)."""
    root = dataset.root
    if not (root / DEPTH_DIR).is_dir() or not (root / SCENES_DIR).is_dir():
        raise UsageError(f"{root}: the finger-room check (--max-blockage) needs depth images and each scene's "
                         f"camera (Depth/ and {SCENES_DIR}/, as `roigd synth` writes them)")


def scene_view(dataset: GraspDataset, image_id: str) -> SceneView:
    """The depth and camera of image ``image_id`` (DataError naming the file when either is missing or bad)."""
    record = read_scene_record(dataset.root, image_id)
    path = dataset.root / SCENES_DIR / f"{image_id}.json"
    camera = record.get("camera") if isinstance(record, dict) else None
    K, cam_to_world = matrix_field(camera, "K", 3, path), matrix_field(camera, "cam_to_world", 4, path)
    depth = dataset.load_sample(image_id).depth
    if depth is None:
        raise DataError(dataset.root / DEPTH_DIR / f"{image_id}.png", "no depth image for this scene")
    return SceneView(depth=np.asarray(depth, dtype=np.float64), K=K, cam_to_world=cam_to_world)


def run_with_room(model: nn.Module, images: list[Tensor], views: Sequence[SceneView],
                  room: FingerRoom) -> list[dict[str, Tensor]]:
    """The eval outputs of ``model`` on ``images`` with the check applied (module docstring)."""
    if isinstance(model, Cascade):
        return model(images, candidate_check=lambda i, grasps: room.free(grasps, views[i]))
    return [room.prefer_free(output, view) for output, view in zip(model(images), views)]


@dataclass(frozen=True)
class RoomCheck:
    """The check with the data set whose scenes' depth and cameras it reads (:func:`scene_view`)."""

    room: FingerRoom
    dataset: GraspDataset

    def __post_init__(self) -> None:
        check_scene_views(self.dataset)

    def outputs(self, model: nn.Module, images: list[Tensor], image_ids: Sequence[str]) -> list[dict[str, Tensor]]:
        """Eval outputs of ``model`` on ``images`` (of the data set's ``image_ids``) with the check applied."""
        return run_with_room(model, images, [scene_view(self.dataset, i) for i in image_ids], self.room)
