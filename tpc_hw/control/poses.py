"""Small helpers for the 7-D pose vectors of the papers.

A pose is ``[x, y, z, qw, qx, qy, qz]``: position in m in the robot root frame (``root_link``),
orientation as a unit quaternion wxyz. The TPC policy treats the pose as a plain 7-vector (the
GMM is fitted on it), so increments are added component-wise and the quaternion is renormalised
afterwards (tpc_algorithm.md, GMR). Quaternions are kept in the hemisphere of a reference so that
``q`` and ``-q`` (the same rotation) never produce a large difference.
"""

from __future__ import annotations

import math

import numpy as np

POSE_DIM = 7


def normalize_pose(pose: np.ndarray) -> np.ndarray:
    """A copy of ``pose`` with a unit quaternion (identity if the quaternion part is ~0)."""
    out = np.array(pose, dtype=float, copy=True)
    if out.shape == (7,):  # the per-cycle case in float math: a few us less than numpy's
        x, y, z, w, a, b, c = out.tolist()
        n = math.sqrt(w * w + a * a + b * b + c * c)
        if n < 1e-12:
            return np.array([x, y, z, 1.0, 0.0, 0.0, 0.0])
        return np.array([x, y, z, w / n, a / n, b / n, c / n])
    return normalize_pose_numpy(out)


def normalize_pose_numpy(out: np.ndarray) -> np.ndarray:
    """The numpy formula of :func:`normalize_pose`, in place on ``out`` (returned): the
    reference of its float fast path."""
    qv = out[3:7]
    n = math.sqrt(float(qv @ qv))
    if n < 1e-12:
        out[3:7] = (1.0, 0.0, 0.0, 0.0)
    else:
        out[3:7] /= n
    return out


def align_quat(pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``pose`` with its quaternion flipped, if needed, into the hemisphere of ``ref``'s."""
    out = np.array(pose, dtype=float, copy=True)
    if out.shape == (7,):  # the per-cycle case in float math
        x, y, z, w, a, b, c = out.tolist()
        rw, ra, rb, rc = np.asarray(ref, dtype=float)[3:7].tolist()
        if w * rw + a * ra + b * rb + c * rc < 0.0:
            return np.array([x, y, z, -w, -a, -b, -c])
        return out
    return align_quat_numpy(out, ref)


def align_quat_numpy(out: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The numpy formula of :func:`align_quat`, in place on ``out`` (returned)."""
    if float(np.dot(out[3:7], ref[3:7])) < 0.0:
        out[3:7] = -out[3:7]
    return out


def pose_add(pose: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """``pose + increment`` component-wise, quaternion renormalised."""
    a = np.asarray(pose, dtype=float)
    b = np.asarray(increment, dtype=float)
    if a.shape == (7,) and b.shape == (7,):  # the per-cycle case in float math
        x, y, z, w, qa, qb, qc = [u + v for u, v in zip(a.tolist(), b.tolist(), strict=True)]
        n = math.sqrt(w * w + qa * qa + qb * qb + qc * qc)
        if n < 1e-12:
            return np.array([x, y, z, 1.0, 0.0, 0.0, 0.0])
        return np.array([x, y, z, w / n, qa / n, qb / n, qc / n])
    return normalize_pose(a + b)


def pose_sub(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` component-wise after aligning ``a``'s quaternion to ``b``'s hemisphere."""
    return align_quat(a, b) - np.asarray(b, dtype=float)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz (4,) of the rotation matrix ``R`` (3, 3), Shepperd's method.

    Written out (rather than scipy's ``Rotation``) because it runs every control cycle and the
    scalar form is several times faster for one matrix.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
