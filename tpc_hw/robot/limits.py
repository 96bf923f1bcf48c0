"""Joint limits of the iCub 7-DoF arms (position, velocity, acceleration, jerk), with sources.

Joint order (control board ``left_arm`` / ``right_arm``, joints 0..6)::

    shoulder_pitch shoulder_roll shoulder_yaw elbow wrist_prosup wrist_pitch wrist_yaw

Names carry the ``r_`` / ``l_`` prefix of the icub-models URDF. Units: rad, rad/s, rad/s^2,
rad/s^3. Both arms have the same limits in joint space (the URDF mirrors the left arm).

Where each number comes from
----------------------------
Position, ``q_min``/``q_max``
    ``robotology/icub-models:
    iCub/conf/gazebo_icub_{right,left}_arm_no_hand_for_no_hand_model.ini``, group ``[LIMITS]``
    ``jntPosMin``/``jntPosMax`` (degrees): the control-board limits of the simulated iCub v2.5
    that the ``iCubGazeboV2_5`` URDF belongs to. They lie inside the URDF
    ``<limit lower upper>`` of the same model (checked by the tests, which also re-read the
    installed ini file). Real robots differ slightly per unit and mechanical revision, e.g.
    ``robotology/robots-configuration:
    iCubGenova04/hardware/motorControl/right_arm-eb3-j0_3-mc.xml``
    (shoulder pitch -95.5..8, yaw -32..80) and ``.../right_arm-eb27-j4_7-mc.xml`` (wrist pitch
    -70..25, wrist yaw -15..35); load the robot's own file for hardware (iKin does the same at run
    time through ``iCubArm::alignJointsBounds``). See also ``shared/reference/xsens_xbus.md`` §7.4.

Velocity, ``dq_max``
    The URDF's ``velocity`` attributes are placeholders (50000 rad/s). We use 100 deg/s per joint,
    ``jntVelMax`` of the same icub-models ini ``[LIMITS]`` group. This is also the smallest of
    the published figures: ``robotology/robots-configuration:
    iCubGenova09/hardware/motorControl/right_arm-eb3-j0_1-mc.xml`` and ``right_arm-eb4-j2_3-mc.xml``
    set ``jntVelMax`` 120 deg/s for shoulder and elbow; in robotology/community#194 the iCub
    maintainers (U. Pattacini, 2017) advise not to exceed 200 deg/s peak and 50 deg/s mean. The
    v2.x boards' own ``jntVelMax`` (1000 or 4000 deg/s, e.g.
    ``iCubGenova02/hardware/motorControl/right_arm-eb3-j0_3-mc.xml``) are command clamps, not
    mechanical limits.

Acceleration ``ddq_max`` and jerk ``dddq_max``
    No iCub source publishes these (the boards run a minimum-jerk generator with no acceleration
    parameter). Engineering values, chosen conservative: the peaks of a 0.5 s minimum-jerk move
    that just reaches the velocity limit (amplitude A = v T / 1.875 = 0.47 rad; peak acceleration
    5.77 A / T^2 = 10.7 rad/s^2; peak jerk 60 A / T^3 = 223 rad/s^3), rounded down to
    10 rad/s^2 and 200 rad/s^3.

Command watchdog: ``TIMEOUTS velocity 100`` (ms) in every ``*-mc.xml`` above, i.e. 0.1 s.

Coupled limits (:data:`COUPLED_C`, :func:`coupled_margins`)
    The shoulder is tendon driven: some combinations of joints inside the box limits stretch the
    cables, push the upper arm into the torso or the forearm into the upper arm. iKin's Cartesian
    solver keeps seven linear inequalities ``lb <= C q <= ub``
    (``robotology/icub-main: src/libraries/iKin/src/iKinIpOpt.cpp``,
    ``iCubShoulderConstr::iCubShoulderConstr`` and ``::update``; restated in
    ``shared/reference/xsens_xbus.md`` §7.4): cable lengths ``1.71 (q0 - q1) >= -347 deg``,
    ``-366.57 <= 1.71 (q0 - q1 - q2) <= 112.42 deg``, ``-66.6 <= q1 + q2 <= 213.3 deg``; torso
    clearance ``q1 - m q2 >= n`` (the line through roll 28 deg at yaw -37 deg and 23 deg at
    80 deg); abduction ``q1 <= 100 deg``; forearm clearance ``|q4 -/+ 2.5 q3| <= 302.5 deg`` (lines
    through (elbow 85, prosup 90) and (105, 40) deg). The controllers do not enforce them in the
    boards; :class:`~tpc_hw.robot.ik.IkController` keeps them.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from tpc_hw.samples import JointLimits

Side = Literal["right", "left"]

ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow",
    "wrist_prosup",
    "wrist_pitch",
    "wrist_yaw",
)
"""Arm joint names without the side prefix, in control-board order."""

Q_MIN_DEG: tuple[float, ...] = (-95.0, 0.0, -37.0, 15.0, -60.0, -80.0, -20.0)
Q_MAX_DEG: tuple[float, ...] = (10.0, 160.0, 80.0, 106.0, 60.0, 25.0, 25.0)
DQ_MAX_DEG_S: tuple[float, ...] = (100.0,) * 7
DDQ_MAX_RAD_S2: float = 10.0
DDDQ_MAX_RAD_S3: float = 200.0
WATCHDOG_S: float = 0.1
"""Velocity-command timeout of the iCub boards (``TIMEOUTS velocity`` 100 ms)."""

POSITION_SOURCE = (
    "robotology/icub-models iCub/conf/gazebo_icub_{side}_arm_no_hand_for_no_hand_model.ini "
    "[LIMITS] jntPosMin/jntPosMax (deg)"
)
VELOCITY_SOURCE = (
    "robotology/icub-models iCub/conf/gazebo_icub_{side}_arm_no_hand_for_no_hand_model.ini "
    "[LIMITS] jntVelMax 100 deg/s; cf. robotology/robots-configuration "
    "iCubGenova09/hardware/motorControl/right_arm-eb3-j0_1-mc.xml jntVelMax 120 deg/s, "
    "robotology/community#194 (200 deg/s peak)"
)
ACC_JERK_SOURCE = (
    "engineering values, no iCub source: peaks of a 0.5 s minimum-jerk move at dq_max, rounded "
    "down (10 rad/s^2, 200 rad/s^3)"
)


def side_prefix(side: str) -> str:
    """``"r"`` or ``"l"``; ValueError for anything but ``"right"``/``"left"``."""
    if side == "right":
        return "r"
    if side == "left":
        return "l"
    raise ValueError(f"side must be 'right' or 'left', got {side!r}")


def arm_joint_names(side: Side) -> tuple[str, ...]:
    """URDF joint names of one arm, e.g. ``r_shoulder_pitch`` ... ``r_wrist_yaw``."""
    p = side_prefix(side)
    return tuple(f"{p}_{j}" for j in ARM_JOINTS)


def icub_arm_limits(side: Side = "right") -> JointLimits:
    """The limits of one iCub arm (rad, rad/s, rad/s^2, rad/s^3), each array (7,), with sources.

    ``sources`` holds one entry per quantity: position, velocity, acceleration and jerk.
    """
    side_prefix(side)
    return JointLimits(
        names=arm_joint_names(side),
        q_min=np.deg2rad(np.array(Q_MIN_DEG)),
        q_max=np.deg2rad(np.array(Q_MAX_DEG)),
        dq_max=np.deg2rad(np.array(DQ_MAX_DEG_S)),
        ddq_max=np.full(7, DDQ_MAX_RAD_S2),
        dddq_max=np.full(7, DDDQ_MAX_RAD_S3),
        sources=(
            "q: " + POSITION_SOURCE.format(side=side),
            "dq: " + VELOCITY_SOURCE.format(side=side),
            "ddq: " + ACC_JERK_SOURCE,
            "dddq: " + ACC_JERK_SOURCE,
        ),
    )


def _coupled_rows() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.deg2rad
    m_sh = (23.0 - 28.0) / (80.0 + 37.0)
    n_sh = d(28.0) - m_sh * d(-37.0)
    m_el = (40.0 - 90.0) / (105.0 - 85.0)
    n_el = d(90.0) - m_el * d(85.0)
    inf = np.inf
    rows = [  # coefficients on (q0..q6), lower, upper (rad)
        ([1.71, -1.71, 0, 0, 0, 0, 0], d(-347.0), inf),
        ([1.71, -1.71, -1.71, 0, 0, 0, 0], d(-366.57), d(112.42)),
        ([0, 1.0, 1.0, 0, 0, 0, 0], d(-66.6), d(213.3)),
        ([0, 1.0, -m_sh, 0, 0, 0, 0], n_sh, inf),
        ([0, 1.0, 0, 0, 0, 0, 0], -inf, d(100.0)),
        ([0, 0, 0, -m_el, 1.0, 0, 0], -inf, n_el),
        ([0, 0, 0, m_el, 1.0, 0, 0], -n_el, inf),
    ]
    C = np.array([r[0] for r in rows], dtype=float)
    return C, np.array([r[1] for r in rows]), np.array([r[2] for r in rows])


COUPLED_C, COUPLED_LB, COUPLED_UB = _coupled_rows()
"""``COUPLED_LB <= COUPLED_C @ q <= COUPLED_UB`` (rad): iKin's shoulder and elbow constraints."""
COUPLED_SOURCE = (
    "robotology/icub-main src/libraries/iKin/src/iKinIpOpt.cpp iCubShoulderConstr (shoulder "
    "cables, torso and forearm clearance, abduction <= 100 deg)"
)


def coupled_margins(q: np.ndarray) -> np.ndarray:
    """Distance (7,) of ``q`` (rad) to each coupled limit, in row units (rad); < 0 = violated."""
    c = COUPLED_C @ np.asarray(q, dtype=float)
    return np.minimum(c - COUPLED_LB, COUPLED_UB - c)


def within_coupled_limits(q: np.ndarray, tol: float = 0.0) -> bool:
    """True when ``q`` satisfies every coupled limit (to ``tol`` rad)."""
    return bool(np.all(coupled_margins(q) >= -tol))
