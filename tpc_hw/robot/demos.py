"""Synthetic reaching demonstrations of one arm, for tests and benchmarks without a teacher.

Each demonstration moves the joints from ``q0`` to ``q0 + REACH + noise`` along a quintic
smoothstep ``s(t) = 10 t^3 - 15 t^4 + 6 t^5`` (zero velocity and acceleration at both ends),
reaching the end at ``end_frac`` of the duration and holding it after; the rows are
``[tau (s), hand pose (7,) = f(q(tau))]`` (m, wxyz, root frame) through the arm's forward
kinematics, the format of :meth:`tpc_hw.policy.dataset.Dataset.from_demonstrations`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

REACH_DEG: tuple[float, ...] = (-25.0, 5.0, 10.0, 30.0, 10.0, 5.0, 5.0)
"""Joint displacement of the reach (deg), from the reaching posture forward and up."""


class ForwardKinematics(Protocol):
    def fk(self, q: np.ndarray) -> np.ndarray: ...


def reaching_demos(
    model: ForwardKinematics,
    q0: Sequence[float],
    duration_s: float,
    *,
    n_demos: int,
    n_samples: int,
    noise_deg: float,
    end_frac: float,
    seed: int = 0,
) -> list[np.ndarray]:
    """``n_demos`` demonstrations (``n_samples``, 8) of the reach from ``q0`` (rad), each end
    perturbed by normal noise of ``noise_deg`` per joint (``seed`` for the generator)."""
    rng = np.random.default_rng(seed)
    q0 = np.asarray(q0, dtype=float)
    demos = []
    for _ in range(n_demos):
        q1 = q0 + np.radians(REACH_DEG) + np.radians(rng.normal(0, noise_deg, 7))
        taus = np.linspace(0.0, duration_s, n_samples)
        s = np.clip(taus / (end_frac * duration_s), 0, 1)
        s = s**3 * (10 - 15 * s + 6 * s * s)
        rows = [np.r_[t, model.fk(q0 + (q1 - q0) * si)] for t, si in zip(taus, s, strict=True)]
        demos.append(np.array(rows))
    return demos
