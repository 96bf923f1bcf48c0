"""Evaluation metrics of 002 Ch. 3: covariance size, ellipsoid level, the test set S, length.

- Normalised covariance |S|^(1/(2n)) of an n x n covariance: the geometric-mean standard
  deviation, for the full 7x7 GMR covariance, its position block (3x3, m) and its orientation
  block (4x4, quaternion units). Computed through log-determinants.
- Ellipsoid level l1 / sqrt(l2 l3) with l1 >= l2 >= l3 the semi-axes (square roots of the
  eigenvalues) of the position block: 1 for a sphere, large for a cigar.
- Test set S (21 poses) on a policy's final covariance envelope: the final mean pose, the 14
  extremums (mean +- one standard deviation along one of the 7 dimensions, the others at the
  mean) and 6 random poses inside the one-sigma envelope. Quaternions are renormalised so that
  every pose of S is a valid robot target. S_p are rows 1..6 (position extremums), S_o rows
  7..14 (orientation extremums).
- Execution length: path length of the positions (m); relative to a reference execution it is
  the fraction reported in 002 Table 2.3.
"""

from __future__ import annotations

import numpy as np

from tpc_hw.policy.errors import PolicyError
from tpc_hw.policy.tpc import Policy

#: Rows of :func:`test_set_S`: the mean, the position and orientation extremums, the random ones.
S_MEAN = 0
S_POSITION = slice(1, 7)
S_ORIENTATION = slice(7, 15)
S_RANDOM = slice(15, 21)


def _norm_cov(sigma: np.ndarray) -> np.ndarray:
    n = sigma.shape[-1]
    sign, logdet = np.linalg.slogdet(sigma)
    if np.any(sign <= 0):
        raise PolicyError("covariance not positive definite")
    return np.exp(logdet / (2.0 * n))


def normalised_covariance(sigma: np.ndarray) -> dict[str, np.ndarray | float]:
    """|S|^(1/(2n)) of the full (7x7), position (3x3) and orientation (4x4) blocks.

    ``sigma`` is (7,7) or (T,7,7); values are floats or (T,) arrays.
    """
    sigma = np.asarray(sigma, dtype=float)
    if sigma.shape[-2:] != (7, 7):
        raise PolicyError(f"expected (..., 7, 7) covariances, got {sigma.shape}")
    out = {"full": _norm_cov(sigma), "position": _norm_cov(sigma[..., :3, :3]),
           "orientation": _norm_cov(sigma[..., 3:, 3:])}
    return {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}


def ellipsoid_level(sigma: np.ndarray) -> float | np.ndarray:
    """l1 / sqrt(l2 l3) of the position block of (7,7) or (T,7,7) covariances (or (3,3))."""
    sigma = np.asarray(sigma, dtype=float)
    pos = sigma[..., :3, :3]
    ev = np.linalg.eigvalsh(pos)                  # ascending: l3^2, l2^2, l1^2
    if np.any(ev <= 0):
        raise PolicyError("position covariance not positive definite")
    axes = np.sqrt(ev)
    lvl = axes[..., 2] / np.sqrt(axes[..., 1] * axes[..., 0])
    return float(lvl) if np.ndim(lvl) == 0 else lvl


def test_set_S(policy: Policy, seed: int = 0) -> np.ndarray:
    """The 21 test poses (21,7) on the policy's final envelope (GMR at tau = duration_s)."""
    mu, sigma = policy.predict(policy.duration_s)
    std = np.sqrt(np.diag(sigma))
    poses = [mu.copy()]
    for d in range(7):
        for sign in (1.0, -1.0):
            p = mu.copy()
            p[d] += sign * std[d]
            poses.append(p)
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(sigma)
    for _ in range(6):
        u = rng.standard_normal(7)
        u *= rng.uniform() ** (1.0 / 7.0) / np.linalg.norm(u)   # uniform in the unit ball
        poses.append(mu + L @ u)
    S = np.array(poses)
    S[:, 3:] /= np.linalg.norm(S[:, 3:], axis=1, keepdims=True)
    return S


def execution_length(poses: np.ndarray) -> float:
    """Path length (m) of an execution's positions, poses (T,7) or positions (T,3)."""
    p = np.asarray(poses, dtype=float)[:, :3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def relative_execution_length(poses: np.ndarray, reference_poses: np.ndarray) -> float:
    """Length of an execution as a fraction of a reference one (002 Table 2.3: plain GMR's)."""
    ref = execution_length(reference_poses)
    if ref <= 0.0:
        raise PolicyError("reference execution has zero length")
    return execution_length(poses) / ref
