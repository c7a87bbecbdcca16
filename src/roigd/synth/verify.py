"""Checking grasp labels in simulation (``roigd synth-verify``).

Scenes are rebuilt from ``Scenes/<id>.json``; sampled labelled grasps are
turned into gripper poses from the *written* depth image (millimetres) and the
camera, exactly as a robot would, and executed with the simulated gripper.
As a control, each sampled label is paired with a random rectangle on the same
object (centre uniform on its visible mask, random angle, random opening).

:func:`verify_predictions` executes instead each image's top-1 *predicted* grasp
(the one the rectangle metric judges) on the object its detection found (or,
for predictions without boxes, the object under the grasp's centre): a
physical check beside the rectangle metric, which calls a grasp wrong when the
labeller simply did not list it (a tape roll's wall holds many grasps, its
labels a few). With ``pick="joint"`` the executed grasp is instead the one a
robot that may take any object would choose: the first grasp of the detection
with the highest detection score times grasp score
(:meth:`roigd.evaluation.predictions.ImagePredictions.pick`).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roigd.data.vmrd import VMRDDataset
from roigd.errors import DataError, UsageError
from roigd.evaluation.metrics import top1_correct
from roigd.evaluation.predictions import PICK_RULES, ImagePredictions
from roigd.evaluation.scoring import check_prediction_ids
from roigd.geometry import box_iou
from roigd.records import Annotation
from roigd.synth.gripper import Gripper, GripperConfig
from roigd.synth.pose import grasp_to_pose
from roigd.synth.scene import Scene, connect, rebuild_scene, settle
from roigd.synth.writer import read_meta, read_scene_record


@dataclass(frozen=True)
class Trial:
    """One executed grasp."""

    image_id: str
    owner_index: int
    category: str
    kind: str  # "label", "random" or "prediction"
    grasp: tuple[float, ...]
    success: bool
    reason: str


@dataclass
class VerifyReport:
    """Results of a verification run."""

    trials: list[Trial] = field(default_factory=list)

    def share(self, kind: str) -> float:
        rows = [t.success for t in self.trials if t.kind == kind]
        return float(np.mean(rows)) if rows else float("nan")

    def count(self, kind: str) -> int:
        return sum(t.kind == kind for t in self.trials)

    def to_dict(self) -> dict:
        by_category: dict[str, dict] = defaultdict(lambda: {"label": 0, "label_lifted": 0,
                                                            "random": 0, "random_lifted": 0})
        reasons: dict[str, dict[str, int]] = {"label": defaultdict(int), "random": defaultdict(int)}
        for t in self.trials:
            row = by_category[t.category]
            row[t.kind] += 1
            row[f"{t.kind}_lifted"] += int(t.success)
            reasons[t.kind][t.reason] += 1
        return {
            "labels": self.count("label"),
            "label_success": self.share("label"),
            "random": self.count("random"),
            "random_success": self.share("random"),
            "outcomes": {k: dict(v) for k, v in reasons.items()},
            "by_category": {k: dict(v) for k, v in sorted(by_category.items())},
        }


def _reason(outcome) -> str:
    if outcome.success:
        return "lifted"
    if outcome.lifted_others:
        return "lifted another object"
    if not outcome.held:
        return "not held"
    return "lifted too little"


def _gripper_config(root: Path) -> GripperConfig:
    """The gripper the labels were made for (from ``meta.json``)."""
    return GripperConfig(**read_meta(root)["labels"]["gripper"])


def _random_rectangle(mask: np.ndarray, depth: np.ndarray, K: np.ndarray, jaw_px: float,
                      gripper: GripperConfig, rng: np.random.Generator) -> np.ndarray:
    """A random (5,) rectangle centred on the mask, opening 20-100% of the maximum."""
    vs, us = np.nonzero(mask)
    k = int(rng.integers(us.size))
    z = depth[vs[k], us[k]]
    z = float(np.nanmedian(depth[mask])) if not np.isfinite(z) else float(z)
    max_px = gripper.max_opening * K[0, 0] / z
    return np.array([us[k], vs[k], rng.uniform(0.2, 1.0) * max_px, jaw_px, rng.uniform(-90.0, 90.0)])


def verify(root: str | Path, sample: int, seed: int = 0, settle_steps: int = 60) -> VerifyReport:
    """Execute ``sample`` labelled grasps drawn at random (and as many random rectangles)."""
    import pybullet as p
    from tqdm import tqdm

    root = Path(root)
    if sample < 1:
        raise UsageError(f"--sample must be at least 1, got {sample}")
    gripper_config = _gripper_config(root)
    dataset = VMRDDataset(root)
    pool = [(i, g) for i in range(len(dataset)) for g in range(dataset.annotation(i).grasps.shape[0])]
    if not pool:
        raise DataError(root, "the data set holds no grasps to verify")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC0DE]))
    chosen = [pool[j] for j in sorted(rng.choice(len(pool), size=min(sample, len(pool)), replace=False))]
    by_scene: dict[int, list[int]] = defaultdict(list)
    for i, g in chosen:
        by_scene[i].append(g)
    report = VerifyReport()
    client = connect()
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-verify-"))
    bar = tqdm(total=len(chosen), unit="grasp", desc="synth-verify", file=sys.stderr)
    try:
        for i, grasp_rows in by_scene.items():
            data = dataset[i]
            scene, gripper, position_of = _stage(client, root, data.image_id, gripper_config, texture_dir,
                                                 settle_steps)
            state = p.saveState(physicsClientId=client)
            cam = scene.camera
            for g in grasp_rows:
                owner = data.objects[int(data.grasp_owner[g])]
                label = data.grasps[g]
                mask = data.mask == owner.index
                control = _random_rectangle(mask, data.depth, cam.K, label[3], gripper_config, rng)
                for kind, rect in (("label", label), ("random", control)):
                    p.restoreState(state, physicsClientId=client)
                    report.trials.append(_trial(gripper, scene, data, cam, rect, owner, position_of, kind))
                bar.update()
            p.removeState(state, physicsClientId=client)
    finally:
        bar.close()
        p.disconnect(client)
        shutil.rmtree(texture_dir, ignore_errors=True)
    return report


def _stage(client: int, root: Path, image_id: str, gripper_config: GripperConfig, texture_dir: Path,
           settle_steps: int) -> tuple[Scene, Gripper, dict[int, int]]:
    """Rebuild and settle an image's scene and add the gripper; also object index -> scene position."""
    record = read_scene_record(root, image_id)
    scene = rebuild_scene(client, record, texture_dir)
    settle(client, [o.body for o in scene.objects], settle_steps)
    gripper = Gripper.create(client, gripper_config)
    return scene, gripper, {item["index"]: pos for pos, item in enumerate(record["objects"]) if item["index"]}


def _trial(gripper: Gripper, scene, data, cam, rect: np.ndarray, owner, position_of: dict, kind: str) -> Trial:
    pos = position_of[owner.index]
    bodies = [o.body for o in scene.objects]
    try:
        pose = grasp_to_pose(rect, data.depth, cam.K, cam.cam_to_world)
    except DataError:
        return Trial(data.image_id, owner.index, owner.name, kind, tuple(map(float, rect)), False, "no depth")
    outcome = gripper.execute(pose.matrix, pose.width, bodies[pos], [b for k, b in enumerate(bodies) if k != pos])
    return Trial(data.image_id, owner.index, owner.name, kind, tuple(map(float, rect)), outcome.success,
                 _reason(outcome))


OFF_OBJECTS = "centre off every object"
NO_MATCH = "detection matches no object"
NO_GRASP = "no grasp predicted"
MATCH_IOU = 0.5
"""Box IoU at which a detection is taken to have found a labelled object (as mAP counts it)."""


@dataclass(frozen=True)
class PredictionTrial:
    """One image's top-1 predicted grasp, executed.

    category: class of the object the grasp is executed on (None: no such
    object, or no grasp). rectangle_right: the rectangle metric's verdict
    against all the image's labelled grasps (as ``grasp_accuracy`` judges it).
    """

    image_id: str
    category: str | None
    grasp: tuple[float, ...] | None
    rectangle_right: bool
    success: bool
    reason: str


@dataclass
class PredictionReport:
    """Results of :func:`verify_predictions`; pick: the rule that chose each image's grasp."""

    trials: list[PredictionTrial] = field(default_factory=list)
    pick: str = "object"

    def to_dict(self) -> dict:
        """``images``, ``lift_success`` (share of top-1 grasps that lift their object and nothing
        else), ``rectangle_accuracy`` (the rectangle metric's share on the same images),
        ``lifted_when_rectangle_wrong`` / ``_right`` (lift share among the grasps the metric calls
        wrong / right; NaN when there are none), ``outcomes``, ``by_category`` and ``pick``."""
        def share(rows: list[bool]) -> float:
            return float(np.mean(rows)) if rows else float("nan")

        by_category: dict[str, dict] = defaultdict(lambda: {"images": 0, "lifted": 0, "rectangle_right": 0})
        reasons: dict[str, int] = defaultdict(int)
        for t in self.trials:
            row = by_category[t.category or "(none)"]
            row["images"] += 1
            row["lifted"] += int(t.success)
            row["rectangle_right"] += int(t.rectangle_right)
            reasons[t.reason] += 1
        return {
            "images": len(self.trials),
            "lift_success": share([t.success for t in self.trials]),
            "rectangle_accuracy": share([t.rectangle_right for t in self.trials]),
            "lifted_when_rectangle_wrong": share([t.success for t in self.trials if not t.rectangle_right]),
            "lifted_when_rectangle_right": share([t.success for t in self.trials if t.rectangle_right]),
            "outcomes": dict(reasons),
            "by_category": {k: dict(v) for k, v in sorted(by_category.items())},
            "pick": self.pick,
        }


def _object_under(grasp: np.ndarray, mask: np.ndarray) -> int:
    """Object index (0: none) of the mask pixel at the grasp's centre."""
    h, w = mask.shape
    u, v = int(round(float(grasp[0]))), int(round(float(grasp[1])))
    return int(mask[v, u]) if 0 <= u < w and 0 <= v < h else 0


def detected_object(box: np.ndarray, annotation: Annotation) -> int:
    """Object index (0: none) of the labelled object the box overlaps most, if by IoU >= MATCH_IOU."""
    if not annotation.objects:
        return 0
    iou = box_iou(np.asarray(box, dtype=np.float64).reshape(1, 4), annotation.boxes)[0]
    k = int(np.argmax(iou))
    return annotation.objects[k].index if iou[k] >= MATCH_IOU else 0


def verify_predictions(root: str | Path, predictions: dict[str, ImagePredictions], split: str | None = None,
                       settle_steps: int = 60, source: str | Path | None = None,
                       pick: str = "object") -> PredictionReport:
    """Execute each image's top-1 predicted grasp on its object.

    The top-1 grasp is the first grasp of the image's highest-scoring
    detection (``pick="object"``), or of the detection with the highest
    detection score times first-grasp score (``pick="joint"``; see
    :data:`roigd.evaluation.predictions.PICK_RULES`). Its object is the
    labelled object that detection's box found (IoU >= :data:`MATCH_IOU`), so
    a grasp on a neighbour fails, as a robot asked for that object would; for
    detections without a box (single-object
    or class-agnostic predictions) it is the object under the grasp's centre.
    Success: that object lifted 10 cm and held, nothing else lifted.

    root: a ``roigd synth`` folder; predictions: image id -> predictions (see
    :func:`roigd.evaluation.predictions.read_predictions`); split: the images
    judged (``ImageSets/Main/<split>.txt``; default all). Images without
    labelled grasps are left out, as ``grasp_accuracy`` leaves them out; an
    image without a predicted grasp counts as a failure. The gripper closes to
    the predicted width as it does on labels (no opening margin). source:
    the predictions file, named in the DataError raised for a predicted image
    the data set does not hold.
    """
    import pybullet as p
    from tqdm import tqdm

    if pick not in PICK_RULES:
        raise UsageError(f"unknown pick rule {pick!r}; choose one of {', '.join(PICK_RULES)}")
    root = Path(root)
    gripper_config = _gripper_config(root)
    dataset = VMRDDataset(root)
    check_prediction_ids(dataset, predictions, source)
    ids = dataset.split_ids(split) if split else list(dataset.ids)
    judged: list[tuple[int, Annotation]] = []  # read once: the filter and the trial need the annotation
    for i in map(dataset.position, ids):
        annotation = dataset.annotation(i)
        if annotation.grasps.shape[0]:
            judged.append((i, annotation))
    report = PredictionReport(pick=pick)
    client = connect()
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-verify-"))
    try:
        for i, annotation in tqdm(judged, unit="img", desc="synth-verify", file=sys.stderr):
            report.trials.append(_prediction_trial(client, root, dataset, i, annotation,
                                                   predictions.get(annotation.image_id), gripper_config,
                                                   texture_dir, settle_steps, pick))
    finally:
        p.disconnect(client)
        shutil.rmtree(texture_dir, ignore_errors=True)
    return report


def _prediction_trial(client: int, root: Path, dataset: VMRDDataset, i: int, annotation: Annotation,
                      pred: ImagePredictions | None, gripper_config: GripperConfig,
                      texture_dir: Path, settle_steps: int, pick: str) -> PredictionTrial:
    chosen = pred.pick(pick) if pred is not None else None
    grasp = chosen.top_grasp if chosen is not None else None
    if grasp is None:
        return PredictionTrial(annotation.image_id, None, None, False, False, NO_GRASP)
    right = top1_correct(grasp, annotation.grasps)
    data = dataset[i]
    if data.mask is None:
        raise DataError(root / "Masks", f"image {data.image_id!r} has no instance mask")
    box = chosen.box
    if box is not None:
        index, missing = detected_object(box, annotation), NO_MATCH
    else:
        index, missing = _object_under(grasp, data.mask), OFF_OBJECTS
    owner = next((o for o in data.objects if o.index == index), None) if index else None
    if owner is None:
        return PredictionTrial(data.image_id, None, tuple(map(float, grasp)), right, False, missing)
    scene, gripper, position_of = _stage(client, root, data.image_id, gripper_config, texture_dir, settle_steps)
    trial = _trial(gripper, scene, data, scene.camera, np.asarray(grasp, dtype=np.float64), owner, position_of,
                   "prediction")
    return PredictionTrial(data.image_id, owner.name, trial.grasp, right, trial.success, trial.reason)
