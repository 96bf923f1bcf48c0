"""Human arm joint angles <-> segment orientations, and the N-pose IMU calibration.

Conventions (after Xsens MVN, reference ``xsens_xbus.md`` §7.1-7.2):

Frames. ``G`` is an IMU world frame (ENU for XSens: x east, y north, z up). The body frame
``B`` of the teacher is x forward, y left, z up; ``R_GB = Rz(heading)``. Every segment frame
(trunk ``T``, upper arm ``UA``, forearm ``FA``, hand ``H``) is x forward, y along the segment
towards the proximal joint (up when the arm hangs), z to the right, **in the N-pose** (standing,
arms hanging, palms on the thighs, thumbs forward). So ``R_BT = R_B,seg(N-pose) = Rx(+90 deg)``
and every relative rotation is the identity in the N-pose: all angles are zero there.

Joint rotations are relative orientations of the distal segment in the proximal one, MVN
style (``R_AB = R_GA^T R_GB``):
``R_sh = R_T,UA`` (no trunk IMU: the trunk is the calibration frame; torso motion and common
heading drift leak into the shoulder angles), ``R_el = R_UA,FA``, ``R_wr = R_FA,H``.

:data:`ANGLE_NAMES` (rad, positive direction) and the Euler decomposition (scipy intrinsic, so
``"ZXY"`` is ``R = Rz(a) Rx(b) Ry(c)``); ``s = +1`` for the right arm, ``-1`` for the left:

====  ======================  ===========================  ============================
idx   name                    positive =                   from
====  ======================  ===========================  ============================
0     shoulder_flexion        arm forward                  ZXY(R_sh).a
1     shoulder_abduction      arm outward, away from body  -s * ZXY(R_sh).b
2     shoulder_rotation       internal rotation            s * ZXY(R_sh).c
3     elbow_flexion           forearm towards upper arm    ZXY(R_el).a
4     forearm_pronation       palm turns down/backwards    s * ZXY(R_el).c
5     wrist_flexion           palm side towards forearm    s * XZY(R_wr).a
6     wrist_deviation         radial (thumb side)          XZY(R_wr).b
====  ======================  ===========================  ============================

Shoulder and elbow use MVN's ZXY (flexion, abduction, rotation; gimbal lock at abduction
+-90 deg, outside the reaching workspace of the TPC tasks). The forearm IMU is assumed near the
wrist, so it turns with the radius and pronation is the Y angle of ``R_el`` (§7.2 step 6). The
wrist is decomposed XZY: in the N-pose (thumbs forward) flexion is about the forward axis and
deviation about the lateral axis, and XZY keeps the small deviation angle in the middle, away
from gimbal lock. The X angle of ``R_el`` (carrying angle) and the Y angle of ``R_wr`` (hand
twist) are anatomically ~0 and are dropped; :meth:`HumanArm.residuals` returns them.

Rotations use scipy's ``Rotation`` (quaternion order wxyz via ``scalar_first=True``). The
per-sample paths (:meth:`NPoseCalibration.angles`, :meth:`HumanArm.world_matrices`, the
simulated IMU) use small numpy equivalents written here (Euler ZXY/XZY extraction, Rodrigues
exp/log, Shepperd's quaternion), because a scipy ``Rotation`` object costs tens of
microseconds and the teleoperation step must fit a 1 kHz loop (``bench/sim_sensors.py``); each
is tested equal to scipy. The per-sample calls themselves run as compiled kernels
(:mod:`tpc_hw.teleop.arm_kernel`, loaded on first use) that give the very bits of these numpy
formulas, which stay as their reference and as the path where the kernels cannot run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

ANGLE_NAMES: tuple[str, ...] = (
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "forearm_pronation",
    "wrist_flexion",
    "wrist_deviation",
)
"""Order of the human arm angle vector (7,), rad."""

SEGMENTS: tuple[str, ...] = ("upper_arm", "forearm", "hand")
"""Segment order (same as :data:`tpc_hw.samples.IMU_SEGMENTS`)."""

R_BT = Rotation.from_euler("x", np.pi / 2)
"""Segment (and trunk) frame in the body frame in the N-pose: x forward, y up, z right."""

Side = Literal["right", "left"]


def rz(angle_rad: float) -> Rotation:
    """Rotation about the vertical (world or body z) by ``angle_rad``."""
    return Rotation.from_euler("z", angle_rad)


def quat_to_rot(quat_wxyz: np.ndarray) -> Rotation:
    """Rotation(s) from unit quaternion(s) wxyz (..., 4)."""
    return Rotation.from_quat(np.asarray(quat_wxyz, dtype=float), scalar_first=True)


def rot_to_quat(rot: Rotation) -> np.ndarray:
    """Quaternion(s) wxyz with non-negative w."""
    q = rot.as_quat(scalar_first=True, canonical=True)
    return np.asarray(q, dtype=float)


def yaw_of(rot: Rotation, axis: Sequence[float] = (1.0, 0.0, 0.0)) -> float:
    """Heading (rad, about world z) of the body vector ``axis`` projected on the horizontal."""
    v = rot.apply(np.asarray(axis, dtype=float))
    if np.hypot(v[0], v[1]) < 1e-6:
        raise ValueError("heading undefined: the axis is vertical")
    return float(np.arctan2(v[1], v[0]))


@dataclass(frozen=True)
class HumanArm:
    """Forward and inverse map between the 7 angles and the three segment orientations.

    ``side``: "right" or "left" (the signs of the table above). Orientations are in the trunk
    frame ``T`` (x forward, y up, z right); :meth:`world_orientations` puts them in an IMU
    world frame for a given body heading.
    """

    side: Side = "right"

    @property
    def s(self) -> float:
        if self.side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {self.side!r}")
        return 1.0 if self.side == "right" else -1.0

    # -- forward -------------------------------------------------------------------------------
    def relative_rotations(self, angles: np.ndarray) -> tuple[Rotation, Rotation, Rotation]:
        """``(R_sh, R_el, R_wr)`` from the angles (7,) rad."""
        a = _check_angles(angles)
        s = self.s
        r_sh = Rotation.from_euler("ZXY", [a[0], -s * a[1], s * a[2]])
        r_el = Rotation.from_euler("ZXY", [a[3], 0.0, s * a[4]])
        r_wr = Rotation.from_euler("XZY", [s * a[5], a[6], 0.0])
        return r_sh, r_el, r_wr

    def segment_orientations(self, angles: np.ndarray) -> Rotation:
        """Orientations of (upper arm, forearm, hand) in the trunk frame, a stack of 3."""
        r_sh, r_el, r_wr = self.relative_rotations(angles)
        r_ua = r_sh
        r_fa = r_ua * r_el
        r_h = r_fa * r_wr
        return Rotation.concatenate([r_ua, r_fa, r_h])

    def world_orientations(self, angles: np.ndarray, heading_rad: float = 0.0) -> Rotation:
        """``R_G,seg`` (3 stacked) for a teacher whose forward direction has yaw ``heading_rad``."""
        return rz(heading_rad) * R_BT * self.segment_orientations(angles)

    def world_matrices(self, angles: np.ndarray, heading_rad: float = 0.0) -> np.ndarray:
        """:meth:`world_orientations` as rotation matrices (3, 3, 3), plain numpy (fast path
        for simulators: scipy ``Rotation`` objects cost tens of microseconds each)."""
        a = _check_angles(angles)
        s = self.s
        r_sh = rot_z(a[0]) @ rot_x(-s * a[1]) @ rot_y(s * a[2])
        r_el = rot_z(a[3]) @ rot_y(s * a[4])
        r_wr = rot_x(s * a[5]) @ rot_z(a[6])
        r_gt = rot_z(heading_rad) @ rot_x(np.pi / 2)
        ua = r_gt @ r_sh
        fa = ua @ r_el
        return np.stack([ua, fa, fa @ r_wr])

    # -- inverse -------------------------------------------------------------------------------
    def angles_from_relative(self, r_sh: Rotation, r_el: Rotation, r_wr: Rotation) -> np.ndarray:
        """The angles (7,) rad from the three relative rotations (the residuals are dropped)."""
        s = self.s
        sh = r_sh.as_euler("ZXY")
        el = r_el.as_euler("ZXY")
        wr = r_wr.as_euler("XZY")
        return np.array([sh[0], -s * sh[1], s * sh[2], el[0], s * el[2], s * wr[0], wr[1]])

    def angles_from_segments(self, segments: Rotation) -> np.ndarray:
        """The angles (7,) rad from (upper arm, forearm, hand) orientations in the trunk frame."""
        r_ua, r_fa, r_h = segments[0], segments[1], segments[2]
        return self.angles_from_relative(r_ua, r_ua.inv() * r_fa, r_fa.inv() * r_h)

    def angles_from_matrices(self, segments: np.ndarray) -> np.ndarray:
        """:meth:`angles_from_segments` for matrices (3, 3, 3) (numpy fast path)."""
        ua, fa, h = segments[0], segments[1], segments[2]
        s = self.s
        sh = euler_zxy(ua)
        el = euler_zxy(ua.T @ fa)
        wr = euler_xzy(fa.T @ h)
        return np.array([sh[0], -s * sh[1], s * sh[2], el[0], s * el[2], s * wr[0], wr[1]])

    def residuals(self, segments: Rotation) -> np.ndarray:
        """(elbow X angle, wrist Y angle), rad: the rotations the 7 angles cannot express."""
        r_ua, r_fa, r_h = segments[0], segments[1], segments[2]
        return np.array(
            [(r_ua.inv() * r_fa).as_euler("ZXY")[1], (r_fa.inv() * r_h).as_euler("XZY")[2]]
        )


def euler_zxy(m: np.ndarray) -> np.ndarray:
    """Intrinsic ZXY angles (a, b, c) of ``m = Rz(a) Rx(b) Ry(c)``, b in [-pi/2, pi/2]
    (reference §7.2 step 5; equal to scipy ``as_euler("ZXY")``, tested)."""
    return np.array([np.arctan2(-m[0, 1], m[1, 1]), np.arcsin(np.clip(m[2, 1], -1.0, 1.0)),
                     np.arctan2(-m[2, 0], m[2, 2])])


def euler_xzy(m: np.ndarray) -> np.ndarray:
    """Intrinsic XZY angles (a, b, c) of ``m = Rx(a) Rz(b) Ry(c)``, b in [-pi/2, pi/2]."""
    return np.array([np.arctan2(m[2, 1], m[1, 1]), np.arcsin(np.clip(-m[0, 1], -1.0, 1.0)),
                     np.arctan2(m[0, 2], m[0, 0])])


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def quat_to_matrices(quats_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions wxyz (..., 4), normalised first."""
    q = np.asarray(quats_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions wxyz (n, 4), w >= 0, of rotation matrices (n, 3, 3) (Shepperd's method).

    Scalar Python floats per matrix (the same IEEE operations as numpy scalars, without their
    overhead); the norm is numpy's (``q.dot(q)``), as in ``np.linalg.norm``."""
    m = np.asarray(m, dtype=float)
    out = np.empty((m.shape[0], 4))
    if not np.all(np.isfinite(m)):
        return _matrix_to_quat_numpy(m)
    for i, r in enumerate(m.tolist()):
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
        tr = r00 + r11 + r22
        cand = (tr, r00, r11, r22)
        k = cand.index(max(cand))  # first maximum, as np.argmax
        if k == 0:
            w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
            q = [w, (r21 - r12) / (4 * w), (r02 - r20) / (4 * w), (r10 - r01) / (4 * w)]
        else:
            a = k - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            v = 0.5 * math.sqrt(max(1.0 + r[a][a] - r[b][b] - r[c][c], 0.0))
            q = [0.0, 0.0, 0.0, 0.0]
            q[0] = (r[c][b] - r[b][c]) / (4 * v)
            q[1 + a] = v
            q[1 + b] = (r[b][a] + r[a][b]) / (4 * v)
            q[1 + c] = (r[c][a] + r[a][c]) / (4 * v)
        qa = np.array(q)
        out[i] = qa / math.sqrt(qa.dot(qa)) * (1.0 if q[0] >= 0 else -1.0)
    return out


def _matrix_to_quat_numpy(m: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_quat` on numpy scalars (non-finite input: NaN propagates as numpy's)."""
    out = np.empty((m.shape[0], 4))
    for i, r in enumerate(m):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if k == 0:
            w = 0.5 * np.sqrt(max(1.0 + tr, 0.0))
            q = [w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                 (r[1, 0] - r[0, 1]) / (4 * w)]
        else:
            a = k - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            v = 0.5 * np.sqrt(max(1.0 + r[a, a] - r[b, b] - r[c, c], 0.0))
            q = [0.0, 0.0, 0.0, 0.0]
            q[0] = (r[c, b] - r[b, c]) / (4 * v)
            q[1 + a] = v
            q[1 + b] = (r[b, a] + r[a, b]) / (4 * v)
            q[1 + c] = (r[c, a] + r[a, c]) / (4 * v)
        q = np.asarray(q)
        out[i] = q / np.linalg.norm(q) * (1.0 if q[0] >= 0 else -1.0)
    return out


def exp_rotvec(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of rotation vectors (n, 3) rad (Rodrigues)."""
    theta = np.sqrt(np.add.reduce(v * v, axis=1))  # np.linalg.norm(v, axis=1), same bits
    k = np.zeros((v.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k -= np.swapaxes(k, 1, 2)
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(t) / t)[:, None, None]
    b = np.where(small, 0.5, (1 - np.cos(t)) / t**2)[:, None, None]
    return _EYE3 + a * k + b * (k @ k)


def log_rotvec(m: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) rad of rotation matrices (n, 3, 3) with angles below pi."""
    # np.minimum(np.maximum(.)) is np.clip without its wrapper's cost (same values, NaN kept)
    cos = np.minimum(np.maximum((np.trace(m, axis1=1, axis2=2) - 1) / 2, -1.0), 1.0)
    theta = np.arccos(cos)
    axis = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1)
    small = theta < 1e-6
    scale = np.where(small, 0.5, theta / (2 * np.sin(np.where(small, 1.0, theta))))
    return axis * scale[:, None]


def rot_x(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_angles(angles: np.ndarray) -> np.ndarray:
    a = np.asarray(angles, dtype=float)
    if a.shape != (7,):
        raise ValueError(f"human arm angles must have shape (7,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("human arm angles must be finite")
    return a


@dataclass(frozen=True)
class NPoseCalibration:
    """Sensor-to-segment and heading alignment from one reading in the N-pose (§7.2 steps 1-3).

    ``heading_rad``: yaw of the body frame B in the IMU world. ``sensor_to_segment``: per sensor
    the fixed ``R_S,seg`` (3 stacked). ``world_yaw``: per sensor a yaw correction (rad) applied
    on the left of its reading (HDE's ``calibrationWorldToMeasurementWorld``), zero after
    :meth:`from_npose` and updated by :meth:`realign_heading`.
    """

    arm: HumanArm
    heading_rad: float
    sensor_to_segment: Rotation
    world_yaw: np.ndarray

    @classmethod
    def from_npose(
        cls,
        quats_wxyz: np.ndarray,
        *,
        side: Side = "right",
        heading_rad: float | None = None,
        heading_axis: Sequence[float] = (1.0, 0.0, 0.0),
        heading_sensor: int = 0,
    ) -> NPoseCalibration:
        """Calibrate from sensor orientations (3, 4) wxyz taken while the teacher holds the N-pose.

        The body heading is ``heading_rad`` if given, else the horizontal direction of the
        sensor axis ``heading_axis`` (sensor frame) of sensor ``heading_sensor`` (the upper-arm
        IMU by default: mount it with that axis pointing roughly forward). A one-pose
        calibration cannot see a mounting error about the vertical: such an error becomes a
        heading error that mixes flexion and abduction.
        """
        r_gs = _sensor_rotations(quats_wxyz)
        if heading_rad is None:
            heading_rad = yaw_of(r_gs[heading_sensor], heading_axis)
        r_g_seg = rz(heading_rad) * R_BT
        r_s_seg = Rotation.concatenate([r_gs[i].inv() * r_g_seg for i in range(3)])
        return cls(HumanArm(side), float(heading_rad), r_s_seg, np.zeros(3))

    # -- runtime -------------------------------------------------------------------------------
    def segment_world(self, quats_wxyz: np.ndarray) -> Rotation:
        """``R_G,seg(t) = Rz(world_yaw) R_GS(t) R_S,seg`` (3 stacked)."""
        r_gs = _sensor_rotations(quats_wxyz)
        return Rotation.concatenate(
            [rz(self.world_yaw[i]) * r_gs[i] * self.sensor_to_segment[i] for i in range(3)]
        )

    def segments_in_trunk(self, quats_wxyz: np.ndarray) -> Rotation:
        """Segment orientations in the trunk frame (the body frame of the calibration)."""
        r_gt = rz(self.heading_rad) * R_BT
        return r_gt.inv() * self.segment_world(quats_wxyz)

    def angles(self, quats_wxyz: np.ndarray) -> np.ndarray:
        """Human arm angles (7,) rad (order :data:`ANGLE_NAMES`) from a reading (3, 4) wxyz.

        A compiled kernel (:func:`tpc_hw.teleop.arm_kernel.calib_angles`, the very bits of
        the numpy formulas :meth:`_angles_numpy`, which equal the scipy ``Rotation`` path of
        :meth:`segments_in_trunk`; tested), a few microseconds per reading."""
        left, right, s = self._fast()
        k = arm_kernel()
        q = np.array(quats_wxyz, dtype=float)  # a private, writable, contiguous copy
        if k is None or q.shape != (3, 4):
            return self._angles_numpy(q)
        out = np.empty(7)
        if k.calib_angles(q, left, right, s, out, k.FUSED) != k.OK:
            _check_quats(q)  # raises the ValueError naming the problem
        return out

    def _angles_numpy(self, quats_wxyz: np.ndarray) -> np.ndarray:
        """:meth:`angles` in numpy (the kernel's reference; used where it cannot run)."""
        _check_quats(quats_wxyz)
        r_gs = quat_to_matrices(quats_wxyz)
        left, right, _ = self._fast()
        return self.arm.angles_from_matrices(left @ r_gs @ right)

    def _fast(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R_TG Rz(world_yaw), R_S,seg, s)`` (3, 3, 3; 3, 3, 3; +-1), computed once."""
        cache = self.__dict__.get("_fast_cache")
        if cache is None:
            r_tg = (rz(self.heading_rad) * R_BT).inv().as_matrix()
            yaw = np.stack([rot_z(y) for y in self.world_yaw])
            cache = (np.ascontiguousarray(r_tg @ yaw),
                     np.ascontiguousarray(self.sensor_to_segment.as_matrix()), self.arm.s)
            object.__setattr__(self, "_fast_cache", cache)
        return cache

    def realign_heading(
        self, quats_wxyz: np.ndarray, known_angles: np.ndarray | None = None
    ) -> NPoseCalibration:
        """Re-estimate each sensor's world yaw while the arm is in a known pose (default N-pose).

        Removes accumulated heading drift of each IMU (HDE ``calibrateAllWorldYaw``); the
        sensor-to-segment rotations are kept. Returns a new calibration.
        """
        target = self.arm.world_orientations(
            np.zeros(7) if known_angles is None else known_angles, self.heading_rad
        )
        r_gs = _sensor_rotations(quats_wxyz)
        yaw = np.empty(3)
        for i in range(3):
            measured = r_gs[i] * self.sensor_to_segment[i]
            # the yaw that best rotates measured onto target: average heading of x and z axes
            err = target[i] * measured.inv()
            yaw[i] = _yaw_part(err)
        return NPoseCalibration(self.arm, self.heading_rad, self.sensor_to_segment, yaw)


_ARM_KERNEL: Any = False


def arm_kernel() -> Any:
    """The module :mod:`tpc_hw.teleop.arm_kernel` (imported on first use: numba is loaded
    only by the per-sample paths), or None where its 3x3 products cannot reproduce numpy's
    bits (then the numpy paths run)."""
    global _ARM_KERNEL
    if _ARM_KERNEL is False:
        from tpc_hw.teleop import arm_kernel as k

        _ARM_KERNEL = k if k.MATMUL_ORDER is not None else None
    return _ARM_KERNEL


def _yaw_part(rot: Rotation) -> float:
    """The rotation about world z closest to ``rot`` (rad)."""
    m = rot.as_matrix()
    # maximise trace(Rz(psi)^T m): psi = atan2(m10 - m01, m00 + m11)
    return float(np.arctan2(m[1, 0] - m[0, 1], m[0, 0] + m[1, 1]))


def _sensor_rotations(quats_wxyz: np.ndarray) -> Rotation:
    return quat_to_rot(_check_quats(quats_wxyz))


def _check_quats(quats_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(quats_wxyz, dtype=float)
    if q.shape != (3, 4):
        raise ValueError(f"expected 3 quaternions wxyz, shape (3, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("IMU quaternions contain NaN (no sample yet?)")
    norms = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norms - 1.0) > 0.05):
        raise ValueError(f"IMU quaternions are not unit quaternions (norms {norms})")
    return q
