"""Checking grasp labels in simulation (``roigd synth-verify``).

Scenes are rebuilt from ``Scenes/<id>.json``; sampled labelled grasps are
turned into gripper poses from the *written* depth image (millimetres) and the
camera, exactly as a robot would, and executed with the simulated gripper.
As a control, each sampled label is paired with a random rectangle on the same
object (centre uniform on its visible mask, random angle, random opening).
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roigd.data.vmrd import VMRDDataset
from roigd.errors import DataError, UsageError
from roigd.synth.gripper import Gripper, GripperConfig
from roigd.synth.pose import grasp_to_pose
from roigd.synth.scene import connect, rebuild_scene, settle
from roigd.synth.writer import META_FILE, read_scene_record


@dataclass(frozen=True)
class Trial:
    """One executed grasp."""

    image_id: str
    owner_index: int
    category: str
    kind: str  # "label" or "random"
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
    path = root / META_FILE
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(path, "no such file (not a roigd synth data set?)") from None
    return GripperConfig(**meta["labels"]["gripper"])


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
            record = read_scene_record(root, data.image_id)
            scene = rebuild_scene(client, record, texture_dir)
            settle(client, [o.body for o in scene.objects], settle_steps)
            gripper = Gripper.create(client, gripper_config)
            state = p.saveState(physicsClientId=client)
            position_of = {item["index"]: pos for pos, item in enumerate(record["objects"]) if item["index"]}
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
