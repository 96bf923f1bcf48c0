"""Compiled (numba) kernel of one simulated IMU sample (:class:`~tpc_hw.sim_backends.imu.SimImu`).

The numpy sample (``SimImu._capture_numpy``: three arm poses, sensor rates and accelerations by
central differences, heading drift, Rodrigues noise, Shepperd's quaternion) is ~40 numpy
calls on 3x3 matrices, ~0.5 ms of interpreter work per sample; :func:`imu_sample` does the
same IEEE double operations in the same order in one call (the 3x3 products as numpy's BLAS
orders them, :mod:`tpc_hw.teleop.arm_kernel`), so the frames are the very bits of the numpy
path (``tests/sim/test_sim_speed_bit_exact.py``). Units: angles rad, times s, positions m,
accelerations m/s^2, rates rad/s; frames as in :mod:`tpc_hw.sim_backends.imu`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tpc_hw.control.kernel_cache import check_fresh
from tpc_hw.teleop.arm_kernel import (
    FUSED,
        NOT_FINITE,
    OK,
    mat_mul,
    mat_tmul,
    shepperd_into,
    world_matrices_into,
)

__all__ = ["FUSED", "OK", "imu_sample", "warm"]


@njit(cache=True, fastmath=False)
def _positions_into(poses: np.ndarray, minus_len: np.ndarray, sensor_at: np.ndarray,
                    out: np.ndarray) -> None:
    """Sensor points ``out`` (3, 3) m, shoulder at the origin, of segment orientations
    ``poses`` (3, 3, 3): ``down_i = -L_i y_i``, joints ``0, down_0, down_0 + down_1``,
    sensor ``i`` at joint ``i`` + ``sensor_at_i down_i`` (``SimImu._sensor_positions``)."""
    for r in range(3):
        d0 = poses[0, r, 1] * minus_len[0]
        d1 = poses[1, r, 1] * minus_len[1]
        d2 = poses[2, r, 1] * minus_len[2]
        out[0, r] = 0.0 + sensor_at[0] * d0
        out[1, r] = d0 + sensor_at[1] * d1
        out[2, r] = (d0 + d1) + sensor_at[2] * d2


@njit(cache=True, fastmath=False)
def imu_sample(angles: np.ndarray, moving: bool, s: float, r_gt: np.ndarray,
               mount: np.ndarray, minus_len: np.ndarray, sensor_at: np.ndarray,
               gravity: np.ndarray, two_h_s: float, h_s2: float, t_s: float,
               yaw_offset: np.ndarray, drift_rate: np.ndarray, walk: np.ndarray,
               z: np.ndarray, noise: np.ndarray, bias: np.ndarray, quat: np.ndarray,
               acc: np.ndarray, gyro: np.ndarray, m_out: np.ndarray, fused: bool) -> int:
    """One sample of the three IMUs.

    ``angles`` (3, 7) rad: the arm at ``t - h``, ``t``, ``t + h`` (rows 0 and 2 read only if
    ``moving``; still: zero rate and acceleration); ``s`` +1 right / -1 left; ``r_gt`` (3, 3)
    trunk in the IMU world; ``mount`` (3, 3, 3) ``R_seg,S``; ``minus_len`` (3,) minus the
    segment lengths (m); ``sensor_at`` (3,) sensor positions along the segments (fraction);
    ``gravity`` (3,) m/s^2; ``two_h_s`` = 2 h (s), ``h_s2`` = h^2 (s^2); the heading error
    ``drift`` of each sensor's world (rad, ``SimImu.heading_drift``) is ``yaw_offset +
    drift_rate t_s + walk`` ((3,) each, ``t_s`` s since open); ``z`` (3, 3, 3) standard
    normal draws (orientation, acc, gyro); ``noise`` (3,) their stds; ``bias`` (3, 3) rad/s
    gyro bias; ``fused``: :data:`tpc_hw.teleop.arm_kernel.FUSED`.

    Writes ``quat`` (3, 4) wxyz, ``acc`` (3, 3) m/s^2 and ``gyro`` (3, 3) rad/s, sensor frame,
    and ``m_out`` (3, 3, 3) the noisy orientations ``Rz(drift) R_GS Exp(n)``. Returns
    :data:`OK`, or :data:`NOT_FINITE` if an orientation is not finite (``quat`` not written:
    the caller takes numpy's Shepperd of ``m_out``, which propagates NaN).
    """
    poses = np.empty((3, 3, 3, 3))
    r_all = np.empty((3, 3, 3, 3))
    omega = np.zeros((3, 3))
    acc_w = np.zeros((3, 3))
    for t in range(3):
        if moving or t == 1:
            world_matrices_into(angles[t], s, r_gt, poses[t], fused)
            for i in range(3):
                mat_mul(poses[t, i], mount[i], r_all[t, i], fused)
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    if moving:
        for i in range(3):
            mat_tmul(r_all[0, i], r_all[2, i], t1, fused)  # (R_GS(t-h))^T R_GS(t+h)
            c = (t1[0, 0] + t1[1, 1] + t1[2, 2] - 1) / 2
            c = min(max(c, -1.0), 1.0) if not math.isnan(c) else c
            theta = math.acos(c)
            scale = 0.5 if theta < 1e-6 else theta / (2 * math.sin(theta))
            omega[i, 0] = (t1[2, 1] - t1[1, 2]) * scale / two_h_s
            omega[i, 1] = (t1[0, 2] - t1[2, 0]) * scale / two_h_s
            omega[i, 2] = (t1[1, 0] - t1[0, 1]) * scale / two_h_s
        p_m = np.empty((3, 3))
        p_0 = np.empty((3, 3))
        p_p = np.empty((3, 3))
        _positions_into(poses[0], minus_len, sensor_at, p_m)
        _positions_into(poses[1], minus_len, sensor_at, p_0)
        _positions_into(poses[2], minus_len, sensor_at, p_p)
        for i in range(3):
            for j in range(3):
                acc_w[i, j] = (p_p[i, j] - 2 * p_0[i, j] + p_m[i, j]) / h_s2
    status = OK
    yaw = np.zeros((3, 3))
    e = np.empty((3, 3))
    kk = np.empty((3, 3))
    for i in range(3):
        r = r_all[1, i]
        f0 = acc_w[i, 0] + gravity[0]
        f1 = acc_w[i, 1] + gravity[1]
        f2 = acc_w[i, 2] + gravity[2]
        for j in range(3):  # R_GS^T f, then the white noise
            acc[i, j] = (r[0, j] * f0 + r[1, j] * f1 + r[2, j] * f2) + (0.0 + noise[1] * z[1, i, j])
            gyro[i, j] = (omega[i, j] + bias[i, j]) + (0.0 + noise[2] * z[2, i, j])
        drift = yaw_offset[i] + drift_rate[i] * t_s + walk[i]
        cz = math.cos(drift)
        sz = math.sin(drift)
        yaw[0, 0] = cz
        yaw[0, 1] = -sz
        yaw[1, 0] = sz
        yaw[1, 1] = cz
        yaw[2, 2] = 1.0
        # Exp(n): Rodrigues, as human_arm.exp_rotvec
        v0 = 0.0 + noise[0] * z[0, i, 0]
        v1 = 0.0 + noise[0] * z[0, i, 1]
        v2 = 0.0 + noise[0] * z[0, i, 2]
        theta = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        for a in range(3):
            for b in range(3):
                kk[a, b] = 0.0
        kk[0, 1] = -v2
        kk[0, 2] = v1
        kk[1, 2] = -v0
        k = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                k[a, b] = kk[a, b] - kk[b, a]
        if theta < 1e-8:
            sa, sb = 1.0, 0.5
        else:
            sa, sb = math.sin(theta) / theta, (1 - math.cos(theta)) / (theta * theta)
        mat_mul(k, k, t2, fused)
        for a in range(3):
            for b in range(3):
                e[a, b] = ((1.0 if a == b else 0.0) + sa * k[a, b]) + sb * t2[a, b]
        mat_mul(yaw, r, t1, fused)
        mat_mul(t1, e, m_out[i], fused)
        finite = True
        for a in range(3):
            for b in range(3):
                if not math.isfinite(m_out[i, a, b]):
                    finite = False
        if finite:
            shepperd_into(m_out[i], quat[i])
        else:
            status = NOT_FINITE
    return status


def _warm_args() -> tuple:
    rng = np.random.default_rng(0x1A0)
    mount = np.ascontiguousarray(
        np.stack([np.eye(3)] * 3) + rng.normal(0, 0.01, (3, 3, 3)))
    return (rng.uniform(-1.0, 1.0, (3, 7)), True, 1.0, np.eye(3), mount,
            -np.array([0.3, 0.27, 0.09]), np.array([0.5, 0.8, 0.5]), np.array([0.0, 0.0, 9.81]),
            4e-3, 4e-6, 1.5, np.zeros(3), rng.normal(0, 1e-3, 3), rng.normal(0, 1e-3, 3),
            rng.standard_normal((3, 3, 3)),
            np.array([0.002, 0.02, 0.005]), rng.normal(0, 0.002, (3, 3)), np.empty((3, 4)),
            np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3, 3)), FUSED)


def warm() -> None:
    """Compile (or load) :func:`imu_sample`, recompiling a cached copy that runs stale callees
    of :mod:`tpc_hw.teleop.arm_kernel` (:func:`tpc_hw.control.kernel_cache.check_fresh`)."""
    check_fresh(imu_sample, _warm_args)
