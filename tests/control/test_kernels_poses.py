"""The float-math fast paths of ``tpc_hw.control.poses`` give the numpy formulas' results."""

from __future__ import annotations

import numpy as np

from tpc_hw.control.poses import (
    align_quat,
    align_quat_numpy,
    normalize_pose,
    normalize_pose_numpy,
    pose_add,
)


def _normalize_ref(pose: np.ndarray) -> np.ndarray:
    return normalize_pose_numpy(np.array(pose, dtype=float, copy=True))


def _align_ref(pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return align_quat_numpy(np.array(pose, dtype=float, copy=True), ref)


def test_pose_helpers_match_the_numpy_formulas_on_random_poses() -> None:
    rng = np.random.default_rng(11)
    flips = 0
    for i in range(2000):
        scale = (1e-13, 1e-6, 1.0, 1e3)[i % 4]  # includes the ~zero quaternion
        a = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, scale, 4)])
        b = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 1, 4)])
        for got, ref in (
            (normalize_pose(a), _normalize_ref(a)),
            (pose_add(a, b), _normalize_ref(a + b)),
            (align_quat(a, b), _align_ref(a, b)),
            (normalize_pose(list(a)), _normalize_ref(a)),
        ):
            assert got.shape == (7,) and got is not a
            assert np.allclose(got, ref, rtol=1e-12, atol=1e-15), (i, got, ref)
        flips += bool(np.dot(a[3:], b[3:]) < 0)
    assert flips > 500  # both hemispheres were exercised
    # non-finite input stays non-finite (never silently a valid pose)
    bad = np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
    assert np.isnan(normalize_pose(bad)[3])
    assert np.isnan(pose_add(bad, np.zeros(7))[3])
