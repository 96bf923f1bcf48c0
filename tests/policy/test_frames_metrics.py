"""Frames (root, object, other hand) and the evaluation metrics of 002 Ch. 3."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.policy import metrics
from tpc_hw.policy.errors import PolicyError
from tpc_hw.policy.frames import (
    dataset_in_frame,
    dataset_relative_to,
    gmm_in_frame,
    policy_in_frame,
    pose_from_frame,
    pose_in_frame,
    prediction_to_root,
    quat_mul,
)
from tpc_hw.policy.gmm import fit_gmm
from tpc_hw.policy.gmr import gmr
from tpc_hw.policy.tpc import derive

from .conftest import make_demos

OBJECT = np.r_[-0.3, 0.12, 0.05, Rotation.from_rotvec([0.3, -0.2, 1.1]).as_quat(scalar_first=True)]


def test_pose_in_frame_matches_homogeneous_transforms():
    rng = np.random.default_rng(0)
    quats = Rotation.random(6, rng=1).as_quat(scalar_first=True)
    poses = np.hstack([rng.normal(size=(6, 3)), quats])
    rel = pose_in_frame(poses, OBJECT)
    T_f = np.eye(4)
    T_f[:3, :3] = Rotation.from_quat(OBJECT[3:], scalar_first=True).as_matrix()
    T_f[:3, 3] = OBJECT[:3]
    for p, r in zip(poses, rel, strict=True):
        T_p = np.eye(4)
        T_p[:3, :3] = Rotation.from_quat(p[3:], scalar_first=True).as_matrix()
        T_p[:3, 3] = p[:3]
        T_r = np.linalg.inv(T_f) @ T_p
        np.testing.assert_allclose(r[:3], T_r[:3, 3], atol=1e-12)
        np.testing.assert_allclose(Rotation.from_quat(r[3:], scalar_first=True).as_matrix(),
                                   T_r[:3, :3], atol=1e-12)
    np.testing.assert_allclose(pose_from_frame(rel, OBJECT), poses, atol=1e-12)
    q = Rotation.random(2, rng=3).as_quat(scalar_first=True)
    np.testing.assert_allclose(
        Rotation.from_quat(quat_mul(q[0], q[1]), scalar_first=True).as_matrix(),
        Rotation.from_quat(q[0], scalar_first=True).as_matrix()
        @ Rotation.from_quat(q[1], scalar_first=True).as_matrix(), atol=1e-12)


def test_policy_in_an_object_frame_predicts_the_same_motion(dataset):
    g = fit_gmm(dataset.points, dataset.weights, 5)
    obj_ds = dataset_in_frame(dataset, OBJECT, "object:cylinder")
    assert obj_ds.frame == "object:cylinder"
    # exact re-expression of the model == the model of the re-expressed data
    g_obj = gmm_in_frame(g, OBJECT)
    g_fit = fit_gmm(obj_ds.points, obj_ds.weights, 5)
    np.testing.assert_allclose(g_obj.means, g_fit.means, atol=1e-8)
    np.testing.assert_allclose(g_obj.covariances, g_fit.covariances, atol=1e-10)
    for tau in (0.0, 0.4, 1.0):
        m_root, c_root = gmr(g, tau)
        m_back, c_back = prediction_to_root(*gmr(g_obj, tau), OBJECT)
        np.testing.assert_allclose(m_back, m_root, atol=1e-10)
        np.testing.assert_allclose(c_back, c_root, atol=1e-14)
    pol = derive(dataset, k_range=[4])
    pol_obj = policy_in_frame(pol, OBJECT, "object:cylinder")
    assert pol_obj.frame == "object:cylinder" and pol.frame == "root"
    m_obj, _ = pol_obj.predict(0.5)
    np.testing.assert_allclose(pose_from_frame(m_obj, OBJECT), pol.predict(0.5)[0], atol=1e-12)
    assert derive(obj_ds, k_range=[4]).frame == "object:cylinder"


def test_left_hand_relative_to_the_right_hand():
    right = make_demos(3, 60, seed=1)
    left = [d.copy() for d in make_demos(3, 60, seed=2)]
    from tpc_hw.policy.dataset import Dataset
    ds_r = Dataset.from_demonstrations(right, n_points=30)
    ds_l = Dataset.from_demonstrations(left, n_points=30, arm="left")
    rel = dataset_relative_to(ds_l, ds_r)
    assert rel.frame == "hand:right" and rel.arm == "left"
    back = pose_from_frame(rel.points[:, 1:], ds_r.points[:, 1:])
    back[:, 3:] *= np.sign(np.sum(back[:, 3:] * ds_l.points[:, 4:], axis=1))[:, None]
    np.testing.assert_allclose(back, ds_l.points[:, 1:], atol=1e-12)
    with pytest.raises(PolicyError, match="no row"):
        dataset_relative_to(ds_l, ds_r.subset(ds_r.tau_index < 20))


# ---------------------------------------------------------------------- metrics
def test_normalised_covariance_and_ellipsoid_level():
    S = np.diag([4e-4, 1e-4, 1e-4, 1e-6, 4e-6, 4e-6, 1e-6])
    nc = metrics.normalised_covariance(S)
    assert nc["position"] == pytest.approx((4e-4 * 1e-4 * 1e-4) ** (1 / 6))
    assert nc["orientation"] == pytest.approx((16e-24) ** (1 / 8))
    assert nc["full"] == pytest.approx(np.prod(np.diag(S)) ** (1 / 14))
    assert metrics.ellipsoid_level(S) == pytest.approx(2e-2 / 1e-2)
    assert metrics.ellipsoid_level(np.eye(7)) == pytest.approx(1.0)
    batch = metrics.normalised_covariance(np.stack([S, 4 * S]))
    np.testing.assert_allclose(batch["full"], [nc["full"], 2 * nc["full"]])


def test_test_set_S_spans_the_final_envelope(policy):
    S = metrics.test_set_S(policy, seed=3)
    assert S.shape == (21, 7)
    mu, sigma = policy.predict(policy.duration_s)
    std = np.sqrt(np.diag(sigma))
    np.testing.assert_allclose(S[metrics.S_MEAN], mu)
    for d in range(3):               # position extremums: exactly one std along one axis
        for row, sign in ((1 + 2 * d, 1), (2 + 2 * d, -1)):
            expect = mu[:3].copy()
            expect[d] += sign * std[d]
            np.testing.assert_allclose(S[row, :3], expect)
    assert np.all(np.abs(S[metrics.S_ORIENTATION, :3] - mu[:3]) < 1e-15)
    rand = S[metrics.S_RANDOM, :3] - mu[:3]
    maha = np.einsum("ni,ij,nj->n", rand, np.linalg.inv(sigma[:3, :3]), rand)
    assert np.all(maha <= 1.0 + 1e-9)
    np.testing.assert_allclose(np.linalg.norm(S[:, 3:], axis=1), 1.0)
    assert not np.allclose(S, metrics.test_set_S(policy, seed=4))


def test_execution_length():
    t = np.linspace(0, 1, 11)
    zero = np.zeros_like(t)
    line = np.column_stack([t * 0.3, t * 0.4, zero, zero + 1.0, zero, zero, zero])
    assert metrics.execution_length(line) == pytest.approx(0.5)
    detour = line.copy()
    detour[5, 2] = 0.1
    assert metrics.relative_execution_length(line, detour) < 1.0
