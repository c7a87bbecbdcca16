"""A simulated parallel-jaw gripper in pybullet: approach, close, lift, judge.

The gripper is a palm with two box fingers on prismatic joints. Its frame
matches :class:`roigd.synth.pose.GraspPose`: x closes the fingers, y runs
along the jaws, z is the approach direction (from the palm towards the finger
tips). The palm is moved by a fixed constraint with a limited force, so the
gripper stops when it runs into something instead of passing through it.

Usage::

    gripper = Gripper.create(client, GripperConfig())
    outcome = gripper.execute(pose.matrix, pose.width, owner_body, other_bodies)

Metres, kilograms, newtons, seconds (pybullet's default 1/240 s steps).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PARK_POSITION = (0.0, 0.0, 5.0)


@dataclass(frozen=True)
class GripperConfig:
    """Geometry and motion of the gripper.

    max_opening: largest distance between the fingers' inner faces.
    finger_width: finger size along the jaws (the rectangle's h).
    finger_thickness: finger size along the closing direction.
    finger_length: finger size along the approach direction.
    grasp_depth: how far below the grasp point the finger tips go.
    floor_z, floor_clearance: the tips stay ``floor_clearance`` above the
        table top ``floor_z`` (world z).
    approach_distance: the gripper starts this far back along the approach.
    lift_height: how far the gripper lifts after closing.
    min_lift: an object counts as lifted when it rose at least this much.
    other_lift: another object counts as lifted when it rose more than this.
    close_force: force per finger (newtons); close_speed: finger speed (m/s)
        while closing; move_force: force that moves the palm.
    speed: palm speed (m/s) while approaching and lifting.
    friction: finger friction coefficient.
    """

    max_opening: float = 0.085
    finger_width: float = 0.02
    finger_thickness: float = 0.01
    finger_length: float = 0.05
    grasp_depth: float = 0.025
    floor_z: float = 0.0
    floor_clearance: float = 0.002
    approach_distance: float = 0.12
    lift_height: float = 0.15
    min_lift: float = 0.10
    other_lift: float = 0.03
    close_force: float = 15.0
    close_speed: float = 0.06
    move_force: float = 80.0
    speed: float = 0.3
    friction: float = 1.2


@dataclass(frozen=True)
class GraspOutcome:
    """What happened when one grasp was executed.

    success: the owner rose at least ``min_lift``, is held between the
        fingers at the end, and no other object was lifted.
    owner_rise: how far the owner's centre rose (metres).
    held: the owner touches both fingers at the end.
    lifted_others: ids of other bodies that rose more than ``other_lift``.
    opening: finger opening at the end (metres).
    """

    success: bool
    owner_rise: float
    held: bool
    lifted_others: tuple[int, ...]
    opening: float

    @property
    def owner_lifted(self) -> bool:
        return self.held and self.owner_rise > 0


def tip_target(matrix: np.ndarray, config: GripperConfig) -> np.ndarray:
    """World point (3,) where the finger tips' centre should end: the grasp
    point moved ``grasp_depth`` along the approach, kept above the floor."""
    position, approach = matrix[:3, 3], matrix[:3, 2]
    target = position + approach * config.grasp_depth
    lowest = config.floor_z + config.floor_clearance
    if target[2] < lowest and approach[2] < -1e-6:
        target = target + approach * (lowest - target[2]) / approach[2]
    return target


class Gripper:
    """A gripper body in one pybullet client (see the module docstring)."""

    def __init__(self, client: int, body: int, constraint: int, config: GripperConfig) -> None:
        self.client, self.body, self.constraint, self.config = client, body, constraint, config

    # -- construction ---------------------------------------------------------
    @classmethod
    def create(cls, client: int, config: GripperConfig = GripperConfig()) -> "Gripper":
        """Add the gripper to the world, parked out of the way."""
        import pybullet as p

        c = config
        palm_half = [c.max_opening / 2 + c.finger_thickness, c.finger_width / 2, 0.01]
        finger_half = [c.finger_thickness / 2, c.finger_width / 2, c.finger_length / 2]
        palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=palm_half, physicsClientId=client)
        palm_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=palm_half, rgbaColor=[0.3, 0.3, 0.3, 1],
                                       physicsClientId=client)
        finger = p.createCollisionShape(p.GEOM_BOX, halfExtents=finger_half, physicsClientId=client)
        finger_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=finger_half, rgbaColor=[0.6, 0.6, 0.6, 1],
                                         physicsClientId=client)
        x = c.max_opening / 2 + c.finger_thickness / 2
        z = palm_half[2] + c.finger_length / 2
        body = p.createMultiBody(
            baseMass=0.5, baseCollisionShapeIndex=palm, baseVisualShapeIndex=palm_vis,
            basePosition=PARK_POSITION, linkMasses=[0.05, 0.05], linkCollisionShapeIndices=[finger, finger],
            linkVisualShapeIndices=[finger_vis, finger_vis], linkPositions=[[-x, 0, z], [x, 0, z]],
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=[[1, 0, 0], [-1, 0, 0]],
            physicsClientId=client)
        for link in (0, 1):
            p.changeDynamics(body, link, lateralFriction=c.friction, spinningFriction=0.01,
                             jointLowerLimit=0.0, jointUpperLimit=c.max_opening / 2, physicsClientId=client)
        constraint = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                        list(PARK_POSITION), physicsClientId=client)
        p.changeConstraint(constraint, maxForce=c.move_force, physicsClientId=client)
        return cls(client, body, constraint, config)

    @property
    def tip_offset(self) -> float:
        """Distance from the palm's centre to the finger tips along the approach."""
        return 0.01 + self.config.finger_length

    # -- motion ---------------------------------------------------------------
    def _palm_for_tips(self, tips: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        return tips - rotation[:, 2] * self.tip_offset

    def _move(self, start: np.ndarray, end: np.ndarray, orientation: list[float], hold_steps: int = 10) -> None:
        import pybullet as p

        steps = max(int(np.linalg.norm(end - start) / self.config.speed * 240), 1)
        for k in range(1, steps + hold_steps + 1):
            point = start + (end - start) * min(k / steps, 1.0)
            p.changeConstraint(self.constraint, point.tolist(), orientation, maxForce=self.config.move_force,
                               physicsClientId=self.client)
            p.stepSimulation(physicsClientId=self.client)

    def _set_fingers(self, opening: float) -> None:
        import pybullet as p

        q = max(self.config.max_opening - opening, 0.0) / 2
        for link in (0, 1):
            p.resetJointState(self.body, link, q, physicsClientId=self.client)
            p.setJointMotorControl2(self.body, link, p.POSITION_CONTROL, targetPosition=q,
                                    force=self.config.close_force, physicsClientId=self.client)

    def _close(self) -> None:
        import pybullet as p

        cfg = self.config
        for link in (0, 1):
            p.setJointMotorControl2(self.body, link, p.VELOCITY_CONTROL, targetVelocity=cfg.close_speed,
                                    force=cfg.close_force, physicsClientId=self.client)
        steps = int(cfg.max_opening / 2 / cfg.close_speed * 240) + 30
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.client)

    def opening(self) -> float:
        """Current distance between the fingers' inner faces (metres)."""
        import pybullet as p

        q = [p.getJointState(self.body, link, physicsClientId=self.client)[0] for link in (0, 1)]
        return float(self.config.max_opening - q[0] - q[1])

    def park(self) -> None:
        """Move the gripper out of the scene."""
        import pybullet as p

        p.resetBasePositionAndOrientation(self.body, PARK_POSITION, [0, 0, 0, 1], physicsClientId=self.client)
        p.changeConstraint(self.constraint, list(PARK_POSITION), [0, 0, 0, 1], maxForce=self.config.move_force,
                           physicsClientId=self.client)

    # -- one grasp ------------------------------------------------------------
    def execute(self, matrix: np.ndarray, width: float, owner: int, others: Sequence[int]) -> GraspOutcome:
        """Approach, close on and lift the object ``owner`` (a body id).

        matrix: (4, 4) gripper-to-world pose (see :class:`GraspPose`).
        width: opening (metres) while approaching, capped at ``max_opening``.
        others: ids of the other objects, watched for being lifted too.
        """
        import pybullet as p

        cfg, client = self.config, self.client
        rotation = np.asarray(matrix, dtype=np.float64)[:3, :3]
        orientation = matrix_to_quaternion(rotation)
        end = self._palm_for_tips(tip_target(np.asarray(matrix, dtype=np.float64), cfg), rotation)
        start = end - rotation[:, 2] * cfg.approach_distance
        bodies = [owner, *others]
        before = {b: p.getBasePositionAndOrientation(b, physicsClientId=client)[0][2] for b in bodies}
        p.resetBasePositionAndOrientation(self.body, start.tolist(), orientation, physicsClientId=client)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=client)
        self._set_fingers(min(width, cfg.max_opening))
        p.changeConstraint(self.constraint, start.tolist(), orientation, maxForce=cfg.move_force,
                           physicsClientId=client)
        self._move(start, end, orientation)
        self._close()
        lifted = end + np.array([0.0, 0.0, cfg.lift_height])
        self._move(end, lifted, orientation, hold_steps=90)
        after = {b: p.getBasePositionAndOrientation(b, physicsClientId=client)[0][2] for b in bodies}
        held = all(p.getContactPoints(bodyA=self.body, bodyB=owner, linkIndexA=link, physicsClientId=client)
                   for link in (0, 1))
        rise = float(after[owner] - before[owner])
        lifted_others = tuple(b for b in others if after[b] - before[b] > cfg.other_lift)
        outcome = GraspOutcome(success=bool(held and rise >= cfg.min_lift and not lifted_others),
                               owner_rise=rise, held=bool(held), lifted_others=lifted_others, opening=self.opening())
        self.park()
        return outcome


def matrix_to_quaternion(rotation: np.ndarray) -> list[float]:
    """(x, y, z, w) quaternion of a (3, 3) rotation matrix."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    return [float(v) for v in q]


def execute_grasp(client: int, scene, pose, width: float | None, owner: int,
                  config: GripperConfig = GripperConfig(), gripper: Gripper | None = None) -> GraspOutcome:
    """Execute one grasp on the object at position ``owner`` of ``scene.objects``.

    scene: a :class:`roigd.synth.scene.Scene`. pose: a GraspPose or a (4, 4)
    matrix. width: opening in metres (defaults to ``pose.width``). A gripper
    is created (and left parked in the world) when none is given.
    """
    gripper = gripper or Gripper.create(client, config)
    matrix = pose.matrix if hasattr(pose, "matrix") else np.asarray(pose)
    width = pose.width if width is None else width
    bodies = [o.body for o in scene.objects]
    return gripper.execute(matrix, width, bodies[owner], [b for i, b in enumerate(bodies) if i != owner])
