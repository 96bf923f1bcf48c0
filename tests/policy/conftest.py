"""Synthetic demonstrations of a reaching motion: [tau s, x y z m, qw qx qy qz]."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.policy.dataset import Dataset


def make_demos(n_demos: int = 5, n_samples: int = 200, seed: int = 0,
               duration_s: float = 1.0) -> list[np.ndarray]:
    """Demonstrations with smooth position and orientation profiles and a little noise."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n_demos):
        t = np.linspace(0.0, 1.0, n_samples)
        a = 1.0 + 0.1 * rng.standard_normal(3)
        ph = 0.2 * rng.standard_normal(3)
        pos = np.stack([
            -0.25 + 0.10 * a[0] * np.sin(np.pi * t + ph[0]),
            0.15 + 0.08 * a[1] * np.cos(np.pi * t + ph[1]),
            0.05 + 0.10 * a[2] * t ** 2,
        ], axis=1) + 0.002 * rng.standard_normal((n_samples, 3))
        rv = np.stack([0.4 * np.sin(np.pi * t + ph[0]), 0.3 * a[1] * t,
                       0.2 * np.cos(np.pi * t + ph[2])], axis=1)
        rv += 0.01 * rng.standard_normal((n_samples, 3))
        q = Rotation.from_rotvec(rv).as_quat(scalar_first=True)
        demos.append(np.hstack([t[:, None] * duration_s, pos, q]))
    return demos


@pytest.fixture(scope="session")
def demos() -> list[np.ndarray]:
    return make_demos()


@pytest.fixture(scope="session")
def dataset(demos) -> Dataset:
    return Dataset.from_demonstrations(demos, n_points=100)


@pytest.fixture(scope="session")
def policy(dataset):
    from tpc_hw.policy.tpc import derive
    return derive(dataset, k_range=range(3, 7))
