"""Scene building in pybullet: a table, objects dropped and settled, a camera, a render.

A scene is built in a pybullet client in DIRECT mode from a numpy random
generator, so that one seed always gives one scene. The result is a
:class:`Scene` (the bodies and everything needed to rebuild them) and a
:class:`Rendering` (RGB, depth in metres, instance ids).

World frame: metres, z up, the table top is the plane z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roigd.synth.camera import Camera, look_down_camera
from roigd.synth.objects import ObjectSpec, random_object, spawn_object
from roigd.synth.textures import TableLook, make_table_texture, random_table_look

OVERLAP_LEVELS = ("none", "low", "high")

TABLE_HALF = (0.8, 0.6, 0.03)
FLOOR_Z = -0.75
FALLEN_Z = -0.05


@dataclass(frozen=True)
class SceneConfig:
    """How scenes are drawn.

    width, height: image size in pixels.
    min_objects, max_objects: number of objects dropped (some may end hidden).
    overlap: "none" (objects apart), "low" (touching), "high" (piled, stacked).
    camera_height: range of the camera's height above the table (metres).
    depression: range of the angle between optical axis and table (degrees).
    fov: range of the vertical field of view (degrees).
    target_jitter: metres by which the camera's target is moved off the objects' centre.
    max_settle_steps: physics steps (1/240 s) allowed for the objects to come to rest.
    """

    width: int = 640
    height: int = 480
    min_objects: int = 3
    max_objects: int = 8
    overlap: str = "low"
    camera_height: tuple[float, float] = (0.6, 0.9)
    depression: tuple[float, float] = (60.0, 80.0)
    fov: tuple[float, float] = (38.0, 45.0)
    target_jitter: float = 0.04
    max_settle_steps: int = 720


@dataclass(frozen=True)
class Lighting:
    """Light of one render (pybullet's TinyRenderer parameters)."""

    direction: tuple[float, float, float]
    colour: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float
    shadow: bool


@dataclass
class PlacedObject:
    """An object in a built scene: its spec, body id and settled pose."""

    spec: ObjectSpec
    body: int
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass
class Scene:
    """A settled scene in a pybullet client."""

    client: int
    objects: list[PlacedObject]
    camera: Camera
    lighting: Lighting
    table: TableLook
    table_body: int
    parents: dict[int, tuple[int, ...]] = field(default_factory=dict)
    """For each object position in ``objects``, the positions of the objects it lies on."""

    def body_to_position(self) -> dict[int, int]:
        return {o.body: i for i, o in enumerate(self.objects)}


@dataclass(frozen=True)
class Rendering:
    """One camera image.

    rgb: (H, W, 3) uint8. depth: (H, W) float32 z-depth in metres (NaN: nothing).
    segmentation: (H, W) int32 pybullet body ids (-1: nothing).
    """

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray


# ----------------------------------------------------------------------------
# World
# ----------------------------------------------------------------------------

def connect() -> int:
    """A new pybullet client in DIRECT mode (no window)."""
    import pybullet as p

    return p.connect(p.DIRECT)


def reset_world(client: int, table: TableLook, texture_dir: Path) -> int:
    """Empty the world, add gravity, the floor and the table (top at z = 0); returns the table's id."""
    import pybullet as p

    p.resetSimulation(physicsClientId=client)
    p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
    floor_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    floor_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[4.0, 4.0, 0.001],
                                    rgbaColor=list(table.floor_rgba), physicsClientId=client)
    p.createMultiBody(0, floor_col, floor_vis, basePosition=[0, 0, FLOOR_Z], physicsClientId=client)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(TABLE_HALF), physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(TABLE_HALF), rgbaColor=[1, 1, 1, 1],
                              physicsClientId=client)
    body = p.createMultiBody(0, col, vis, basePosition=[0, 0, -TABLE_HALF[2]], physicsClientId=client)
    texture = p.loadTexture(str(make_table_texture(table, texture_dir)), physicsClientId=client)
    p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=table.friction, physicsClientId=client)
    return body


# ----------------------------------------------------------------------------
# Placing objects
# ----------------------------------------------------------------------------

_LAYOUT = {  # overlap -> (spread radius in metres, share dropped on top, footprint margin in metres)
    "none": (0.15, 0.0, 0.02),
    "low": (0.11, 0.1, 0.0),
    "high": (0.08, 0.45, -0.01),
}


def _yawed(orientation: tuple, yaw: float) -> tuple[float, float, float, float]:
    import pybullet as p

    return p.multiplyTransforms([0, 0, 0], p.getQuaternionFromEuler([0, 0, yaw]), [0, 0, 0], orientation)[1]


def _xy_overlap(a: tuple, b: tuple, margin: float) -> bool:
    (a0, a1), (b0, b1) = a, b
    return all(a0[k] - margin < b1[k] and b0[k] - margin < a1[k] for k in range(2))


def _place(client: int, spec: ObjectSpec, rng: np.random.Generator, placed: list[tuple],
           spread: float, margin: float, base_z: float, centre: np.ndarray | None) -> tuple | None:
    """Spawn ``spec`` at a free spot (AABBs apart in x, y) at height ``base_z``; None if none found."""
    import pybullet as p

    orientation = _yawed(spec.drop_orientation, rng.uniform(0, 2 * math.pi))
    body = spawn_object(client, spec, (0.0, 0.0, 2.0), orientation)
    lo, hi = p.getAABB(body, physicsClientId=client)
    offset_z = 2.0 - lo[2]
    for attempt in range(40):
        if centre is None:
            radius = spread * (1.0 + 0.06 * attempt)
            r, a = radius * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            xy = np.array([r * math.cos(a), r * math.sin(a)])
        else:
            xy = centre + rng.normal(0.0, 0.025, size=2)
        pos = (float(xy[0]), float(xy[1]), base_z + offset_z + 0.003)
        p.resetBasePositionAndOrientation(body, pos, orientation, physicsClientId=client)
        aabb = p.getAABB(body, physicsClientId=client)
        if not any(_xy_overlap(aabb, other, margin) for other in placed):
            return body, aabb
    p.removeBody(body, physicsClientId=client)
    return None


def drop_objects(client: int, config: SceneConfig, rng: np.random.Generator) -> list[PlacedObject]:
    """Draw and place objects in one or two layers (by ``config.overlap``) above the table."""
    spread, top_share, margin = _LAYOUT[config.overlap]
    n = int(rng.integers(config.min_objects, config.max_objects + 1))
    spread *= math.sqrt(max(n, 3) / 3.0)
    specs = [random_object(rng) for _ in range(n)]
    on_top = rng.uniform(size=n) < top_share
    objects, ground_boxes, top_boxes = [], [], []
    for spec, top in sorted(zip(specs, on_top), key=lambda st: bool(st[1])):
        if top and ground_boxes:
            below = ground_boxes[int(rng.integers(len(ground_boxes)))]
            centre = (np.asarray(below[0][:2]) + np.asarray(below[1][:2])) / 2.0
            base_z = max(b[1][2] for b in ground_boxes) + 0.01
            result = _place(client, spec, rng, top_boxes, spread, 0.0, base_z, centre)
            boxes = top_boxes
            if result is None:
                result = _place(client, spec, rng, ground_boxes, spread, margin, 0.0, None)
                boxes = ground_boxes
        else:
            result = _place(client, spec, rng, ground_boxes, spread, margin if ground_boxes else 0.0, 0.0, None)
            boxes = ground_boxes
        if result is not None:
            boxes.append(result[1])
            objects.append(PlacedObject(spec=spec, body=result[0]))
    return objects


def settle(client: int, bodies: list[int], max_steps: int, chunk: int = 40, speed: float = 0.01) -> int:
    """Step physics until every body is slower than ``speed`` (m/s, rad/s); returns steps taken."""
    import pybullet as p

    steps = 0
    while steps < max_steps:
        for _ in range(chunk):
            p.stepSimulation(physicsClientId=client)
        steps += chunk
        moving = False
        for body in bodies:
            lin, ang = p.getBaseVelocity(body, physicsClientId=client)
            if max(map(abs, lin)) > speed or max(map(abs, ang)) > 5 * speed:
                moving = True
                break
        if not moving and steps >= 2 * chunk:
            break
    return steps


def support_relations(client: int, objects: list[PlacedObject], normal_z: float = 0.3) -> dict[int, tuple[int, ...]]:
    """Positions of the objects each object lies on, from contacts and z-order.

    Object a lies on object b when they touch with a contact normal (from b
    towards a) pointing upwards by more than ``normal_z`` and a's AABB centre
    is higher than b's.
    """
    import pybullet as p

    centres = [sum(p.getAABB(o.body, physicsClientId=client)[k][2] for k in range(2)) / 2 for o in objects]
    parents: dict[int, list[int]] = {i: [] for i in range(len(objects))}
    for a, obj_a in enumerate(objects):
        for b, obj_b in enumerate(objects):
            if a == b or centres[a] <= centres[b]:
                continue
            contacts = p.getContactPoints(bodyA=obj_a.body, bodyB=obj_b.body, physicsClientId=client)
            if any(c[7][2] > normal_z for c in contacts):
                parents[a].append(b)
    return {i: tuple(v) for i, v in parents.items()}


def random_lighting(rng: np.random.Generator) -> Lighting:
    """Light from a random direction above the table with random strength and tint."""
    elevation, azimuth = math.radians(rng.uniform(35, 85)), rng.uniform(0, 2 * math.pi)
    direction = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
    tint = rng.uniform(0.85, 1.0, size=3)
    return Lighting(direction=tuple(round(d, 5) for d in direction), colour=tuple(round(float(t), 4) for t in tint),
                    ambient=round(float(rng.uniform(0.45, 0.7)), 4), diffuse=round(float(rng.uniform(0.3, 0.55)), 4),
                    specular=round(float(rng.uniform(0.0, 0.2)), 4), shadow=bool(rng.uniform() < 0.3))


def random_camera(rng: np.random.Generator, config: SceneConfig, centre: np.ndarray) -> Camera:
    """A camera looking down at ``centre`` (x, y) with jittered height, angle and target."""
    target = np.array([centre[0], centre[1], 0.0]) + np.append(rng.uniform(-1, 1, 2) * config.target_jitter, 0.0)
    return look_down_camera(target, height=float(rng.uniform(*config.camera_height)),
                            depression=float(rng.uniform(*config.depression)), yaw=float(rng.uniform(0, 360)),
                            width=config.width, height_px=config.height, fov=float(rng.uniform(*config.fov)))


def build_scene(client: int, config: SceneConfig, rng: np.random.Generator, texture_dir: Path) -> Scene:
    """Build, drop and settle a random scene in ``client`` (the world is reset first)."""
    import pybullet as p

    table = random_table_look(rng)
    table_body = reset_world(client, table, texture_dir)
    objects = drop_objects(client, config, rng)
    settle(client, [o.body for o in objects], config.max_settle_steps)
    kept = []
    for obj in objects:
        pos, orn = p.getBasePositionAndOrientation(obj.body, physicsClientId=client)
        if p.getAABB(obj.body, physicsClientId=client)[1][2] < FALLEN_Z:
            p.removeBody(obj.body, physicsClientId=client)
            continue
        obj.position = tuple(round(v, 6) for v in pos)
        obj.orientation = tuple(round(v, 7) for v in orn)
        kept.append(obj)
    centre = np.mean([o.position[:2] for o in kept], axis=0) if kept else np.zeros(2)
    camera = random_camera(rng, config, centre)
    scene = Scene(client=client, objects=kept, camera=camera, lighting=random_lighting(rng), table=table,
                  table_body=table_body)
    scene.parents = support_relations(client, kept)
    return scene


def render(scene: Scene) -> Rendering:
    """Render RGB, depth (metres) and body ids with TinyRenderer."""
    import pybullet as p

    cam, light = scene.camera, scene.lighting
    _, _, rgba, depth, seg = p.getCameraImage(
        cam.width, cam.height, cam.view_matrix(), cam.projection_matrix(),
        lightDirection=list(light.direction), lightColor=list(light.colour), lightDistance=2.0,
        shadow=int(light.shadow), lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
        lightSpecularCoeff=light.specular, renderer=p.ER_TINY_RENDERER, physicsClientId=scene.client)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
    depth = cam.depth_from_buffer(np.asarray(depth, dtype=np.float64).reshape(cam.height, cam.width))
    seg = np.asarray(seg, dtype=np.int64).reshape(cam.height, cam.width)
    return Rendering(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth,
                     segmentation=np.where(seg < 0, -1, seg & ((1 << 24) - 1)).astype(np.int32))


def rebuild_scene(client: int, record: dict, texture_dir: Path) -> Scene:
    """Rebuild a scene from its written record (see :mod:`roigd.synth.writer`), objects at rest poses."""
    table = TableLook.from_dict(record["table"])
    table_body = reset_world(client, table, texture_dir)
    objects = []
    for item in record["objects"]:
        spec = ObjectSpec.from_dict(item["spec"])
        pos, orn = tuple(item["position"]), tuple(item["orientation"])
        objects.append(PlacedObject(spec=spec, body=spawn_object(client, spec, pos, orn), position=pos,
                                    orientation=orn))
    light = record["lighting"]
    lighting = Lighting(direction=tuple(light["direction"]), colour=tuple(light["colour"]), ambient=light["ambient"],
                        diffuse=light["diffuse"], specular=light["specular"], shadow=bool(light["shadow"]))
    scene = Scene(client=client, objects=objects, camera=Camera.from_dict(record["camera"]), lighting=lighting,
                  table=table, table_body=table_body)
    scene.parents = {i: tuple(item["parents"]) for i, item in enumerate(record["objects"])}
    return scene
