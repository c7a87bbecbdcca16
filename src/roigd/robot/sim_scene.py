"""Scenes for the simulated robot: one object alone, or a target among others.

Built with :mod:`roigd.synth` (the same objects, table, camera and grasp
labels as the synthetic data sets) in a pybullet DIRECT client. A trial
scene also names its target: a visible object with at least one labelled
grasp, nothing lying on it, and a class no other visible object has (so that
"pick up the mug" means one object). In ``multi`` scenes targets that touch
another object (beside it or lying on it) can be required.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roigd.records import Sample
from roigd.synth.grasps import LabelConfig, label_grasps
from roigd.synth.scene import Rendering, Scene, SceneConfig, build_scene, render
from roigd.synth.writer import scene_sample, visible_objects

SCENE_KINDS = ("single", "multi")


def scene_config(kind: str, width: int, height: int) -> SceneConfig:
    """``single``: one object; ``multi``: 3-6 objects touching and piled (``overlap="high"``)."""
    if kind == "single":
        return SceneConfig(width=width, height=height, min_objects=1, max_objects=1, overlap="none")
    if kind == "multi":
        return SceneConfig(width=width, height=height, min_objects=3, max_objects=6, overlap="high")
    raise ValueError(f"scene kind must be one of {SCENE_KINDS}, got {kind!r}")


@dataclass
class TrialScene:
    """A built scene, its render and its target.

    sample: the ground truth of the render (objects numbered 1.., labelled
        grasps, mask of object indices).
    target: position of the target in ``sample.objects``.
    touching: the target touches another object.
    bodies: the pybullet body id of each of ``sample.objects``.
    """

    scene: Scene
    rendering: Rendering
    sample: Sample
    target: int
    touching: bool
    bodies: tuple[int, ...]

    @property
    def target_name(self) -> str:
        return self.sample.objects[self.target].name


def other_bodies(scene: Scene, body: int) -> tuple[int, ...]:
    """The body ids of every object in ``scene`` (visible or not) but ``body``."""
    return tuple(o.body for o in scene.objects if o.body != body)


def _touches(client: int, body: int, others: list[int]) -> bool:
    import pybullet as p

    return any(p.getContactPoints(bodyA=body, bodyB=other, physicsClientId=client) for other in others)


def _pick_target(scene: Scene, sample: Sample, visible: list[int], rng: np.random.Generator,
                 require_touching: bool) -> tuple[int, bool] | None:
    names = [o.name for o in sample.objects]
    bodies = [o.body for o in scene.objects]
    candidates, touching = [], []
    for k, obj in enumerate(sample.objects):
        if obj.children or names.count(obj.name) > 1 or sample.annotation.grasps_of(k).shape[0] == 0:
            continue
        body = scene.objects[visible[k]].body
        candidates.append(k)
        if _touches(scene.client, body, [b for b in bodies if b != body]):
            touching.append(k)
    pool = touching if require_touching else candidates
    if not pool:
        return None
    k = pool[int(rng.integers(len(pool)))]
    return k, k in touching


def build_trial_scene(client: int, kind: str, rng: np.random.Generator, texture_dir: Path, width: int,
                      height: int, labels: LabelConfig = LabelConfig(),
                      require_touching: bool = False) -> TrialScene | None:
    """Build, render and label one scene and choose its target; None when no object qualifies.

    require_touching: only objects touching another object qualify.
    """
    scene = build_scene(client, scene_config(kind, width, height), rng, texture_dir)
    rendering = render(scene)
    visible = visible_objects(scene, rendering, labels.min_pixels)
    if not visible:
        return None
    grasps = label_grasps(scene, rendering, visible, rng, labels)
    sample = scene_sample("trial", scene, rendering, visible, grasps)
    picked = _pick_target(scene, sample, visible, rng, require_touching)
    if picked is None:
        return None
    target, touching = picked
    bodies = tuple(scene.objects[v].body for v in visible)
    return TrialScene(scene=scene, rendering=rendering, sample=sample, target=target, touching=touching,
                      bodies=bodies)


def render_one_scene(seed: int, kind: str = "multi", width: int = 640, height: int = 480) -> tuple[Scene, Rendering]:
    """Build and render one scene (no labels) in a fresh client that is closed again.

    The returned Scene's bodies are gone with the client; its camera,
    objects' specs and poses stay valid.
    """
    import shutil
    import tempfile

    import pybullet as p

    from roigd.synth.scene import connect

    client = connect()
    texture_dir = Path(tempfile.mkdtemp(prefix="roigd-scene-"))
    try:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDE30]))
        scene = build_scene(client, scene_config(kind, width, height), rng, texture_dir)
        return scene, render(scene)
    finally:
        p.disconnect(client)
        shutil.rmtree(texture_dir, ignore_errors=True)
