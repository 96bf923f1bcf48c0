"""Simulated IMUs on the teacher's arm (backend ``sim.imu``): upper arm, forearm, hand.

The teacher's arm follows human arm angles (7,) rad (order and signs of
:data:`tpc_hw.teleop.human_arm.ANGLE_NAMES`), set with :meth:`SimImu.set_angles` or
:meth:`SimImu.set_trajectory` (``fn(t_s) -> angles``, ``t_s`` in seconds since the call, on the
device clock). :class:`~tpc_hw.teleop.human_arm.HumanArm` turns them into segment orientations;
each IMU is strapped to its segment with a fixed mounting rotation ``R_seg,S`` (a small random
misalignment of std ``mount_tilt_rad`` plus a chosen turn about the segment's long axis).

Each sample, per sensor ``i`` (order :data:`tpc_hw.samples.IMU_SEGMENTS`):

* ``quat`` (wxyz, IMU world frame, ENU-like: z up) ``= Rz(drift_i(t)) R_GS,true(t) Exp(n)``:
  the heading of each sensor's world frame starts at ``world_yaw_offset_rad`` (0: aligned by
  a heading reset) and drifts (a constant rate drawn with std ``heading_drift_rad_s`` plus a
  random walk), ``n`` is white orientation noise;
* ``acc`` (m/s^2, sensor frame) = specific force ``R_GS^T (a_G + g e_z)`` of the sensor point
  (second difference of its position along the trajectory; g included, so 9.81 up at rest);
* ``gyro`` (rad/s, sensor frame) = body angular rate of the true orientation (central
  difference), plus a per-sensor bias and white noise;
* ``counter``: the XSens PacketCounter (uint16, wraps), equal for the three sensors.

Random walks advance on a fixed grid of sample periods, so a run depends on the seed and the
clock only, not on when it is read. Fault knobs: :class:`~tpc_hw.sim_backends.base.FaultConfig`.
Each sample runs in one compiled kernel (``imu_kernel``) that gives the very bits of the numpy
code (:meth:`SimImu._capture_numpy`, the reference; ``SimImu.use_kernel = False`` runs it).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.config import ranged
from tpc_hw.errors import DeviceFaultError
from tpc_hw.samples import IMU_SEGMENTS, ImuFrame, Stamp, nan_array
from tpc_hw.teleop.human_arm import (
    HumanArm,
    arm_kernel,
    exp_rotvec,
    log_rotvec,
    matrix_to_quat,
)

from .base import FaultConfig, SimDevice

GRAVITY_M_S2 = 9.81
_H_S = 2e-3
"""Half-step (s) of the central differences giving gyro and linear acceleration."""
_SENSOR_AT = (0.5, 0.8, 0.5)
"""Sensor position along each segment, fraction of its length from the proximal joint."""


@dataclass(frozen=True)
class SimImuConfig:
    rate_hz: float = ranged(100.0, 1.0, 2000.0, "sample rate (Hz)")
    side: Literal["right", "left"] = field(
        default="right", metadata={"choices": ("right", "left"), "doc": "teacher's arm"}
    )
    heading_rad: float = ranged(0.0, -np.pi, np.pi, "teacher's forward direction (IMU world yaw)")
    orientation_noise_rad: float = ranged(0.002, 0.0, 0.5, "white orientation noise std (rad)")
    heading_drift_rad_s: float = ranged(2e-4, 0.0, 0.1, "std of each sensor's heading drift rate")
    heading_walk_rad_sqrt_s: float = ranged(5e-5, 0.0, 0.1, "heading random walk (rad/sqrt(s))")
    world_yaw_offset_rad: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0),
        metadata={"range": (-np.pi, np.pi), "doc": "each sensor's world heading at open "
                  "(non-zero: the worlds were not aligned by a heading reset)"},
    )
    mount_tilt_rad: float = ranged(0.02, 0.0, 1.0, "std of the random mounting misalignment (rad)")
    mount_about_long_axis_rad: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0),
        metadata={"range": (-np.pi, np.pi), "doc": "sensor turned about the segment's long axis"},
    )
    acc_noise_m_s2: float = ranged(0.02, 0.0, 10.0, "accelerometer white noise std")
    gyro_noise_rad_s: float = ranged(0.005, 0.0, 1.0, "gyroscope white noise std")
    gyro_bias_rad_s: float = ranged(0.002, 0.0, 1.0, "std of the per-sensor gyro bias")
    segment_lengths_m: tuple[float, float, float] = field(
        default=(0.30, 0.27, 0.09),
        metadata={"range": (0.01, 1.0), "doc": "upper arm, forearm, hand lengths (m)"},
    )
    faults: FaultConfig = FaultConfig()


_AXES = (2, 0, 1, 2, 1, 0, 2)
"""Rotation axis (x 0, y 1, z 2) of each human arm angle in ``HumanArm.world_matrices``."""
_PLANES = ((1, 2), (2, 0), (0, 1))


def _elementary_layout() -> tuple[np.ndarray, ...]:
    """Flat indices into (7, 3, 3) of the ones, cosines, sines and minus sines of the seven
    elementary rotations, and which angle each cosine/sine entry takes."""
    one, cos_at, cos_k, sin_at, sin_k, msin_at, msin_k = ([] for _ in range(7))
    for k, axis in enumerate(_AXES):
        i, j = _PLANES[axis]
        one.append(9 * k + 4 * axis)
        cos_at += [9 * k + 4 * i, 9 * k + 4 * j]
        cos_k += [k, k]
        msin_at.append(9 * k + 3 * i + j)
        msin_k.append(k)
        sin_at.append(9 * k + 3 * j + i)
        sin_k.append(k)
    return tuple(np.array(x) for x in (one, cos_at, cos_k, sin_at, sin_k, msin_at, msin_k))


_ONE_AT, _COS_AT, _COS_K, _SIN_AT, _SIN_K, _MSIN_AT, _MSIN_K = _elementary_layout()
_ONES_ROW = np.zeros(63)
_ONES_ROW[_ONE_AT] = 1.0
_TRIG_AT = np.concatenate([_COS_AT, _SIN_AT, _MSIN_AT])
"""Where the cosines, sines and minus sines go; ``_TRIG_K`` picks them from (cos, sin, -sin)."""
_TRIG_K = np.concatenate([_COS_K, 7 + _SIN_K, 14 + _MSIN_K])
_R_GT: dict[float, np.ndarray] = {}
"""``R_G,T`` per heading (rad), computed once (read only)."""


def _r_gt(heading_rad: float) -> np.ndarray:
    r = _R_GT.get(heading_rad)
    if r is None:
        ch, sh = np.cos(heading_rad), np.sin(heading_rad)
        r = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
            [[1.0, 0.0, 0.0], [0.0, np.cos(np.pi / 2), -np.sin(np.pi / 2)],
             [0.0, np.sin(np.pi / 2), np.cos(np.pi / 2)]]
        )
        r.flags.writeable = False
        if len(_R_GT) < 64:  # a handful of headings per run
            _R_GT[heading_rad] = r
    return r


def _world_matrices_2(s: float, a: np.ndarray, heading_rad: float) -> np.ndarray:
    """``HumanArm.world_matrices`` for a stack of angle sets ``a`` (m, 7) at once: (m, 3, 3, 3).
    Used for the central differences of gyro and acceleration (three arm poses per sample;
    one stacked evaluation costs about what one single evaluation does). The elementary
    rotations are scattered into place from flat index tables and ``R_G,T`` is cached per
    heading: the same floating-point operations as the plain formulas, fewer Python steps."""
    signed = a * np.array([1.0, -s, s, 1.0, s, s, 1.0])
    c, sn = np.cos(signed), np.sin(signed)
    m = a.shape[0]
    flat = np.empty((m, 63))
    flat[:] = _ONES_ROW
    flat[:, _TRIG_AT] = np.concatenate([c, sn, -sn], axis=1)[:, _TRIG_K]
    r = flat.reshape(m, 7, 3, 3)
    ua = _r_gt(heading_rad) @ (r[:, 0] @ r[:, 1] @ r[:, 2])
    fa = ua @ (r[:, 3] @ r[:, 4])
    return np.stack([ua, fa, fa @ (r[:, 5] @ r[:, 6])], axis=1)


_IMU_KERNEL: Any = False


def _imu_kernel() -> Any:
    """The module ``imu_kernel`` (imported and checked on first use: a cached kernel that runs
    stale callees is recompiled), or None where the teleoperation kernels cannot reproduce
    numpy's bits (:func:`tpc_hw.teleop.human_arm.arm_kernel`)."""
    global _IMU_KERNEL
    if _IMU_KERNEL is False:
        _IMU_KERNEL = None
        if arm_kernel() is not None:
            from . import imu_kernel

            imu_kernel.warm()
            _IMU_KERNEL = imu_kernel
    return _IMU_KERNEL


def _check_trajectory_output(value: object) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (7,) or not all(map(math.isfinite, a.tolist())):  # a few us less than numpy
        raise ValueError(f"trajectory returned {value!r}; expected 7 finite angles (rad)")
    return a


class SimImu(SimDevice[ImuFrame]):
    """Three IMUs (upper arm, forearm, hand) driven by a human arm joint trajectory."""

    protocol = "imu"
    config_class = SimImuConfig
    use_kernel: ClassVar[bool] = True
    """Take each sample in one compiled kernel (``imu_kernel``, the very bits of
    :meth:`_capture_numpy`); False: the numpy code (the reference)."""

    def __init__(self, config: SimImuConfig | None = None, **kw: object) -> None:
        super().__init__(config, **kw)  # type: ignore[arg-type]
        c: SimImuConfig = self.config
        self.arm = HumanArm(c.side)
        init = np.random.default_rng([self.seed, 0x1A0])
        tilts = init.normal(0.0, c.mount_tilt_rad, (3, 3))
        self.mounting = Rotation.concatenate(
            [
                Rotation.from_euler("y", c.mount_about_long_axis_rad[i])
                * Rotation.from_rotvec(tilts[i])
                for i in range(3)
            ]
        )
        """``R_seg,S`` per sensor (ground truth, for tests)."""
        self._mount = np.ascontiguousarray(self.mounting.as_matrix())
        self.drift_rate_rad_s = init.normal(0.0, c.heading_drift_rad_s, 3)
        self.gyro_bias_rad_s = init.normal(0.0, c.gyro_bias_rad_s, (3, 3))
        self._angles = np.zeros(7)
        self._traj: Callable[[float], np.ndarray] | None = None
        self._traj_t0_ns = 0
        self._walk = np.zeros(3)
        self._walk_ns = 0
        self._walk_rng = np.random.default_rng([self.seed, 0x3A1C])
        self._truth: deque[tuple[int, np.ndarray]] = deque(maxlen=4096)
        # per-sample constants, hoisted
        self._s = self.arm.s
        self._h_ns = round(_H_S * 1e9)
        self._minus_lengths = -np.asarray(c.segment_lengths_m, dtype=float)[:, None]
        self._sensor_at = np.asarray(_SENSOR_AT)[:, None]
        self._gravity = np.array([0.0, 0.0, GRAVITY_M_S2])
        self._yaw_offset = np.asarray(c.world_yaw_offset_rad, dtype=float)
        # the kernel's arguments (private, writable, contiguous float64: one compiled variant)
        self._k_r_gt = np.array(_r_gt(c.heading_rad))
        self._k_minus_len = np.array(self._minus_lengths[:, 0])
        self._k_sensor_at = np.array(self._sensor_at[:, 0])
        self._k_two_h_s = 2 * self._h_ns * 1e-9  # as _motion's divisors
        self._k_h_s2 = (self._h_ns * 1e-9) ** 2
        self._k_noise = np.array(
            [c.orientation_noise_rad, c.acc_noise_m_s2, c.gyro_noise_rad_s], dtype=float)

    # -- scripting -----------------------------------------------------------------------------
    def set_angles(self, angles: np.ndarray) -> None:
        """Hold the arm still at the human arm angles (7,) rad."""
        a = np.asarray(angles, dtype=float)
        self.arm.relative_rotations(a)  # validates shape and finiteness
        with self._lock:
            self._sync_if_open()
            self._traj = None
            self._angles = a.copy()

    def set_trajectory(self, fn: Callable[[float], np.ndarray]) -> None:
        """Follow ``fn(t_s) -> angles (7,) rad``, ``t_s`` seconds since this call."""
        if not callable(fn):
            raise TypeError("set_trajectory needs a callable t_s -> angles (7,)")
        _check_trajectory_output(fn(0.0))
        with self._lock:
            self._sync_if_open()
            self._traj = fn
            self._traj_t0_ns = self.clock.now_ns()

    def _sync_if_open(self) -> None:
        # samples due so far are taken with the old motion
        if self.state.value in ("inactive", "active"):
            self.sync()

    def angles_at(self, t_ns: int) -> np.ndarray:
        """The commanded human arm angles (rad) at device-clock time ``t_ns``."""
        return self._angles_at(t_ns)

    @property
    def true_angles(self) -> np.ndarray:
        """Human arm angles (rad) at the newest sample ``read()`` returns (ground truth)."""
        if self._latest is None:
            return nan_array(7)
        seq = self._latest.stamp.seq
        for s, a in reversed(self._truth):
            if s == seq:
                return a.copy()
        return nan_array(7)

    def heading_drift(self) -> np.ndarray:
        """Current heading error (rad) of each sensor's world frame (ground truth)."""
        t = (self._sim_ns - self._t_open_ns) * 1e-9
        return self._yaw_offset + self.drift_rate_rad_s * t + self._walk

    # -- SimDevice -----------------------------------------------------------------------------
    def _on_sim_open(self, t_ns: int) -> None:
        self._walk = np.zeros(3)
        self._walk_ns = t_ns
        self._walk_rng = np.random.default_rng([self.seed, 0x3A1C])
        if self._traj is not None:
            self._traj_t0_ns = t_ns

    def _advance(self, t_ns: int) -> None:
        c: SimImuConfig = self.config
        period = self.period_ns
        n = (t_ns - self._walk_ns) // period
        if n > 0 and c.heading_walk_rad_sqrt_s > 0:
            std = c.heading_walk_rad_sqrt_s * math.sqrt(period * 1e-9)
            if n == 1:  # the usual step: the one row the (1, 3) draw below would sum
                self._walk += self._walk_rng.normal(0.0, std, 3)
            elif n > 1_000_000:  # one aggregated step for long jumps
                self._walk += self._walk_rng.normal(0.0, std * np.sqrt(n), 3)
            else:
                self._walk += self._walk_rng.normal(0.0, std, (int(n), 3)).sum(axis=0)
        self._walk_ns += max(0, n) * period

    def _angles_at(self, t_ns: int) -> np.ndarray:
        if self._traj is None:
            return self._angles
        t_s = (t_ns - self._traj_t0_ns) * 1e-9
        try:
            return _check_trajectory_output(self._traj(t_s))
        except Exception as exc:  # the teacher's script failed: the device faults, readers hold
            raise DeviceFaultError(
                f"{self.name}: trajectory failed at t = {t_s:.3f} s: {exc}"
            ) from exc

    def _segments(self, t_ns: int) -> np.ndarray:
        """True segment orientations ``R_G,seg`` (3, 3, 3) at ``t_ns``."""
        return self.arm.world_matrices(self._angles_at(t_ns), self.config.heading_rad)

    def _sensor_positions(self, r_g_seg: np.ndarray) -> np.ndarray:
        """Sensor points (..., 3, 3) m in the world for segment orientations (..., 3, 3, 3),
        shoulder at the origin."""
        down = r_g_seg[..., 1] * self._minus_lengths  # proximal -> distal end of each segment
        joints = np.zeros_like(down)
        joints[..., 1, :] = down[..., 0, :]
        joints[..., 2, :] = down[..., 0, :] + down[..., 1, :]
        return joints + self._sensor_at * down

    def _capture(self, stamp: Stamp) -> ImuFrame:
        k = _imu_kernel() if self.use_kernel else None
        if k is None:
            return self._capture_numpy(stamp)
        t = self._sim_ns
        angles = self._angles_at(t)
        self._truth.append((stamp.seq, angles.copy()))
        a3 = np.empty((3, 7))
        a3[1] = angles
        moving = self._traj is not None
        if moving:  # the same trajectory calls, in the same order, as _motion's
            a3[0] = self._angles_at(t - self._h_ns)
            a3[2] = self._angles_at(t + self._h_ns)
        z = self.rng.standard_normal((3, 3, 3))  # as _white_noise draws them
        quat, acc, gyro = np.empty((3, 4)), np.empty((3, 3)), np.empty((3, 3))
        m = np.empty((3, 3, 3))
        status = k.imu_sample(
            a3, moving, self._s, self._k_r_gt, self._mount, self._k_minus_len,
            self._k_sensor_at, self._gravity, self._k_two_h_s, self._k_h_s2,
            (self._sim_ns - self._t_open_ns) * 1e-9, self._yaw_offset, self.drift_rate_rad_s,
            self._walk, z, self._k_noise, self.gyro_bias_rad_s, quat, acc, gyro, m, k.FUSED,
        )
        if status != k.OK:  # a NaN/inf orientation: numpy's Shepperd propagates it
            quat = matrix_to_quat(m)
        c = stamp.seq & 0xFFFF
        counter = np.array((c, c, c), dtype=np.int64)
        return ImuFrame(stamp, quat, acc, gyro, counter, IMU_SEGMENTS)

    def _capture_numpy(self, stamp: Stamp) -> ImuFrame:
        """:meth:`_capture` in numpy (the kernel's reference)."""
        c: SimImuConfig = self.config
        t = self._sim_ns
        angles = self._angles_at(t)
        self._truth.append((stamp.seq, angles.copy()))
        r_gs, omega, acc_w = self._motion(t, angles)
        specific = acc_w + self._gravity
        acc_s = np.einsum("nji,nj->ni", r_gs, specific)  # R_GS^T f
        drift = self.heading_drift()
        cz, sz = np.cos(drift), np.sin(drift)
        yaw = np.zeros((3, 3, 3))
        yaw[:, 0, 0], yaw[:, 0, 1], yaw[:, 1, 0], yaw[:, 1, 1], yaw[:, 2, 2] = cz, -sz, sz, cz, 1.0
        n_rot, n_acc, n_gyro = self._white_noise(c)
        quat = matrix_to_quat(yaw @ r_gs @ exp_rotvec(n_rot))
        acc = acc_s + n_acc
        gyro = omega + self.gyro_bias_rad_s + n_gyro
        counter = np.full(3, stamp.seq & 0xFFFF, dtype=np.int64)
        return ImuFrame(stamp, quat, acc, gyro, counter, IMU_SEGMENTS)

    def _white_noise(self, c: SimImuConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """White noise (3, 3) of orientation (rad), acc (m/s^2) and gyro (rad/s), drawn as
        ``rng.normal(0, std, (3, 3))`` in that order would, in one call (``normal`` is
        ``loc + std * standard_normal`` element by element on the same stream)."""
        z = self.rng.standard_normal((3, 3, 3))
        return (0.0 + c.orientation_noise_rad * z[0], 0.0 + c.acc_noise_m_s2 * z[1],
                0.0 + c.gyro_noise_rad_s * z[2])

    def _motion(self, t: int, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True ``R_GS`` (3, 3, 3), body rates ``omega`` (3, 3) rad/s and sensor point
        accelerations (3, 3) m/s^2 (world) at ``t`` ns, the arm at ``angles``."""
        if self._traj is None:
            seg = self.arm.world_matrices(angles, self.config.heading_rad)
            return seg @ self._mount, np.zeros((3, 3)), np.zeros((3, 3))
        h = self._h_ns
        a_m = self._angles_at(t - h)
        a_p = self._angles_at(t + h)
        poses = _world_matrices_2(self._s, np.stack([a_m, angles, a_p]), self.config.heading_rad)
        r_all = poses @ self._mount  # (3 times, 3 sensors, 3, 3) sensor -> world
        rel = np.swapaxes(r_all[0], 1, 2) @ r_all[2]
        omega = log_rotvec(rel) / (2 * h * 1e-9)
        p_m, p_0, p_p = self._sensor_positions(poses)
        return r_all[1], omega, (p_p - 2 * p_0 + p_m) / (h * 1e-9) ** 2
