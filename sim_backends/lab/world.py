"""Objects on the table in front of the iCub and the grasp-success region of each.

Frames: every pose is ``[x, y, z, qw, qx, qy, qz]`` of the hand frame in the robot root frame
(``root_link``: x backward, y to the robot's right, z up; m, unit quaternion wxyz).

Each object is placed where a chosen arm posture puts the hand (so every goal is reachable by
construction), and carries a grasp-success region shaped as 002 Ch. 3 describes:

- ball: tight position, loose orientation (the hand may approach a ball from many directions);
- cylinder (lying on the table, its axis along the robot's x): free along its axis, tight
  across it, palm aligned with the axis;
- tray (right and left hand): free along its edge, tight across it, palm orientation fairly tight.

A pose succeeds when its position error, resolved in the object's frame, is inside the
per-axis tolerances and its orientation error is below the object's angle tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.robot.models import arm_model_for
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions (wxyz), sign-insensitive."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    d = min(1.0, abs(float(np.dot(a, b))))
    return 2.0 * float(np.arccos(d))


@dataclass(frozen=True)
class GraspRegion:
    """Per-axis position tolerances (m) in the object frame and an orientation tolerance (rad)."""

    tol_xyz: tuple[float, float, float]
    tol_angle_rad: float
    axes: np.ndarray = field(default_factory=lambda: np.eye(3))
    """Rows: the object's axes in the root frame (the free axis of a cylinder or tray is row 0)."""

    def contains(self, goal: np.ndarray, pose: np.ndarray) -> bool:
        err = self.axes @ (np.asarray(pose[:3]) - goal[:3])
        if np.any(np.abs(err) > np.asarray(self.tol_xyz)):
            return False
        return quat_angle(goal[3:], np.asarray(pose[3:])) <= self.tol_angle_rad


@dataclass(frozen=True)
class Task:
    """One positioning behaviour: which arm, where the grasp pose is, what counts as success."""

    name: str
    side: str
    grasp_q: tuple[float, ...]
    region: GraspRegion
    free_axis_span_m: float = 0.0
    """How far along the region's free axis (row 0) the teacher varies its aim (m, +-)."""

    @property
    def goal(self) -> np.ndarray:
        return _fk(self.side, self.grasp_q)

    def success(self, pose: np.ndarray) -> bool:
        return self.region.contains(self.goal, pose)

    def success_rate(self, poses: np.ndarray) -> float:
        return float(np.mean([self.success(p) for p in poses]))

    def aim(self, rng: np.random.Generator) -> np.ndarray:
        """Where a teacher aims for this grasp: the goal, moved along the free axis if any."""
        goal = self.goal.copy()
        if self.free_axis_span_m > 0:
            goal[:3] += self.region.axes[0] * rng.uniform(-1, 1) * self.free_axis_span_m
        return goal


@cache
def _arm_model(side: str) -> ArmModel:
    """The model of the lab's (simulated, default-rig) arm on ``side``: the device's own."""
    return arm_model_for(SimArm(SimArmConfig(side=side)))  # type: ignore[arg-type]


@cache
def _fk(side: str, q: tuple[float, ...]) -> np.ndarray:
    return _arm_model(side).fk(np.asarray(q))


def _axes(free: np.ndarray) -> np.ndarray:
    """An orthonormal frame whose first row is ``free``."""
    a = free / np.linalg.norm(free)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(a, helper)
    b /= np.linalg.norm(b)
    return np.vstack([a, b, np.cross(a, b)])


DEG = np.pi / 180.0

# Arm postures (rad, joint order of ArmModel.joint_names) that put the hand on each grasp pose.
Q_BALL = (-0.75, 0.45, 0.15, 1.05, -0.35, -0.10, 0.05)
Q_CYLINDER = (-0.70, 0.50, 0.25, 1.00, 0.55, -0.25, 0.10)
Q_TRAY = (-0.45, 0.80, 0.40, 0.85, 0.35, -0.40, 0.00)

TASKS: dict[str, Task] = {
    "ball": Task("ball", "right", Q_BALL, GraspRegion((0.02, 0.02, 0.02), 35 * DEG)),
    "cylinder": Task(
        "cylinder",
        "right",
        Q_CYLINDER,
        GraspRegion((0.05, 0.015, 0.015), 20 * DEG, _axes(np.array([1.0, 0.0, 0.0]))),
        free_axis_span_m=0.03,
    ),
    "tray_right": Task(
        "tray_right",
        "right",
        Q_TRAY,
        GraspRegion((0.06, 0.015, 0.02), 25 * DEG, _axes(np.array([1.0, 0.0, 0.0]))),
        free_axis_span_m=0.04,
    ),
    "tray_left": Task(
        "tray_left",
        "left",
        Q_TRAY,  # the iCub arms share joint signs: the same posture mirrors the hand
        GraspRegion((0.06, 0.015, 0.02), 25 * DEG, _axes(np.array([1.0, 0.0, 0.0]))),
        free_axis_span_m=0.04,
    ),
}


# -- bimanual (002 Sec 3.5): the right hand holds a basket, the left hand an object --------------
Q_BASKET_RIGHT = (-0.70, 0.25, 0.45, 1.35, 0.00, 0.20, 0.00)
Q_DROP_BALL_LEFT = (-1.14, 0.42, 0.87, 1.47, -0.23, -0.35, 0.38)
Q_DROP_CYLINDER_LEFT = (-1.28, 0.42, 0.90, 1.42, 0.05, -0.35, 0.40)
"""The cylinder is held higher (its long body needs clearance) and turned (it must enter the
basket upright)."""


@dataclass(frozen=True)
class RelativeTask:
    """A left-hand goal expressed in the right hand's frame (the basket), with its region."""

    name: str
    left_q: tuple[float, ...]
    region: GraspRegion

    @property
    def goal(self) -> np.ndarray:
        """The goal pose (7,) of the left hand in the right-hand frame."""
        from tpc_hw.policy.frames import pose_in_frame

        return pose_in_frame(_fk("left", self.left_q), _fk("right", Q_BASKET_RIGHT))

    def success(self, pose_rel: np.ndarray) -> bool:
        return self.region.contains(self.goal, pose_rel)

    def root_task(self) -> Task:
        """The left-arm positioning task in the root frame when the basket is at its goal."""
        return Task(f"{self.name}_root", "left", self.left_q, self.region)


BASKET = Task("basket_right", "right", Q_BASKET_RIGHT, GraspRegion((0.03, 0.03, 0.03), 25 * DEG))
DROP_BALL = RelativeTask(
    "drop_ball", Q_DROP_BALL_LEFT, GraspRegion((0.025, 0.025, 0.025), 40 * DEG)
)
DROP_CYLINDER = RelativeTask(
    "drop_cylinder", Q_DROP_CYLINDER_LEFT, GraspRegion((0.02, 0.02, 0.02), 15 * DEG)
)
