"""Compiled (numba) kernels of the per-sample human-arm maths: IMU quaternions -> human arm
angles (:meth:`NPoseCalibration.angles <tpc_hw.teleop.human_arm.NPoseCalibration.angles>`),
human angles -> iCub joints (:class:`~tpc_hw.teleop.retarget.Retargeting`), the step of the
:class:`~tpc_hw.teleop.drift.HeadingDriftObserver`, and the building blocks of the simulated
IMU's sample (``tpc_hw.sim_backends.imu_kernel``).

Why by hand: each sample is a few hundred flops on 3x3 matrices and 4-vectors, but as numpy
calls it costs ~100 us of interpreter work per teleoperation cycle (dozens of tiny arrays);
compiled it is a few microseconds. numpy stays the reference (``human_arm``, ``retarget``).

Bit for bit: every kernel performs numpy's IEEE double operations in numpy's order (no
fast-math; numba calls the same libm for sin, cos, atan2, asin, acos), so the results are the
very bits of the numpy code, which matters because the lab demo's findings move with the last
bit. The one operation whose order is not numpy's own is the 3x3 product ``@``: numpy hands
it to BLAS, and OpenBLAS's x86-64 FMA kernels form each entry as
``fma(a_i2, b_2j, fma(a_i1, b_1j, a_i0 b_0j))``. :func:`mat_mul` does that with LLVM's fma
(``fused``) or the plain sum ``(a_i0 b_0j + a_i1 b_1j) + a_i2 b_2j``; :data:`MATMUL_ORDER`
is whichever of the two reproduces this process's ``numpy.matmul`` on a probe set (transposed,
stacked and broadcast operands, as the callers use), or ``None`` when neither does (another
BLAS), and then the callers keep their numpy path. (numpy's 3-vector dot products and its
``cross`` are plain sums and differences in index order, as written here.)

Frames and units are those of :mod:`tpc_hw.teleop.human_arm` (quaternions wxyz, angles rad).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["FUSED", "MATMUL_ORDER", "NOT_FINITE", "NOT_UNIT", "OK", "angles_from_matrices_into",
           "calib_angles", "drift_step", "euler_xzy_into", "euler_zxy_into", "load_once", "mat_mul",
           "mat_tmul", "quat_matrix_into", "retarget_into", "shepperd_into",
           "shoulder_frame_into", "warm", "world_matrices_into"]

OK = 0
NOT_FINITE = 1
"""Status: an input (or, for the IMU, a matrix) is NaN or infinite."""
NOT_UNIT = 2
"""Status: a quaternion's norm is more than 0.05 away from 1."""


@intrinsic
def _fma(typingctx: Any, a: Any, b: Any, c: Any) -> tuple:
    """``a * b + c`` rounded once (LLVM ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(args[0], args[1], args[2])

    return sig, codegen


@njit(cache=True, fastmath=False)
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float,
          fused: bool) -> float:
    if fused:
        return _fma(a2, b2, _fma(a1, b1, a0 * b0))
    return a0 * b0 + a1 * b1 + a2 * b2


@njit(cache=True, fastmath=False)
def mat_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray, fused: bool) -> None:
    """``out = a @ b`` (3, 3), entry order as numpy's BLAS (see the module docstring);
    ``out`` must not be ``a`` or ``b``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = _dot3(a[i, 0], a[i, 1], a[i, 2], b[0, j], b[1, j], b[2, j], fused)


@njit(cache=True, fastmath=False)
def mat_tmul(a: np.ndarray, b: np.ndarray, out: np.ndarray, fused: bool) -> None:
    """``out = a.T @ b`` (3, 3); ``out`` must not be ``a`` or ``b``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = _dot3(a[0, i], a[1, i], a[2, i], b[0, j], b[1, j], b[2, j], fused)


@njit(cache=True, fastmath=False)
def _clip1(x: float) -> float:
    """``np.clip(x, -1, 1)`` (NaN stays NaN)."""
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@njit(cache=True, fastmath=False)
def euler_zxy_into(m: np.ndarray, out: np.ndarray, k: int) -> None:
    """``out[k:k+3]`` = :func:`~tpc_hw.teleop.human_arm.euler_zxy` of ``m`` (rad)."""
    out[k] = math.atan2(-m[0, 1], m[1, 1])
    out[k + 1] = math.asin(_clip1(m[2, 1]))
    out[k + 2] = math.atan2(-m[2, 0], m[2, 2])


@njit(cache=True, fastmath=False)
def euler_xzy_into(m: np.ndarray, out: np.ndarray, k: int) -> None:
    """``out[k:k+3]`` = :func:`~tpc_hw.teleop.human_arm.euler_xzy` of ``m`` (rad)."""
    out[k] = math.atan2(m[2, 1], m[1, 1])
    out[k + 1] = math.asin(_clip1(-m[0, 1]))
    out[k + 2] = math.atan2(m[0, 2], m[0, 0])


@njit(cache=True, fastmath=False)
def _rot_into(axis: int, c: float, s: float, out: np.ndarray) -> None:
    """Elementary rotation about x (0), y (1) or z (2), cosine ``c``, sine ``s``, as
    ``human_arm.rot_x``/``rot_y``/``rot_z`` build it (zeros +0.0, ones exact)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.0
    out[axis, axis] = 1.0
    i = (axis + 1) % 3
    j = (axis + 2) % 3
    out[i, i] = c
    out[j, j] = c
    out[i, j] = -s
    out[j, i] = s


_AXES = np.array([2, 0, 1, 2, 1, 0, 2])
"""Rotation axis (x 0, y 1, z 2) of each human arm angle (``HumanArm.world_matrices``)."""


@njit(cache=True, fastmath=False)
def world_matrices_into(a: np.ndarray, s: float, r_gt: np.ndarray, out: np.ndarray,
                        fused: bool) -> None:
    """``out`` (3, 3, 3) = ``HumanArm(side).world_matrices(a, heading)`` for the angles ``a``
    (7,) rad, ``s`` = +1 right / -1 left, ``r_gt`` = ``Rz(heading) Rx(pi/2)`` (trunk in the
    IMU world), the same products in the same grouping:
    ``ua = R_GT ((Rz Rx) Ry)``, ``fa = ua (Rz Ry)``, ``h = fa (Rx Rz)``."""
    signs = (1.0, -s, s, 1.0, s, s, 1.0)
    r = np.empty((7, 3, 3))
    for k in range(7):
        t = a[k] * signs[k]
        _rot_into(_AXES[k], math.cos(t), math.sin(t), r[k])
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    mat_mul(r[0], r[1], t1, fused)
    mat_mul(t1, r[2], t2, fused)
    mat_mul(r_gt, t2, out[0], fused)
    mat_mul(r[3], r[4], t1, fused)
    mat_mul(out[0], t1, out[1], fused)
    mat_mul(r[5], r[6], t1, fused)
    mat_mul(out[1], t1, out[2], fused)


@njit(cache=True, fastmath=False)
def quat_matrix_into(q: np.ndarray, out: np.ndarray) -> None:
    """``out`` (3, 3) = :func:`~tpc_hw.teleop.human_arm.quat_to_matrices` of one wxyz ``q``
    (normalised first, the norm as ``np.linalg.norm``)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    out[0, 0] = 1 - 2 * (y * y + z * z)
    out[0, 1] = 2 * (x * y - w * z)
    out[0, 2] = 2 * (x * z + w * y)
    out[1, 0] = 2 * (x * y + w * z)
    out[1, 1] = 1 - 2 * (x * x + z * z)
    out[1, 2] = 2 * (y * z - w * x)
    out[2, 0] = 2 * (x * z - w * y)
    out[2, 1] = 2 * (y * z + w * x)
    out[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True, fastmath=False)
def shepperd_into(r: np.ndarray, out: np.ndarray) -> None:
    """``out`` (4,) = :func:`~tpc_hw.teleop.human_arm.matrix_to_quat` of one finite rotation
    matrix ``r`` (3, 3): Shepperd's branch on the first maximum of (trace, r00, r11, r22),
    then normalised with w >= 0."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    k = 0
    best = tr
    for i in range(3):
        if r[i, i] > best:
            best = r[i, i]
            k = i + 1
    q = np.empty(4)
    if k == 0:
        x = 1.0 + tr
        w = 0.5 * math.sqrt(0.0 if x < 0.0 else x)
        q[0] = w
        q[1] = (r[2, 1] - r[1, 2]) / (4 * w)
        q[2] = (r[0, 2] - r[2, 0]) / (4 * w)
        q[3] = (r[1, 0] - r[0, 1]) / (4 * w)
    else:
        a = k - 1
        b = (a + 1) % 3
        c = (a + 2) % 3
        x = 1.0 + r[a, a] - r[b, b] - r[c, c]
        v = 0.5 * math.sqrt(0.0 if x < 0.0 else x)
        q[0] = (r[c, b] - r[b, c]) / (4 * v)
        q[1 + a] = v
        q[1 + b] = (r[b, a] + r[a, b]) / (4 * v)
        q[1 + c] = (r[c, a] + r[a, c]) / (4 * v)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = 1.0 if q[0] >= 0 else -1.0
    for i in range(4):
        out[i] = q[i] / n * sign


@njit(cache=True, fastmath=False)
def calib_angles(quats: np.ndarray, left: np.ndarray, right: np.ndarray, s: float,
                 out: np.ndarray, fused: bool) -> int:
    """``NPoseCalibration.angles``: human arm angles ``out`` (7,) rad from IMU quaternions
    ``quats`` (3, 4) wxyz, with the calibration's cached ``left`` = ``R_TG Rz(world_yaw)``
    and ``right`` = ``R_S,seg`` (3, 3, 3 each); ``s`` = +1 right / -1 left. Returns
    :data:`OK`, :data:`NOT_FINITE` or :data:`NOT_UNIT` (``out`` untouched then)."""
    for i in range(3):
        for j in range(4):
            if not math.isfinite(quats[i, j]):
                return NOT_FINITE
    for i in range(3):
        n = math.sqrt(quats[i, 0] * quats[i, 0] + quats[i, 1] * quats[i, 1]
                      + quats[i, 2] * quats[i, 2] + quats[i, 3] * quats[i, 3])
        if abs(n - 1.0) > 0.05:
            return NOT_UNIT
    seg = np.empty((3, 3, 3))
    r_gs = np.empty((3, 3))
    t = np.empty((3, 3))
    for i in range(3):
        quat_matrix_into(quats[i], r_gs)
        mat_mul(left[i], r_gs, t, fused)
        mat_mul(t, right[i], seg[i], fused)
    angles_from_matrices_into(seg, s, out, fused)
    return OK


@njit(cache=True, fastmath=False)
def angles_from_matrices_into(seg: np.ndarray, s: float, out: np.ndarray, fused: bool) -> None:
    """``out`` (7,) rad = ``HumanArm.angles_from_matrices(seg)`` of the (upper arm, forearm,
    hand) orientations ``seg`` (3, 3, 3) in the trunk frame; ``s`` +1 right / -1 left."""
    t = np.empty((3, 3))
    e = np.empty(9)
    euler_zxy_into(seg[0], e, 0)
    mat_tmul(seg[0], seg[1], t, fused)
    euler_zxy_into(t, e, 3)
    mat_tmul(seg[1], seg[2], t, fused)
    euler_xzy_into(t, e, 6)
    out[0] = e[0]
    out[1] = -s * e[1]
    out[2] = s * e[2]
    out[3] = e[3]
    out[4] = s * e[5]
    out[5] = s * e[6]
    out[6] = e[7]


@njit(cache=True, fastmath=False)
def drift_step(quats: np.ndarray, r_s_seg: np.ndarray, yaw: np.ndarray, gain: float,
               min_sensitivity2: float, max_step: float, residuals: np.ndarray,
               seg: np.ndarray, fused: bool) -> int:
    """One ``HeadingDriftObserver`` step (its ``_step``): ``seg`` (3, 3, 3) = the corrected
    segment orientations in G of the reading ``quats`` (3, 4) wxyz, ``R_S,seg`` =
    ``r_s_seg``; the world yaws ``yaw`` (3,) rad and the (elbow, wrist) ``residuals`` (2,)
    are updated in place (``min_sensitivity2`` = ``min_sensitivity**2``, ``max_step`` rad).
    Returns :data:`NOT_FINITE` (nothing changed) for a NaN/inf reading."""
    for i in range(3):
        for j in range(4):
            if not math.isfinite(quats[i, j]):
                return NOT_FINITE
    r_g = np.empty((3, 3))
    t = np.empty((3, 3))
    rz = np.empty((3, 3))
    for i in range(3):
        quat_matrix_into(quats[i], r_g)
        mat_mul(r_g, r_s_seg[i], t, fused)
        _rot_into(2, math.cos(yaw[i]), math.sin(yaw[i]), rz)
        mat_mul(rz, t, seg[i], fused)
    for k in range(2):  # (proximal, distal, proximal axis, distal axis), as _step
        p, d, ax_p, ax_d = (0, 1, 2, 1) if k == 0 else (1, 2, 0, 2)
        u0, u1, u2 = seg[p, 0, ax_p], seg[p, 1, ax_p], seg[p, 2, ax_p]
        w0, w1, w2 = seg[d, 0, ax_d], seg[d, 1, ax_d], seg[d, 2, ax_d]
        r = u0 * w0 + u1 * w1 + u2 * w2
        # np.cross(e_z, w), its products and differences as numpy forms them
        c0 = 0.0 * w2 - 1.0 * w1
        c1 = 1.0 * w0 - 0.0 * w2
        c2 = 0.0 * w1 - 0.0 * w0
        g = u0 * c0 + u1 * c1 + u2 * c2
        residuals[k] = r
        step = -gain * r * g / (g * g + min_sensitivity2)
        if not math.isnan(step):  # np.clip's scalar rule (NaN kept)
            step = step if step > -max_step else -max_step
            step = step if step < max_step else max_step
        cs, sn = math.cos(step), math.sin(step)
        for j in range(d, 3):  # the distal sensor and everything after it turn together
            yaw[j] += step
            _rot_into(2, cs, sn, rz)
            mat_mul(rz, seg[j], t, fused)
            seg[j, :, :] = t
    return OK


@njit(cache=True, fastmath=False)
def shoulder_frame_into(h: np.ndarray, s: float, yaw: float, out: np.ndarray,
                        fused: bool) -> int:
    """``Retargeting.in_robot_shoulder_frame``: ``out`` (7,) = the human angles ``h`` (7,)
    rad with the shoulder re-read in the frame turned by ``yaw`` (rad) about the trunk's
    vertical, ``Ry(yaw)^T R_sh Ry(yaw)``. Returns :data:`NOT_FINITE` for a NaN/inf angle."""
    for k in range(7):
        if not math.isfinite(h[k]):
            return NOT_FINITE
    for k in range(7):
        out[k] = h[k]
    if yaw == 0.0:
        return OK
    turn = np.empty((3, 3))
    _rot_into(1, math.cos(yaw), math.sin(yaw), turn)
    r = np.empty((3, 3))
    t1 = np.empty((3, 3))
    t2 = np.empty((3, 3))
    _rot_into(2, math.cos(h[0]), math.sin(h[0]), r)
    mat_tmul(turn, r, t1, fused)
    a1 = -s * h[1]
    _rot_into(0, math.cos(a1), math.sin(a1), r)
    mat_mul(t1, r, t2, fused)
    a2 = s * h[2]
    _rot_into(1, math.cos(a2), math.sin(a2), r)
    mat_mul(t2, r, t1, fused)
    mat_mul(t1, turn, t2, fused)
    e = np.empty(3)
    euler_zxy_into(t2, e, 0)
    out[0] = e[0]
    out[1] = -s * e[1]
    out[2] = s * e[2]
    return OK


@njit(cache=True, fastmath=False)
def retarget_into(h: np.ndarray, s: float, yaw: float, src: np.ndarray, sign: np.ndarray,
                  offset: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, margin: float,
                  clamp: bool, q: np.ndarray, clamped: np.ndarray, fused: bool) -> int:
    """``Retargeting``'s absolute mapping: ``q`` (7,) rad = ``sign * h'[src] + offset`` of
    the human angles ``h`` (7,) rad read in the robot's shoulder frame (``h'``); with
    ``clamp``, clipped to ``[q_min + margin, q_max - margin]`` and ``clamped`` set where the
    clip changed it. Returns :data:`NOT_FINITE` for a NaN/inf angle (nothing written)."""
    a = np.empty(7)
    if shoulder_frame_into(h, s, yaw, a, fused) != OK:
        return NOT_FINITE
    for k in range(q.shape[0]):
        v = sign[k] * a[src[k]] + offset[k]
        if clamp:
            lo = q_min[k] + margin
            hi = q_max[k] - margin
            c = v if v > lo else lo  # np.clip's scalar rule: min(max(v, lo), hi)
            c = c if c < hi else hi
            clamped[k] = c != v
            v = c
        q[k] = v
    return OK


def _probe() -> str | None:
    """Which entry order reproduces ``numpy.matmul`` here: "fma", "plain" or None."""
    rng = np.random.default_rng(0x3E3)
    a = rng.normal(size=(16, 3, 3))
    b = rng.normal(size=(16, 3, 3))
    m = rng.normal(size=(3, 3))
    cases = [(a[k], b[k], a[k] @ b[k], False) for k in range(16)]
    cases += [(a[k], b[k], c, True) for k, c in enumerate(np.swapaxes(a, 1, 2) @ b)]
    cases += [(m, b[k], c, False) for k, c in enumerate(m @ b)]
    cases += [(a[k], m, c, False) for k, c in enumerate(a @ m)]
    out = np.empty((3, 3))
    for order in ("fma", "plain"):
        ok = True
        for x, y, want, transposed in cases:
            (mat_tmul if transposed else mat_mul)(x, y, out, order == "fma")
            if not np.array_equal(out, want):
                ok = False
                break
        if ok:
            return order
    return None


MATMUL_ORDER: str | None = _probe()
"""The order of numpy's 3x3 products in this process (see the module docstring)."""
FUSED: bool = MATMUL_ORDER == "fma"
"""The ``fused`` argument of the kernels here (meaningful when :data:`MATMUL_ORDER` is set)."""


_LOADED = False


def load_once() -> None:
    """:func:`warm` once per process (a control loop calls it before its first cycle, so that
    loading the kernels from numba's cache, ~30 ms, is not paid inside a cycle)."""
    global _LOADED
    if not _LOADED:
        warm()
        _LOADED = True


def warm() -> None:
    """Compile (or load) every kernel here on the argument types its callers pass."""
    from tpc_hw.teleop.drift import HeadingDriftObserver
    from tpc_hw.teleop.human_arm import NPoseCalibration
    from tpc_hw.teleop.retarget import Retargeting

    q = np.array([[1.0, 0.0, 0.0, 0.0]] * 3)
    cal = NPoseCalibration.from_npose(q, side="right")
    cal.angles(q)
    HeadingDriftObserver(cal).angles(q)
    for mode in ("absolute", "delta"):
        Retargeting(side="left", mode=mode)(np.full(7, 0.1))
    world_matrices_into(np.zeros(7), 1.0, np.eye(3), np.empty((3, 3, 3)), FUSED)
    shepperd_into(np.eye(3), np.empty(4))
