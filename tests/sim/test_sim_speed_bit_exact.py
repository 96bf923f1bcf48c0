"""The sped-up simulated IMU produces exactly the bits of the straightforward version.

The lab demo's findings are sensitive to last-bit rounding, so the fast paths of
:class:`~tpc_hw.sim_backends.imu.SimImu` (three poses in one stacked evaluation, hoisted
constants) and of :func:`~tpc_hw.teleop.human_arm.matrix_to_quat` (Shepperd on Python floats)
must give the very same floating-point results as the code they replace. That code is the
reference: the old pose and motion formulas are kept here (``_ref_*``, ``_RefImu``), the old
Shepperd is human_arm's numpy-scalar path (kept there for non-finite input), and every frame
of long runs is compared with ``np.array_equal``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.sim_backends import imu as imu_module
from tpc_hw.sim_backends.imu import (
    _H_S,
    _SENSOR_AT,
    SimImu,
    SimImuConfig,
)
from tpc_hw.teleop.human_arm import _matrix_to_quat_numpy as _ref_matrix_to_quat
from tpc_hw.teleop.human_arm import exp_rotvec, log_rotvec, matrix_to_quat

# -- reference implementations (the code before the speed-up) ----------------------------------

_REF_AXES = (2, 0, 1, 2, 1, 0, 2)
_REF_PLANES = ((1, 2), (2, 0), (0, 1))


def _ref_world_matrices_2(s: float, a: np.ndarray, heading_rad: float) -> np.ndarray:
    signed = a * np.array([1.0, -s, s, 1.0, s, s, 1.0])
    c, sn = np.cos(signed), np.sin(signed)
    r = np.zeros((a.shape[0], 7, 3, 3))
    for k, axis in enumerate(_REF_AXES):
        i, j = _REF_PLANES[axis]
        r[:, k, axis, axis] = 1.0
        r[:, k, i, i] = r[:, k, j, j] = c[:, k]
        r[:, k, i, j], r[:, k, j, i] = -sn[:, k], sn[:, k]
    ch, sh = np.cos(heading_rad), np.sin(heading_rad)
    r_gt = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, np.cos(np.pi / 2), -np.sin(np.pi / 2)],
         [0.0, np.sin(np.pi / 2), np.cos(np.pi / 2)]]
    )
    ua = r_gt @ (r[:, 0] @ r[:, 1] @ r[:, 2])
    fa = ua @ (r[:, 3] @ r[:, 4])
    return np.stack([ua, fa, fa @ (r[:, 5] @ r[:, 6])], axis=1)


def _ref_exp_rotvec(v: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(v, axis=1)
    k = np.zeros((v.shape[0], 3, 3))
    k[:, 0, 1], k[:, 1, 0] = -v[:, 2], v[:, 2]
    k[:, 0, 2], k[:, 2, 0] = v[:, 1], -v[:, 1]
    k[:, 1, 2], k[:, 2, 1] = -v[:, 0], v[:, 0]
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    sin_t, one_minus_cos = np.where(small, 1.0, np.sin(t) / t), np.where(
        small, 0.5, (1 - np.cos(t)) / t**2)
    return np.eye(3) + sin_t[:, None, None] * k + one_minus_cos[:, None, None] * (k @ k)


def _ref_log_rotvec(m: np.ndarray) -> np.ndarray:
    theta = np.arccos(np.clip((np.trace(m, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    d = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1)
    half_over_sinc = np.where(
        theta < 1e-6, 0.5, theta / (2 * np.sin(np.where(theta < 1e-6, 1.0, theta))))
    return d * half_over_sinc[:, None]


class _RefImu(SimImu):
    """SimImu with the motion (poses, rates, accelerations), the white noise draws and the
    heading drift and its random walk computed as before the speed-ups (numpy, not the
    compiled kernel)."""

    use_kernel = False

    def _ref_sensor_positions(self, r_g_seg: np.ndarray) -> np.ndarray:
        lengths = np.asarray(self.config.segment_lengths_m)
        down = r_g_seg[:, :, 1] * -lengths[:, None]
        joints = np.vstack([np.zeros(3), np.cumsum(down[:2], axis=0)])
        return joints + np.asarray(_SENSOR_AT)[:, None] * down

    def _white_noise(self, c: SimImuConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = self.rng
        rot = rng.normal(0.0, c.orientation_noise_rad, (3, 3))
        acc = rng.normal(0.0, c.acc_noise_m_s2, (3, 3))
        return rot, acc, rng.normal(0.0, c.gyro_noise_rad_s, (3, 3))

    def _advance(self, t_ns: int) -> None:  # the heading random walk, every step as a sum
        c: SimImuConfig = self.config
        period = self.period_ns
        n = (t_ns - self._walk_ns) // period
        if n > 0 and c.heading_walk_rad_sqrt_s > 0:
            std = c.heading_walk_rad_sqrt_s * np.sqrt(period * 1e-9)
            self._walk += self._walk_rng.normal(0.0, std, (int(n), 3)).sum(axis=0)
        self._walk_ns += max(0, n) * period

    def heading_drift(self) -> np.ndarray:
        t = (self._sim_ns - self._t_open_ns) * 1e-9
        offset = np.asarray(self.config.world_yaw_offset_rad, dtype=float)
        return offset + self.drift_rate_rad_s * t + self._walk

    def _motion(self, t: int, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c: SimImuConfig = self.config
        seg = self.arm.world_matrices(angles, c.heading_rad)
        r_gs = seg @ self._mount
        if self._traj is None:
            return r_gs, np.zeros((3, 3)), np.zeros((3, 3))
        h = round(_H_S * 1e9)
        around = np.stack([self._angles_at(t - h), self._angles_at(t + h)])
        seg_m, seg_p = _ref_world_matrices_2(self.arm.s, around, c.heading_rad)
        rel = np.swapaxes(seg_m @ self._mount, 1, 2) @ (seg_p @ self._mount)
        omega = _ref_log_rotvec(rel) / (2 * h * 1e-9)
        p_m, p_0, p_p = (self._ref_sensor_positions(x) for x in (seg_m, seg, seg_p))
        acc_w = (p_p - 2 * p_0 + p_m) / (h * 1e-9) ** 2
        return r_gs, omega, acc_w


# -- scripted runs --------------------------------------------------------------------------------

_TARGET = np.deg2rad([60, 25, 20, 80, 40, 25, 10])


def _reach(t: float) -> np.ndarray:
    return _TARGET * min(1.0, t / 2.0)


def _wave(t: float) -> np.ndarray:
    # large, fast motion through all quadrants of every Shepperd branch
    return np.array([1.4, 1.2, -1.3, 2.0, 1.5, -1.0, 0.5]) * np.sin(
        t * np.array([2.1, 1.3, 3.7, 0.9, 2.9, 4.3, 1.7]) + np.arange(7)
    )


def _imu_stream(cls: type[SimImu], seed: int, cfg: SimImuConfig,
                traj: Callable[[float], np.ndarray] | None, n: int) -> dict[str, np.ndarray]:
    clock = SimClock()
    imu = cls(cfg, clock=clock, seed=seed)
    imu.open()
    imu.activate()
    if traj is None:
        imu.set_angles(_TARGET)
    out: dict[str, list] = {k: [] for k in ("quat", "acc", "gyro", "counter", "stamp", "truth")}
    step = 1.0 / cfg.rate_hz
    for i in range(n):
        if traj is not None and i == 5:
            imu.set_trajectory(traj)
        if traj is not None and i == n // 2:
            imu.set_angles(_TARGET)  # trajectory -> still -> trajectory
        if traj is not None and i == n // 2 + 20:
            imu.set_trajectory(traj)
        clock.advance_s(step * (1 + (i % 3 == 0)))  # sometimes two samples per read
        f = imu.read()
        out["quat"].append(f.quat)
        out["acc"].append(f.acc)
        out["gyro"].append(f.gyro)
        out["counter"].append(f.counter)
        out["stamp"].append([f.stamp.seq, f.stamp.t_host_ns, f.stamp.t_device_s])
        out["truth"].append(imu.true_angles)
    imu.close()
    return {k: np.asarray(v) for k, v in out.items()}


_IMU_CASES = [
    (3, SimImuConfig(), _reach),
    (11, SimImuConfig(side="left", heading_rad=-2.0, rate_hz=250.0), _wave),
    (7, SimImuConfig(rate_hz=60.0, orientation_noise_rad=0.0, heading_drift_rad_s=0.0,
                     heading_walk_rad_sqrt_s=0.0, mount_tilt_rad=0.3,
                     mount_about_long_axis_rad=(0.5, -2.5, 3.0)), _wave),
    (5, SimImuConfig(world_yaw_offset_rad=(0.1, -0.2, 3.0), heading_rad=2.9), None),
]


@pytest.mark.parametrize(("seed", "cfg", "traj"), _IMU_CASES)
def test_sim_imu_frames_are_bit_identical_to_the_reference(
    seed: int, cfg: SimImuConfig, traj: Callable[[float], np.ndarray] | None,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fast = _imu_stream(SimImu, seed, cfg, traj, 2000)
    with monkeypatch.context() as patch:  # the reference stream: old Shepperd too
        patch.setattr(imu_module, "matrix_to_quat", _ref_matrix_to_quat)
        patch.setattr(imu_module, "exp_rotvec", _ref_exp_rotvec)
        ref = _imu_stream(_RefImu, seed, cfg, traj, 2000)
    for key in ref:
        assert fast[key].shape == ref[key].shape, key
        assert np.array_equal(fast[key], ref[key], equal_nan=True), key
    assert np.all(np.isfinite(fast["quat"])) and np.any(fast["gyro"] != 0.0)


def test_matrix_to_quat_is_bit_identical_on_every_shepperd_branch() -> None:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(4000, 4))
    # every branch of Shepperd's method: rotations near pi about x, y and z, and near identity
    q[:1000, 0] *= 1e-3
    q[1000:2000, [0, 2, 3]] *= 1e-2
    q[2000:3000, [0, 1, 3]] *= 1e-2
    q[3000:, 1:] *= 1e-2
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    m = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    m = np.concatenate([m, np.eye(3)[None], np.diag([1.0, -1.0, -1.0])[None]])
    assert np.array_equal(matrix_to_quat(m), _ref_matrix_to_quat(m))


@pytest.mark.parametrize("side", ["right", "left"])
def test_stacked_poses_are_bit_identical_to_the_reference(side: str) -> None:
    from tpc_hw.sim_backends.imu import _world_matrices_2
    from tpc_hw.teleop.human_arm import HumanArm

    s = HumanArm(side).s
    a = np.random.default_rng(8).uniform(-3.0, 3.0, (500, 7))
    for heading in (0.0, 0.7, -2.9):
        fast, ref = _world_matrices_2(s, a, heading), _ref_world_matrices_2(s, a, heading)
        assert np.array_equal(fast, ref)


def test_rodrigues_exp_and_log_are_bit_identical_to_the_reference() -> None:
    rng = np.random.default_rng(9)
    v = rng.normal(size=(3000, 3)) * np.repeat([1e-10, 1e-7, 1e-3, 0.5, 2.5], 600)[:, None]
    assert np.array_equal(exp_rotvec(v), _ref_exp_rotvec(v))
    m = _ref_exp_rotvec(v)
    m[:5] = np.eye(3)  # trace rounding just above 3: the clip
    assert np.array_equal(log_rotvec(m), _ref_log_rotvec(m))


def test_the_kernel_takes_the_samples_and_falls_back_to_numpy_on_a_nan_orientation() -> None:
    from tpc_hw.teleop.human_arm import arm_kernel

    assert (imu_module._imu_kernel() is None) == (arm_kernel() is None)
    frames = []
    for use_kernel in (True, False):
        cls = type("Imu", (SimImu,), {"use_kernel": use_kernel})
        clock = SimClock()
        imu = cls(SimImuConfig(), clock=clock, seed=2)
        imu.open()
        imu.activate()
        imu.set_trajectory(_reach)
        imu._mount = imu._mount.copy()
        imu._mount[1, 0, 0] = np.nan  # the forearm sensor's orientation turns NaN
        clock.advance_s(0.5)
        frames.append(imu.read())
        imu.close()
    fast, ref = frames
    for key in ("quat", "acc", "gyro", "counter"):
        assert np.array_equal(getattr(fast, key), getattr(ref, key), equal_nan=True), key
    assert np.isnan(fast.quat[1]).all() and np.isfinite(fast.quat[[0, 2]]).all()
