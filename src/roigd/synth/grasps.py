"""Grasp labelling: 5-D rectangles that the gripper can close on an object from above.

For each visible object, candidate rectangles are sampled with their centre on
the object's visible mask (pixels far from the mask's edge drawn more often)
and an angle drawn mostly around the object's narrowest horizontal direction.
A candidate is kept when

1. the rectangle holds no pixel of another object (it lies on the visible part);
2. horizontal rays, cast in the simulator towards the centre from both
   finger sides at several heights between the finger tips and the object's
   top, find this object, with any other body they meet lying beyond the
   open fingers, and the object's width along the closing
   line (plus a clearance on each side) fits in the gripper's opening, and
   the surface where each finger first touches faces the finger (its normal
   lies within ``max_contact_angle`` of the closing direction), and the
   object spans the whole jaw on both sides with a surface that recedes by
   at most ``span_tolerance`` (no grasps half off an end);
3. the gripper pose that :func:`roigd.synth.pose.grasp_to_pose` derives from
   the final rectangle and the depth image (the pose that verification and a
   robot would use) agrees with the geometry of step 2;
4. the two fingers, swept from ``approach_distance`` above down to their
   final depth at that opening, and the palm touch nothing (collision
   queries against every body, the table included);
5. no kept grasp of the object lies within ``min_distance`` pixels with an
   angle within ``min_angle`` degrees (spatial de-duplication).

Rectangles: w is the opening projected into the image, h the finger width.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt

from roigd.errors import DataError
from roigd.geometry import angle_difference, grasp_pixels, points_in_grasps
from roigd.synth.camera import intersect_horizontal_plane, pixels_to_world, world_to_pixels
from roigd.synth.gripper import GripperConfig, matrix_to_quaternion, tip_target
from roigd.synth.pose import GraspPose, grasp_to_pose
from roigd.synth.scene import Rendering, Scene


@dataclass(frozen=True)
class LabelConfig:
    """Grasp labelling settings.

    gripper: the gripper the labels are for (opening, finger size, depth).
    tries_per_object: candidate rectangles tried per object.
    give_up_after: stop trying an object after this many candidates without a grasp.
    max_per_object: stop after this many grasps on one object.
    clearance: free space (metres) required beside the object on each side.
    collision_margin: probes must stay this far (metres) from every body.
    min_distance, min_angle: de-duplication (pixels, degrees).
    min_pixels: objects with fewer visible pixels get no grasps.
    span_tolerance: across the jaw, the object's surface facing each finger
        may recede by at most this much (metres): fingers press on their
        whole width, not on a rounded end.
    edge_pixels: candidate centres keep this far (pixels) from the mask's edge
        when the object has enough such pixels; farther pixels are drawn more often.
    minor_axis_share, minor_axis_spread: share of candidate angles drawn
        around the object's narrowest horizontal direction, and their spread (degrees).
    local_axis_share: share of candidate angles drawn (with the same spread)
        around the direction across the mask's local thickness at the
        candidate's centre (towards the nearest pixel off the mask):
        the radial direction on a tape roll's wall, where the object's
        narrowest direction means nothing. The rest are uniform.
    heights, lateral: ray levels along the fingers and ray rows across the jaw.
    max_contact_angle: largest angle (degrees) between the closing direction
        and the surface normal where each finger first touches (antipodal test).
    """

    gripper: GripperConfig = field(default_factory=GripperConfig)
    tries_per_object: int = 100
    give_up_after: int = 30
    max_per_object: int = 14
    clearance: float = 0.005
    collision_margin: float = 0.002
    min_distance: float = 4.0
    min_angle: float = 20.0
    min_pixels: int = 30
    heights: int = 4
    lateral: int = 3
    max_contact_angle: float = 25.0
    edge_pixels: float = 3.0
    span_tolerance: float = 0.004
    minor_axis_share: float = 0.4
    local_axis_share: float = 0.3
    minor_axis_spread: float = 20.0


_FAR = [0.0, 0.0, -50.0]


class _Probes:
    """Collision-only boxes for the two swept fingers and the palm."""

    def __init__(self, client: int, gripper: GripperConfig) -> None:
        import pybullet as p

        self.client, self.cfg = client, gripper
        sweep = gripper.finger_length + gripper.approach_distance
        finger = p.createCollisionShape(p.GEOM_BOX, halfExtents=[gripper.finger_thickness / 2,
                                                                  gripper.finger_width / 2, sweep / 2],
                                        physicsClientId=client)
        self.palm_half = 0.01 + gripper.approach_distance / 2
        palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=[gripper.max_opening / 2 + gripper.finger_thickness,
                                                                gripper.finger_width / 2, self.palm_half],
                                      physicsClientId=client)
        self.fingers = [p.createMultiBody(0, finger, basePosition=_FAR, physicsClientId=client) for _ in range(2)]
        self.palm = p.createMultiBody(0, palm, basePosition=_FAR, physicsClientId=client)
        self.sweep = sweep

    def remove(self) -> None:
        import pybullet as p

        for body in (*self.fingers, self.palm):
            p.removeBody(body, physicsClientId=self.client)

    def collides(self, pose: GraspPose, opening: float, bodies: list[int], margin: float) -> bool:
        """Whether the swept fingers (at ``opening``) or the palm come within ``margin`` of any body."""
        import pybullet as p

        rot = pose.rotation
        tips = tip_target(pose.matrix, self.cfg)
        orientation = matrix_to_quaternion(rot)
        back = -rot[:, 2]
        offset = opening / 2 + self.cfg.finger_thickness / 2
        centres = [tips + back * self.sweep / 2 - rot[:, 0] * offset, tips + back * self.sweep / 2 + rot[:, 0] * offset,
                   tips + back * (self.cfg.finger_length + self.palm_half)]
        for probe, centre in zip((*self.fingers, self.palm), centres):
            p.resetBasePositionAndOrientation(probe, centre.tolist(), orientation, physicsClientId=self.client)
        try:
            for probe in (*self.fingers, self.palm):
                for body in bodies:
                    if p.getClosestPoints(probe, body, margin, physicsClientId=self.client):
                        return True
            return False
        finally:
            for probe in (*self.fingers, self.palm):
                p.resetBasePositionAndOrientation(probe, _FAR, [0, 0, 0, 1], physicsClientId=self.client)


def _closing_direction(centre: np.ndarray, theta: float, height: float, K: np.ndarray,
                       cam_to_world: np.ndarray) -> np.ndarray:
    """Horizontal unit world direction whose image at ``centre`` runs at ``theta`` degrees."""
    t = np.deg2rad(theta)
    step = 10.0 * np.array([np.cos(t), -np.sin(t)])
    ends = intersect_horizontal_plane(np.stack([centre - step, centre + step]), height, K, cam_to_world)
    d = ends[1] - ends[0]
    d[2] = 0.0
    return d / max(np.linalg.norm(d), 1e-12)


def _cast(client: int, starts: np.ndarray, ends: np.ndarray, owner: int) -> tuple[np.ndarray, ...]:
    """First hits of rays (N, 3) -> (N, 3); rays that first meet another body are cast again from
    just past it, so the owner behind a neighbour is still found.

    Returns hit ids (N,), points (N, 3), normals (N, 3) and, per ray, the
    distance along the ray (metres) of the nearest other body (inf if none).
    """
    import pybullet as p

    n = starts.shape[0]
    ids = np.full(n, -1)
    points, normals = np.zeros((n, 3)), np.zeros((n, 3))
    obstacle = np.full(n, np.inf)
    todo = np.arange(n)
    origin = starts.copy()
    for _ in range(3):
        hits = p.rayTestBatch(origin[todo].tolist(), ends[todo].tolist(), physicsClientId=client)
        again = []
        for k, h in zip(todo, hits):
            ids[k], points[k], normals[k] = h[0], h[3], h[4]
            if h[0] not in (-1, owner):
                obstacle[k] = min(obstacle[k], float(np.linalg.norm(np.asarray(h[3]) - starts[k])))
                direction = ends[k] - starts[k]
                origin[k] = np.asarray(h[3]) + direction / max(np.linalg.norm(direction), 1e-12) * 0.0005
                again.append(k)
        if not again:
            break
        todo = np.asarray(again)
    return ids, points, normals, obstacle


def _owner_extent(client: int, owner: int, centre: np.ndarray, closing: np.ndarray, jaw: np.ndarray,
                  levels: np.ndarray, cfg: LabelConfig) -> tuple[float, float] | None:
    """Largest distance (metres) of the owner from ``centre`` along ``closing`` and the distance
    from ``centre`` of the nearest other body on the finger paths; None if the owner cannot be held.

    Rays run from both finger sides towards the centre line, at every level
    (heights) and at ``cfg.lateral`` offsets across the jaw.
    """
    reach = cfg.gripper.max_opening / 2 + cfg.gripper.finger_thickness
    across = np.linspace(-0.45, 0.45, cfg.lateral) * cfg.gripper.finger_width
    base = np.array([centre[0], centre[1], 0.0])
    ends = (base + levels[:, None, None] * np.array([0.0, 0.0, 1.0]) + across[None, :, None] * jaw)
    ends = np.broadcast_to(ends, (2, *ends.shape)).reshape(-1, 3)
    starts = (ends.reshape(2, -1, 3) + np.array([-1.0, 1.0])[:, None, None] * closing * reach).reshape(-1, 3)
    ids, points, normals, obstacle = _cast(client, starts, ends, owner)
    is_owner = (ids == owner).reshape(2, -1, cfg.lateral)
    if not is_owner.any(axis=1).all():
        return None
    reach_of = np.abs((points - centre) @ closing).reshape(2, -1)
    normals = normals.reshape(2, -1, 3)
    flat = is_owner.reshape(2, -1)
    cos_limit = np.cos(np.deg2rad(cfg.max_contact_angle))
    row_reach = np.where(is_owner, reach_of.reshape(is_owner.shape), -1.0).max(axis=1)  # (2, lateral)
    if np.any(row_reach.min(axis=1) < row_reach.max(axis=1) - cfg.span_tolerance):
        return None
    extent = 0.0
    for side in range(2):
        k = int(np.argmax(np.where(flat[side], reach_of[side], -1.0)))
        normal = normals[side, k]
        if abs(float(normal @ closing)) < cos_limit * max(float(np.linalg.norm(normal)), 1e-12):
            return None
        extent = max(extent, float(reach_of[side, k]))
    finite = np.isfinite(obstacle)
    nearest_other = float((reach - obstacle[finite]).min()) if finite.any() else np.inf
    return extent, nearest_other


def _image_rectangle(point: np.ndarray, closing: np.ndarray, jaw: np.ndarray, width: float, finger: float,
                     centre_px: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """(5,) image grasp whose opening edges are the projections of the fingers at ``point``."""
    ends = np.stack([point - closing * width / 2, point + closing * width / 2,
                     point - jaw * finger / 2, point + jaw * finger / 2])
    uv, _ = world_to_pixels(ends, K, cam_to_world)
    w_vec = uv[1] - uv[0]
    theta = -np.rad2deg(np.arctan2(w_vec[1], w_vec[0]))
    theta = float(np.mod(theta + 90.0, 180.0) - 90.0)
    return np.array([centre_px[0], centre_px[1], np.linalg.norm(w_vec), np.linalg.norm(uv[3] - uv[2]), theta])


@dataclass(frozen=True)
class _View:
    """What labelling needs of one render, computed once per scene."""

    K: np.ndarray
    cam_to_world: np.ndarray
    seg: np.ndarray
    depth: np.ndarray
    table_body: int


def _try_candidate(client: int, view: _View, owner: int, owner_pixels: np.ndarray, owner_z: np.ndarray,
                   centre_px: np.ndarray, theta: float, probes: _Probes, bodies: list[int],
                   cfg: LabelConfig) -> np.ndarray | None:
    """One candidate through checks 1-4 of the module docstring; the (5,) grasp or None.

    owner_pixels: (P, 2) the owner's visible pixels; owner_z: (P,) their world heights.
    """
    K, c2w, seg, depth = view.K, view.cam_to_world, view.seg, view.depth
    u, v = int(centre_px[0]), int(centre_px[1])
    point = pixels_to_world(centre_px[None], depth[v, u:u + 1], K, c2w)[0]
    closing = _closing_direction(centre_px, theta, point[2], K, c2w)
    jaw = np.cross([0.0, 0.0, -1.0], closing)
    g = cfg.gripper
    probe_rect = _image_rectangle(point, closing, jaw, g.max_opening, g.finger_width, centre_px, K, c2w)
    inside = points_in_grasps(owner_pixels, probe_rect[None])[0]
    if not inside.any():
        return None
    top = float(np.nanmax(owner_z[inside]))
    tip_z = max(top - g.grasp_depth, g.floor_z + g.floor_clearance)
    levels = np.linspace(tip_z + 0.001, max(top - 0.001, tip_z + 0.001), cfg.heights)
    found = _owner_extent(client, owner, point, closing, jaw, levels, cfg)
    if found is None:
        return None
    extent, nearest_other = found
    opening = 2 * extent + 2 * cfg.clearance
    if opening > g.max_opening or opening / 2 + g.finger_thickness + cfg.clearance > nearest_other:
        return None
    rect = _image_rectangle(point, closing, jaw, opening, g.finger_width, centre_px, K, c2w)
    pix = grasp_pixels(rect[None], seg.shape)
    ids = seg[pix[:, 1], pix[:, 0]]
    if np.any((ids >= 0) & (ids != owner) & (ids != view.table_body)):
        return None
    try:
        pose = grasp_to_pose(rect, depth, K, c2w)
    except DataError:
        return None
    if (abs(pose.position[2] - top) > 0.005 or abs(pose.width - opening) > 0.003
            or np.linalg.norm(pose.position[:2] - point[:2]) > 0.002):
        return None
    if probes.collides(pose, min(pose.width, g.max_opening), bodies, cfg.collision_margin):
        return None
    return rect


def label_grasps(scene: Scene, rendering: Rendering, visible: list[int], rng: np.random.Generator,
                 config: LabelConfig = LabelConfig()) -> dict[int, np.ndarray]:
    """Grasps (G_i, 5) for each object position in ``visible`` (positions in ``scene.objects``)."""
    client = scene.client
    view = _View(K=scene.camera.K, cam_to_world=scene.camera.cam_to_world, seg=rendering.segmentation,
                 depth=rendering.depth, table_body=scene.table_body)
    probes = _Probes(client, config.gripper)
    bodies = [o.body for o in scene.objects] + [scene.table_body]
    out: dict[int, np.ndarray] = {}
    try:
        for pos in visible:
            out[pos] = _label_object(client, view, scene.objects[pos].body, rng, probes, bodies, config)
    finally:
        probes.remove()
    return out


def _label_object(client: int, view: _View, body: int, rng: np.random.Generator, probes: _Probes,
                  bodies: list[int], cfg: LabelConfig) -> np.ndarray:
    vs, us = np.nonzero(view.seg == body)
    kept: list[np.ndarray] = []
    if us.size < cfg.min_pixels:
        return np.zeros((0, 5))
    pixels = np.stack([us, vs], axis=1).astype(np.float64)
    v0, u0 = max(vs.min() - 1, 0), max(us.min() - 1, 0)
    crop = view.seg[v0:vs.max() + 2, u0:us.max() + 2] == body
    weights, across = edge_distance_and_direction(crop, us - u0, vs - v0)
    weights = np.where(weights >= cfg.edge_pixels, weights, 0.0) if (weights >= cfg.edge_pixels).sum() \
        >= cfg.min_pixels // 2 else np.ones(us.size)
    weights = weights / weights.sum()
    points = pixels_to_world(pixels, view.depth[vs, us], view.K, view.cam_to_world)
    minor = _minor_axis(points)
    draws = rng.choice(us.size, size=cfg.tries_per_object, p=weights)
    for attempt, k in enumerate(draws):
        if not kept and attempt >= cfg.give_up_after:
            break
        centre = pixels[k]
        theta = _candidate_angle(points[k], minor, across[k], view, rng, cfg)
        if kept and _near_duplicate(centre, theta, np.stack(kept), cfg):
            continue
        rect = _try_candidate(client, view, body, pixels, points[:, 2], centre, theta, probes, bodies, cfg)
        if rect is not None:
            kept.append(rect)
            if len(kept) >= cfg.max_per_object:
                break
    return np.stack(kept) if kept else np.zeros((0, 5))


def edge_distance_and_direction(mask: np.ndarray, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the mask pixels (us, vs): distance (pixels) to the nearest pixel off the mask, and the
    image direction (du, dv) towards it, (P,) and (P, 2): across the mask's local thickness, on
    its medial axis too (a tape roll's wall: the radial direction). ``mask`` needs a pixel off it."""
    distance, (nv, nu) = distance_transform_edt(mask, return_indices=True)
    direction = np.stack([nu[vs, us] - us, nv[vs, us] - vs], axis=1).astype(np.float64)
    return distance[vs, us], direction


def _minor_axis(points: np.ndarray) -> np.ndarray:
    """Horizontal unit direction (3,) across which the object's visible points are narrowest."""
    xy = points[np.all(np.isfinite(points), axis=1), :2]
    if xy.shape[0] < 3:
        return np.array([1.0, 0.0, 0.0])
    _, vectors = np.linalg.eigh(np.cov((xy - xy.mean(axis=0)).T))
    return np.array([vectors[0, 0], vectors[1, 0], 0.0])


def _candidate_angle(point: np.ndarray, minor: np.ndarray, across: np.ndarray, view: _View,
                     rng: np.random.Generator, cfg: LabelConfig) -> float:
    """Image angle (degrees) of a candidate: near the object's minor axis, near the direction
    across the mask at the candidate (``across``, (2,) image (du, dv)), or uniform."""
    draw = rng.uniform()
    if draw < cfg.minor_axis_share:
        uv, _ = world_to_pixels(np.stack([point, point + 0.01 * minor]), view.K, view.cam_to_world)
        d = uv[1] - uv[0]
    elif draw < cfg.minor_axis_share + cfg.local_axis_share and np.hypot(*across) > 1e-6:
        d = across
    else:
        return float(rng.uniform(-90.0, 90.0))
    theta = -np.rad2deg(np.arctan2(d[1], d[0])) + rng.normal(0.0, cfg.minor_axis_spread)
    return float(np.mod(theta + 90.0, 180.0) - 90.0)


def _near_duplicate(centre: np.ndarray, theta: float, kept: np.ndarray, cfg: LabelConfig) -> bool:
    close = np.hypot(kept[:, 0] - centre[0], kept[:, 1] - centre[1]) < cfg.min_distance
    similar = angle_difference(kept[:, 4], theta) < cfg.min_angle
    return bool(np.any(close & similar))
