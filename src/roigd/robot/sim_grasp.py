"""The simulated robot experiment (``roigd sim-grasp``), after the paper's robot table.

Each trial, in a fresh pybullet world (:mod:`roigd.robot.sim_scene`):

1. build a scene (``single``: one object; ``multi``: the target among objects
   that touch or lie on each other, the target touching one of them unless
   ``TOUCHING_ATTEMPTS`` scenes in a row offered none) and render RGB-D from
   the scene's camera;
2. ask for the target's class; detect (the network through
   :class:`roigd.api.Detector`, or with ``oracle`` the labelled ground-truth
   grasps, all with score 1, to validate the experiment itself);
3. choose the grasp with :meth:`roigd.api.DetectionResult.grasp_for` (the
   paper's rule) among those whose centre lies ``min_height`` or more above
   the floor (:func:`drop_low_grasps`) and, with ``max_blockage``, whose
   fingers find room to come down (:mod:`roigd.robot.clearance`); *prediction success*: a grasp was
   chosen and its centre
   lies on the target's visible mask;
4. turn it into a 3-D pose from the depth image and the camera
   (:func:`roigd.robot.pose.camera_grasp_pose`, top-down approach in the
   world frame), execute it with the simulated gripper (open to the
   predicted width plus ``opening_margin``, approach, close, lift 15 cm);
   *grasp success*: the target rose at least 10 cm, is held
   between the fingers, and no other object rose more than 3 cm.

With ``pick="any"`` (beyond the paper: a robot clearing a pile, which may
take any object) step 2 asks for no class: of every detected object the
grasp executed is :meth:`roigd.api.DetectionResult.best_grasp`'s (the highest
object score x grasp score) among the grasps that step 3's checks keep; its
object is the visible object the detection's box found (IoU >=
:data:`roigd.synth.verify.MATCH_IOU`; none: "no object matched", nothing
executed), *prediction success* is the grasp's centre on that object's
mask, *grasp success* that object lifted and held, nothing else. The scenes
are the same as with ``pick="target"``; the target is not used.

Trial ``t`` draws everything from ``SeedSequence([seed, kind, t, attempt])``:
the same seed gives the same scenes for the network and for the oracle.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image

from roigd.api import GRASP_RULES, DetectedObject, DetectionResult, Detector, GraspChoice
from roigd.errors import DataError, UsageError
from roigd.robot.clearance import drop_blocked_grasps, keep_grasps
from roigd.robot.defaults import DEFAULT_MAX_BLOCKAGE, DEFAULT_MIN_HEIGHT, DEFAULT_OPENING_MARGIN
from roigd.robot.pose import Intrinsics, camera_grasp_pose
from roigd.robot.sim_scene import SCENE_KINDS, TrialScene, build_trial_scene, other_bodies
from roigd.synth.camera import pixels_to_world
from roigd.synth.grasps import LabelConfig
from roigd.synth.gripper import GraspOutcome, Gripper
from roigd.synth.objects import CATEGORIES
from roigd.synth.pose import PoseConfig
from roigd.synth.verify import detected_object
from roigd.viz import DrawnObject, draw_objects

MAX_ATTEMPTS = 20
"""Scenes drawn per trial before giving up on finding a graspable target."""

TOUCHING_ATTEMPTS = 10
"""In ``multi`` runs, the first attempts of a trial require a target that touches another object."""

PICKS = ("target", "any")
"""What a trial asks for: the target's class (the paper's experiment) or any object."""

NO_MATCH = "no object matched"
"""Outcome of a ``pick="any"`` trial whose chosen detection found no visible object (nothing executed)."""


@dataclass(frozen=True)
class SimGraspConfig:
    """A sim-grasp run.

    scenes: "single" or "multi". trials: number of trials. seed: the run's seed.
    width, height: rendered image size (pixels).
    oracle: use the labelled grasps instead of a network.
    min_score: grasp-score threshold of :meth:`DetectionResult.grasp_for`.
    fallback: when no grasp of the target passes ``min_score``, execute its
        best-scored grasp (``grasp_for(..., fallback=True)``) instead of
        counting "no grasp chosen"; trials that did are marked.
    rule: how the grasp is chosen among those above ``min_score`` (see
        :data:`roigd.api.GRASP_RULES`; ``centre`` is the paper's).
    opening_margin: metres added to the predicted opening before the
        approach (capped at the gripper's ``max_opening``): a predicted width
        a little narrower than the object would put a finger on top of it.
        The default, 1 cm, was chosen on trials of seed 100, never on the
        reported seed 0 (see docs/experiments.md).
    min_height: grasps whose centre pixel lies less than this many metres
        above the floor are not chosen (see :func:`drop_low_grasps`); 0 keeps
        all. The default, 6 mm, follows from the gripper; on seed 100 it
        kept every knife (single-object success 93.8 -> 96.3%) and changed no
        multi-object trial.
    max_blockage: grasps whose finger footprints hold, in the depth image,
        a surface more than this many metres above the finger tips' target
        are not chosen (:func:`roigd.robot.clearance.drop_blocked_grasps`);
        None checks nothing. The default, 5 mm, was chosen on seeds 100, 200
        and 300 (multi-object success 190 -> 200 of 240 trials).
    pictures: trials drawn in the picture (the first ones).
    labels: grasp labelling and the gripper (its ``gripper`` is the one executed).
    pick: ``"target"`` (ask for the target's class; ``min_score``,
        ``fallback`` and ``rule`` choose among its grasps) or ``"any"`` (see
        the module docstring; those three are not used).
    """

    scenes: str = "single"
    trials: int = 20
    seed: int = 0
    width: int = 640
    height: int = 480
    oracle: bool = False
    min_score: float = 0.5
    fallback: bool = True
    rule: str = "centre"
    opening_margin: float = DEFAULT_OPENING_MARGIN
    min_height: float = DEFAULT_MIN_HEIGHT
    max_blockage: float | None = DEFAULT_MAX_BLOCKAGE
    pictures: int = 6
    labels: LabelConfig = field(default_factory=LabelConfig)
    pick: str = "target"

    def validate(self) -> None:
        if self.scenes not in SCENE_KINDS:
            raise UsageError(f"--scenes must be one of {', '.join(SCENE_KINDS)}, got {self.scenes!r}")
        if self.pick not in PICKS:
            raise UsageError(f"--pick must be one of {', '.join(PICKS)}, got {self.pick!r}")
        if self.trials < 1:
            raise UsageError(f"--trials must be at least 1, got {self.trials}")
        if self.rule not in GRASP_RULES:
            raise UsageError(f"--rule must be one of {', '.join(GRASP_RULES)}, got {self.rule!r}")
        if not 0.0 <= self.opening_margin <= 0.1:
            raise UsageError(f"--opening-margin must be in [0, 0.1] metres, got {self.opening_margin}")
        if not 0.0 <= self.min_height <= 0.1:
            raise UsageError(f"--min-height must be in [0, 0.1] metres, got {self.min_height}")
        if self.max_blockage is not None and not -0.1 <= self.max_blockage <= 0.1:
            raise UsageError(f"--max-blockage must be in [-0.1, 0.1] metres, got {self.max_blockage}")
        if not (32 <= self.width <= 4096 and 32 <= self.height <= 4096):
            raise UsageError(f"image size {self.width}x{self.height} out of range (32..4096 pixels a side)")


@dataclass(frozen=True)
class SimTrial:
    """One trial.

    target: the class asked for (``pick="any"``: the class of the object the
    chosen detection found, "none" when it found none). objects: visible
    objects in the scene. touching: the scene's target touched another
    object. predicted: the chosen grasp lies on the target (that object).
    success: the target (that object) was lifted and held, nothing else.
    reason: "lifted", "no grasp chosen", "no depth", "not held",
    "lifted another object", "lifted too little" or (``pick="any"``)
    :data:`NO_MATCH`. rise: the target's rise (metres). grasp: the chosen
    (x, y, w, h, theta) or None.
    """

    index: int
    target: str
    objects: int
    touching: bool
    predicted: bool
    success: bool
    reason: str
    rise: float
    grasp: tuple[float, ...] | None
    above_threshold: bool = True


@dataclass
class SimGraspReport:
    """The trials of a run and their summary (:meth:`to_dict`)."""

    config: SimGraspConfig
    trials: list[SimTrial] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Per class and in total: trials, prediction success and grasp success (shares in [0, 1])."""
        by_class: dict[str, list[SimTrial]] = defaultdict(list)
        for t in self.trials:
            by_class[t.target].append(t)
        return {
            "scenes": self.config.scenes, "mode": "oracle" if self.config.oracle else "model",
            "pick": self.config.pick,
            "seed": self.config.seed, "size": [self.config.width, self.config.height],
            **_summary(self.trials),
            "outcomes": dict(sorted(Counter(t.reason for t in self.trials).items())),
            # the choice among the target's grasps: not used when any object will do
            "min_score": self.config.min_score if self.config.pick == "target" else None,
            "rule": self.config.rule if self.config.pick == "target" else None,
            "opening_margin": self.config.opening_margin, "min_height": self.config.min_height,
            "max_blockage": self.config.max_blockage,
            "below_threshold": sum(t.grasp is not None and not t.above_threshold for t in self.trials),
            "by_class": {name: _summary(rows) for name, rows in sorted(by_class.items())},
            "trial_list": [asdict(t) for t in self.trials],
        }


def _summary(rows: list[SimTrial]) -> dict:
    n = len(rows)
    return {"trials": n,
            "prediction_success": sum(t.predicted for t in rows) / n if n else float("nan"),
            "grasp_success": sum(t.success for t in rows) / n if n else float("nan")}


@dataclass
class SimGraspResult:
    """A run's report and a picture of its first trials (None when ``pictures`` is 0)."""

    report: SimGraspReport
    picture: Image.Image | None


def oracle_result(trial: TrialScene) -> DetectionResult:
    """The ground truth as a detection result: every visible object, its labelled grasps, scores 1."""
    sample = trial.sample
    objects = [DetectedObject(name=o.name, score=1.0, box=o.box, grasps=sample.annotation.grasps_of(k),
                              grasp_scores=np.ones(sample.annotation.grasps_of(k).shape[0]))
               for k, o in enumerate(sample.objects)]
    names = tuple(sorted({o.name for o in sample.objects}))
    return DetectionResult(objects=objects, image=sample.image, depth=sample.depth, class_names=names)


def drop_low_grasps(result: DetectionResult, trial: TrialScene, min_height: float, floor_z: float) -> DetectionResult:
    """``result`` without the grasps whose centre pixel's surface lies under ``floor_z + min_height`` (m).

    The fingers stop a little above the floor, so a part lower than that (a
    knife's 3 mm blade) slips from them however well the rectangle fits.
    The height is read from the depth image at the grasp's centre (missing
    depth keeps the grasp); an object whose grasps would all go keeps them all.
    """
    cam, depth = trial.scene.camera, trial.rendering.depth

    def high_enough(obj: DetectedObject) -> np.ndarray:
        u = np.clip(np.round(obj.grasps[:, 0]).astype(int), 0, depth.shape[1] - 1)
        v = np.clip(np.round(obj.grasps[:, 1]).astype(int), 0, depth.shape[0] - 1)
        z = pixels_to_world(np.stack([u, v], 1).astype(float), depth[v, u], cam.K, cam.cam_to_world)[:, 2]
        return ~(z < floor_z + min_height)

    return keep_grasps(result, high_enough)


def _on_object(choice: GraspChoice | None, trial: TrialScene, position: int) -> bool:
    """Whether the chosen grasp's centre lies on the mask of ``sample.objects[position]``."""
    if choice is None:
        return False
    u, v = int(round(choice.grasp[0])), int(round(choice.grasp[1]))
    mask = trial.sample.mask == trial.sample.objects[position].index
    return bool(0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and mask[v, u])


def _reason(outcome: GraspOutcome) -> str:
    if outcome.success:
        return "lifted"
    if outcome.lifted_others:
        return "lifted another object"
    return "not held" if not outcome.held else "lifted too little"


def _execute(client: int, trial: TrialScene, grasp: np.ndarray, config: SimGraspConfig,
             position: int) -> tuple[str, float, bool]:
    """Execute ``grasp`` on ``sample.objects[position]``: outcome, its rise (metres), success."""
    body = trial.bodies[position]
    cam = trial.scene.camera
    intrinsics = Intrinsics(fx=float(cam.K[0, 0]), fy=float(cam.K[1, 1]), cx=float(cam.K[0, 2]),
                            cy=float(cam.K[1, 2]), width=cam.width, height=cam.height)
    try:
        pose = camera_grasp_pose(grasp, trial.rendering.depth, intrinsics, cam.cam_to_world, PoseConfig())
    except DataError:
        return "no depth", 0.0, False
    gripper = Gripper.create(client, config.labels.gripper)
    outcome = gripper.execute(pose.matrix, pose.width + config.opening_margin, body,
                              list(other_bodies(trial.scene, body)))
    return _reason(outcome), outcome.owner_rise, outcome.success


def run_trial(client: int, index: int, config: SimGraspConfig, detector: Detector | None,
              texture_dir: Path) -> tuple[SimTrial, TrialScene, GraspChoice | None]:
    """Build trial ``index``'s scene, detect, choose, execute (see the module docstring)."""
    kind_code = SCENE_KINDS.index(config.scenes)
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), kind_code, index, attempt]))
        touching = config.scenes == "multi" and attempt < TOUCHING_ATTEMPTS
        trial = build_trial_scene(client, config.scenes, rng, texture_dir, config.width, config.height,
                                  config.labels, require_touching=touching)
        if trial is not None:
            break
    else:
        raise DataError(None, f"trial {index}: no scene with a graspable target in {MAX_ATTEMPTS} attempts")
    if detector is None:
        result = oracle_result(trial)
    else:
        result = detector(trial.rendering.rgb, depth=trial.rendering.depth)
    if config.pick == "target":  # only the target's class can be chosen: filter (and pose) no other's grasps
        result = replace(result, objects=result.objects_named(trial.target_name))
    if config.min_height > 0:
        result = drop_low_grasps(result, trial, config.min_height, config.labels.gripper.floor_z)
    if config.max_blockage is not None:
        cam = trial.scene.camera
        result = drop_blocked_grasps(result, trial.rendering.depth, cam.K, cam.cam_to_world, config.max_blockage,
                                     config.opening_margin, config.labels.gripper)
    if config.pick == "target":
        choice = result.grasp_for(trial.target_name, config.min_score, fallback=config.fallback, rule=config.rule)
        position: int | None = trial.target
    else:
        choice = result.best_grasp()
        position = None if choice is None else _found_object(choice, trial)
    if choice is None:
        reason, rise, success = "no grasp chosen", 0.0, False
    elif position is None:
        reason, rise, success = NO_MATCH, 0.0, False
    else:
        reason, rise, success = _execute(client, trial, choice.grasp, config, position)
    name = trial.sample.objects[position].name if position is not None else "none"
    row = SimTrial(index=index, target=name, objects=len(trial.sample.objects), touching=trial.touching,
                   predicted=position is not None and _on_object(choice, trial, position), success=success,
                   reason=reason, rise=rise, grasp=None if choice is None else tuple(float(v) for v in choice.grasp),
                   above_threshold=choice is not None and choice.above_threshold)
    return row, trial, choice


def _found_object(choice: GraspChoice, trial: TrialScene) -> int | None:
    """Position in ``sample.objects`` of the visible object the chosen detection's box found (None: none)."""
    index = detected_object(choice.obj.box, trial.sample.annotation)
    return next((k for k, o in enumerate(trial.sample.objects) if o.index == index), None) if index else None


def trial_picture(trial: TrialScene, row: SimTrial, choice: GraspChoice | None, pick: str = "target") -> Image.Image:
    """The trial's image with the target's box (``pick="any"``: the chosen detection's; none without a
    choice) and the chosen grasp, captioned with the outcome."""
    grasps = np.zeros((0, 5)) if choice is None else choice.grasp[None]
    verdict = "OK" if row.success else row.reason
    if pick == "any":
        boxes = [] if choice is None else [choice.obj.box]
    else:
        boxes = [trial.sample.objects[trial.target].box]
    return draw_objects(trial.rendering.rgb, [DrawnObject(box=box, label=f"{row.target}: {verdict}", grasps=grasps)
                                              for box in boxes])


def picture_grid(pictures: list[Image.Image], columns: int = 3) -> Image.Image:
    """The pictures (all one size) tiled left to right, top to bottom, on white."""
    w, h = pictures[0].size
    rows = -(-len(pictures) // columns)
    cols = min(columns, len(pictures))
    grid = Image.new("RGB", (cols * w, rows * h), (255, 255, 255))
    for k, picture in enumerate(pictures):
        grid.paste(picture, ((k % columns) * w, (k // columns) * h))
    return grid


def sim_grasp(config: SimGraspConfig, detector: Detector | None = None, progress: bool = True) -> SimGraspResult:
    """Run ``config.trials`` trials with ``detector`` (None: requires ``config.oracle``)."""
    import pybullet as p
    from tqdm import tqdm

    from roigd.synth.scene import connect

    config.validate()
    if detector is None and not config.oracle:
        raise UsageError("sim-grasp needs a detector unless it runs in oracle mode")
    if detector is not None and not config.oracle:
        unknown = [name for name in CATEGORIES if name not in detector.class_names]
        if unknown:
            raise UsageError(f"the model does not know the synthetic classes {', '.join(unknown)}: "
                             "sim-grasp needs a model trained on `roigd synth` scenes")
    report = SimGraspReport(config=config)
    pictures: list[Image.Image] = []
    client = connect()
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-sim-grasp-"))
    bar = tqdm(total=config.trials, unit="trial", desc=f"sim-grasp {config.scenes}", file=sys.stderr,
               disable=not progress)
    try:
        for index in range(config.trials):
            row, trial, choice = run_trial(client, index, config, None if config.oracle else detector, texture_dir)
            report.trials.append(row)
            if len(pictures) < config.pictures:
                pictures.append(trial_picture(trial, row, choice, config.pick))
            bar.update()
    finally:
        bar.close()
        p.disconnect(client)
        shutil.rmtree(texture_dir, ignore_errors=True)
    return SimGraspResult(report=report, picture=picture_grid(pictures) if pictures else None)
