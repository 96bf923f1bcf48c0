"""Compiled (numba) kernel of the loop's predict stage: measured pose, delta_lambda, target.

Per arm and cycle the loop turns the measured hand placement into the 7-D pose (Shepperd's
quaternion of R), brings the GMR prediction of the tau grid into the root frame if the policy
lives in the other hand's frame (002 Sec 3.5), puts the measured quaternion in mu's hemisphere,
takes ``Delta = z - mu`` of the uncorrected pose, scales it to ``lambda_max`` in the metric
``Sigma^-1`` (002 eq 2.4, 2.5) and adds the accumulated correction: ~15 small numpy calls and
a dozen 7-vectors (~30-70 us of interpreter work for a few hundred flops).
:func:`hand_pose_kernel` and :func:`predict_kernel` (and :func:`pose_add_into` for a
correction) do the same operations in the same order
into preallocated outputs (IEEE double, no fast-math); only the dot products sum in a loop
instead of BLAS, so the results agree with the Python reference
(``MultiArmLoop`` with ``use_kernel = False``: ``tpc_hw.control.loop._Lane.predict_reference``)
to rounding (``tests/control/test_predict_kernel.py``).

Scope: the common case, GMR precomputed on the tau grid with its ``Sigma^-1`` (the loop's
default). Without the grid (``precompute_gmr = False``, a failing tau) or with an injected
``delta_lambda`` the reference runs.

Units: positions m, quaternions wxyz (root frame); ``mu`` (7,) and ``sigma_inv`` (7, 7) the
GMR mean and inverse covariance at this tau in the policy's frame; ``ref_pose`` (7,) and
``ref_R`` (3, 3) the measured pose of the reference hand (root frame) when ``has_ref``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from tpc_hw.control.kernel_cache import check_fresh
from tpc_hw.control.mapping_kernel import gemm_nt
from tpc_hw.control.safety_kernel import clamp_correction_kernel
from tpc_hw.robot.kinematics_kernel import chain_pass_pose, hand_pose_kernel

__all__ = ["NOT_FINITE", "OK", "check_predict_kernel", "correction_add_kernel",
           "hand_pose_kernel", "pose_add_into", "predict_kernel", "warm"]

OK = 0
"""Status: ``target`` (and ``pose_now``) are written."""
NOT_FINITE = 1
"""Status: ``lambda^2`` is NaN or inf (a NaN pose or prediction): the loop holds the arm."""


@njit(cache=True, fastmath=False)
def _normalize_into(v: np.ndarray, out: np.ndarray) -> None:
    """``out`` = ``v`` with a unit quaternion (identity if ~0), as ``poses.normalize_pose``."""
    w, a, b, c = v[3], v[4], v[5], v[6]
    n = math.sqrt(w * w + a * a + b * b + c * c)
    out[0] = v[0]
    out[1] = v[1]
    out[2] = v[2]
    if n < 1e-12:
        out[3], out[4], out[5], out[6] = 1.0, 0.0, 0.0, 0.0
    else:
        out[3], out[4], out[5], out[6] = w / n, a / n, b / n, c / n


@njit(cache=True, fastmath=False)
def pose_add_into(pose: np.ndarray, inc: np.ndarray, work: np.ndarray, out: np.ndarray) -> None:
    """``out`` = ``pose + inc`` with the quaternion renormalised (``poses.pose_add``); ``out``
    may be ``pose``; ``work`` (7,) scratch."""
    for i in range(7):
        work[i] = pose[i] + inc[i]
    _normalize_into(work, out)


@njit(cache=True, fastmath=False)
def correction_add_kernel(eps: np.ndarray, max_m: float, max_quat: float, delta: np.ndarray,
                          target: np.ndarray, work: np.ndarray, out: np.ndarray) -> int:
    """One correction of the loop in one call: ``out`` = the clamped ``eps``
    (:func:`~tpc_hw.control.safety_kernel.clamp_correction_kernel`, the safety layer's bound
    on one ``delta_eps``), ``delta += out``, ``target = pose_add(target, out)`` in place
    (``work`` (7,) scratch); the clamp's status (0, clamped, bad)."""
    st = clamp_correction_kernel(eps, max_m, max_quat, out)
    for i in range(7):
        delta[i] += out[i]
    pose_add_into(target, out, work, target)
    return st


@njit(cache=True, fastmath=False)
def predict_kernel(
    pose_now: np.ndarray,
    mu_in: np.ndarray,
    sigma_inv_in: np.ndarray,
    use_dl: bool,
    delta: np.ndarray,
    lambda_max: float,
    has_ref: bool,
    ref_pose: np.ndarray,
    ref_R: np.ndarray,
    hemi: np.ndarray,
    work: np.ndarray,
    target: np.ndarray,
) -> int:
    """``target`` (7,) = GMR + delta_lambda + delta (root frame), as ``_Lane.predict``.

    ``pose_now`` (7,) is put into mu's quaternion hemisphere in place. ``use_dl``: add
    delta_lambda (off when following the mean). ``work`` (4, 7) scratch (preallocated by the
    caller): rows ``mu`` (root frame), ``Delta``, the uncorrected pose, ``zhat``. Returns
    :data:`OK` or :data:`NOT_FINITE`.
    """
    mu = work[0]
    d = work[1]
    unc = work[2]
    zhat = work[3]
    si = sigma_inv_in
    if has_ref:
        # mu' = (R p + t, q_F * q), Sigma'^-1 = J Sigma^-1 J^T, J = blockdiag(R, L(q_F))
        fw, fx, fy, fz = ref_pose[3], ref_pose[4], ref_pose[5], ref_pose[6]
        Jm = np.zeros((7, 7))
        for i in range(3):
            for k in range(3):
                Jm[i, k] = ref_R[i, k]
        Jm[3, 3], Jm[3, 4], Jm[3, 5], Jm[3, 6] = fw, -fx, -fy, -fz
        Jm[4, 3], Jm[4, 4], Jm[4, 5], Jm[4, 6] = fx, fw, -fz, fy
        Jm[5, 3], Jm[5, 4], Jm[5, 5], Jm[5, 6] = fy, fz, fw, -fx
        Jm[6, 3], Jm[6, 4], Jm[6, 5], Jm[6, 6] = fz, -fy, fx, fw
        for i in range(3):
            acc = 0.0
            for k in range(3):
                acc += ref_R[i, k] * mu_in[k]
            mu[i] = acc + ref_pose[i]
        for i in range(3, 7):
            acc = 0.0
            for k in range(3, 7):
                acc += Jm[i, k] * mu_in[k]
            mu[i] = acc
        if use_dl:
            tmp = np.empty((7, 7))
            gemm_nt(Jm, sigma_inv_in.T, tmp)  # J Sigma^-1
            si = np.empty((7, 7))
            gemm_nt(tmp, Jm, si)  # (J Sigma^-1) J^T
        # one hemisphere along the run: the previous cycle's (the accumulated correction's
        # quaternion part was added in it), qw >= 0 on the first cycle (hemi all zero)
        dot = mu[3] * hemi[0] + mu[4] * hemi[1] + mu[5] * hemi[2] + mu[6] * hemi[3]
        first = hemi[0] == 0.0 and hemi[1] == 0.0 and hemi[2] == 0.0 and hemi[3] == 0.0
        if (mu[3] < 0.0) if first else (dot < 0.0):
            for i in range(3, 7):
                mu[i] = -mu[i]
            if use_dl:
                for i in range(7):
                    for k in range(7):
                        if (i < 3) != (k < 3):
                            si[i, k] = -si[i, k]
        for i in range(4):
            hemi[i] = mu[3 + i]
    else:
        for i in range(7):
            mu[i] = mu_in[i]
    # the measured quaternion in mu's hemisphere
    if (pose_now[3] * mu[3] + pose_now[4] * mu[4] + pose_now[5] * mu[5]
            + pose_now[6] * mu[6]) < 0.0:
        for i in range(3, 7):
            pose_now[i] = -pose_now[i]
    if use_dl:
        # Delta is measured on the pose without the accumulated correction (the arm carries it)
        for i in range(7):
            d[i] = pose_now[i] - delta[i]
        _normalize_into(d, unc)
        if unc[3] * mu[3] + unc[4] * mu[4] + unc[5] * mu[5] + unc[6] * mu[6] < 0.0:
            for i in range(3):
                d[i] = unc[i] - mu[i]
            for i in range(3, 7):
                d[i] = -unc[i] - mu[i]
        else:
            for i in range(7):
                d[i] = unc[i] - mu[i]
        lam2 = 0.0
        for i in range(7):
            acc = 0.0
            for k in range(7):
                acc += d[k] * si[k, i]
            lam2 += acc * d[i]
        if not math.isfinite(lam2):
            return NOT_FINITE
        lam = math.sqrt(max(lam2, 0.0))
        f = 1.0 if lam <= lambda_max else lambda_max / lam
        for i in range(7):
            zhat[i] = mu[i] + (d[i] if lam <= lambda_max else d[i] * f)
    else:
        for i in range(7):
            zhat[i] = mu[i]
    for i in range(7):
        d[i] = zhat[i] + delta[i]
    _normalize_into(d, target)
    return OK


def warm() -> None:
    """Compile (or load from numba's cache) the loop's predict-stage kernels once per
    process (the kinematics pass with the hand pose, the prediction, the correction add)."""
    if _WARM:
        return
    pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    hand_pose_kernel(np.zeros(3), np.eye(3), np.empty(7))
    chain = np.zeros((3, 6, 3))  # one joint, the hand and the wrist frame
    chain[:, :3] = np.eye(3)
    chain[0, 4, 0] = 1.0
    chain_pass_pose(chain, np.zeros(1), np.empty(3), np.empty((3, 3)), np.zeros((6, 7)),
                    np.empty((3, 3)), np.empty(7))
    predict_kernel(pose, pose.copy(), np.eye(7), True, np.zeros(7), 1.0, True, pose.copy(),
                   np.eye(3), np.zeros(4), np.empty((4, 7)), np.empty(7))
    pose_add_into(pose, np.zeros(7), np.empty(7), np.empty(7))
    correction_add_kernel(np.zeros(7), 1.0, 1.0, np.zeros(7), pose.copy(), np.empty(7),
                          np.empty(7))
    check_predict_kernel()  # a cached copy of an older gemm_nt / clamp is recompiled
    _WARM.append(True)


def _check_case() -> tuple[Any, ...]:
    """A fixed :func:`predict_kernel` input that runs every branch that calls another module's
    kernel (a relative policy with delta_lambda: ``gemm_nt``) and the scaling to lambda_max."""
    rng = np.random.default_rng(15)

    def pose() -> np.ndarray:
        p = rng.normal(size=7)
        p[3:] /= np.linalg.norm(p[3:])
        return p

    a = rng.normal(size=(7, 7))
    ref = pose()
    ref[3] = -abs(ref[3])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return (pose(), pose(), a @ a.T + np.eye(7), True, 0.01 * rng.normal(size=7), 0.05, True,
            ref, np.ascontiguousarray(R), np.zeros(4), np.empty((4, 7)), np.empty(7))


def check_predict_kernel() -> bool:
    """Make sure the cached :func:`predict_kernel` and :func:`correction_add_kernel` run
    today's ``mapping_kernel.gemm_nt`` and ``safety_kernel.clamp_correction_kernel`` (numba's
    cache sees only this file; :func:`tpc_hw.control.kernel_cache.check_fresh`); whether it
    recompiled a stale copy."""
    a = check_fresh(predict_kernel, _check_case)
    b = check_fresh(correction_add_kernel, _add_case)
    return a or b


def _add_case() -> tuple[Any, ...]:
    """A fixed :func:`correction_add_kernel` input whose both parts are clamped."""
    eps = np.array([0.03, -0.02, 0.01, 0.04, -0.03, 0.02, 0.05])
    target = np.array([0.1, 0.2, 0.3, 0.5, -0.5, 0.5, -0.5])
    return (eps, 0.02, 0.05, np.full(7, 0.01), target, np.empty(7), np.empty(7))


_WARM: list[bool] = []
