"""Policy, delta_lambda, refinement, reuse, mirroring."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.policy.dataset import Dataset, Source
from tpc_hw.policy.errors import PolicyError, ReuseRefusedError
from tpc_hw.policy.tpc import (
    Execution,
    Policy,
    delta_lambda,
    derive,
    deviation,
    mirror_dataset,
    mirror_policy,
    refine,
    refinement_weights,
    reuse,
    target_pose,
)

FAST = {"k_range": range(4, 6)}


def run_mean(policy: Policy, offset: np.ndarray | None = None, start: float = 0.6,
             followed_mean: bool = True, n: int = 120) -> Execution:
    """An execution along the GMR mean, corrected by a growing offset from ``start`` (fraction)."""
    taus = np.linspace(0.0, policy.duration_s, n)
    mu, _ = policy.predict_batch(taus)
    frac = np.clip((taus / policy.duration_s - start) / (1 - start), 0, 1)[:, None]
    deltas = np.zeros((n, 7)) if offset is None else frac * offset
    poses = mu + deltas
    poses[:, 3:] /= np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
    corrected = (frac[:, 0] > 0) & (frac[:, 0] < 1) & (offset is not None)
    return Execution(taus, poses, deltas, corrected=corrected, followed_mean=followed_mean)


# ---------------------------------------------------------------------- policy
def test_policy_predicts_clamped_and_round_trips(tmp_path, policy):
    assert policy.frame == "root" and policy.arm == "right"
    assert policy.duration_s == pytest.approx(1.0)
    m_end, c_end = policy.predict(policy.duration_s)
    m_late, c_late = policy.predict(policy.duration_s + 5.0)
    np.testing.assert_array_equal(m_end, m_late)
    np.testing.assert_array_equal(c_end, c_late)
    path = tmp_path / "pi.npz"
    policy.save(path)
    back = Policy.load(path)
    taus = np.linspace(0, 1, 11)
    for a, b in zip(policy.predict_batch(taus), back.predict_batch(taus), strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.gmm.bic_scores == policy.gmm.bic_scores
    assert back.n_components == policy.n_components


# ---------------------------------------------------------------------- delta_lambda
def test_delta_lambda_inside_the_envelope_keeps_the_pose(policy):
    mu, S = policy.predict(0.5)
    z = mu + np.linalg.cholesky(S) @ np.r_[1.0, 0.5, 0, 0, 0, 0, 0]       # lambda ~ 1.1
    d = delta_lambda(mu, S, z)
    np.testing.assert_allclose(mu + d, z, atol=1e-15)


def test_delta_lambda_projects_far_poses_onto_lambda_max(policy):
    mu, S = policy.predict(0.2)
    z = mu.copy()
    z[:3] += [0.2, -0.1, 0.05]                # 20 cm away: many standard deviations
    d = delta_lambda(mu, S, z, lambda_max=2.0)
    _, lam = deviation(mu, S, mu + d)
    assert lam == pytest.approx(2.0)
    np.testing.assert_allclose(d / np.linalg.norm(d), (z - mu) / np.linalg.norm(z - mu))
    np.testing.assert_array_equal(delta_lambda(mu, S, z, lambda_max=0.0), np.zeros(7))
    with pytest.raises(PolicyError):
        delta_lambda(mu, S, z, lambda_max=-1.0)


def test_nan_inputs_are_refused(policy):
    mu, S = policy.predict(0.3)
    with pytest.raises(PolicyError, match="NaN"):
        policy.predict(float("nan"))
    with pytest.raises(PolicyError, match="NaN"):
        policy.predict_batch(np.array([0.1, np.nan]))
    with pytest.raises(PolicyError, match="NaN"):
        delta_lambda(mu, S, np.r_[np.nan, mu[1:]])


def test_delta_lambda_ignores_the_quaternion_sign(policy):
    mu, S = policy.predict(0.7)
    z = mu.copy()
    z[0] += 1e-3
    flipped = np.r_[z[:3], -z[3:]]
    np.testing.assert_allclose(delta_lambda(mu, S, flipped), delta_lambda(mu, S, z))
    zh = target_pose(mu, S, flipped)
    assert np.linalg.norm(zh[3:]) == pytest.approx(1.0)


# ---------------------------------------------------------------------- refinement
def test_refinement_weights_follow_the_covariance_envelope(policy):
    taus = np.linspace(0, 1, 50)
    wc = refinement_weights(policy, taus)
    assert np.all((wc >= 0.5) & (wc < 1.0))
    logdet = np.linalg.slogdet(policy.predict_batch(taus)[1])[1]
    # narrow envelope -> heavy corrected weight (eq 2.1): ordering is the inverse of |S|
    assert np.all(np.diff(wc[np.argsort(logdet)]) <= 1e-12)
    assert wc.min() == pytest.approx(0.5, abs=0.02)


def test_refine_wc_pulls_the_policy_toward_the_correction(policy, dataset):
    offset = np.r_[0.03, 0.0, -0.02, 0, 0, 0, 0]
    ex = run_mean(policy, offset, followed_mean=False)
    new_pi, new_ds = refine(policy, dataset, ex, **FAST)
    assert len(new_ds) == len(dataset) + dataset.n_points
    c = new_ds.is_correction
    assert c.sum() == dataset.n_points and new_ds.sources[-1].technique == "touchpad_correction"
    wc = refinement_weights(policy, new_ds.points[c, 0])
    np.testing.assert_allclose(new_ds.weights[c], wc)
    np.testing.assert_allclose(new_ds.weights[~c], 1 - refinement_weights(
        policy, new_ds.points[~c, 0]))
    before, _ = policy.predict(1.0)
    after, _ = new_pi.predict(1.0)
    moved = (after - before)[:3] @ offset[:3] / np.linalg.norm(offset[:3])
    assert 0.3 * np.linalg.norm(offset[:3]) < moved < np.linalg.norm(offset[:3]) + 1e-3
    # the input policy and dataset are untouched
    np.testing.assert_array_equal(policy.predict(1.0)[0], before)
    assert len(dataset) == 5 * dataset.n_points


def test_refine_heaviside_updates_the_global_weight(policy, dataset):
    ex = run_mean(policy, np.r_[0.02, 0, 0, 0, 0, 0, 0], start=0.5, followed_mean=False)
    pi1, ds1 = refine(policy, dataset, ex, scheme="heaviside", **FAST)
    j_c = int(np.argmax(ds1.global_weight > 0))
    assert ds1.n_corrected == 1
    np.testing.assert_array_equal(ds1.global_weight, (np.arange(ds1.n_points) >= j_c) * 1.0)
    assert abs(j_c - 0.5 * (ds1.n_points - 1)) <= 2
    n_d, n_c = (~ds1.is_correction).sum(), ds1.is_correction.sum()
    wb = ds1.global_weight[ds1.tau_index]
    expect = np.where(ds1.is_correction, n_d / (n_d + n_c) * wb, n_c / (n_d + n_c) * (1 - wb))
    np.testing.assert_allclose(ds1.weights, expect)
    # a second correction from the start: wbar averages (N_s = 1)
    ex2 = run_mean(pi1, np.r_[0.0, 0.01, 0, 0, 0, 0, 0], start=0.0, followed_mean=False)
    ex2.corrected[0] = True
    _, ds2 = refine(pi1, ds1, ex2, scheme="heaviside", **FAST)
    np.testing.assert_allclose(ds2.global_weight, (1.0 + ds1.global_weight) / 2)
    assert ds2.n_corrected == 2


def test_refine_needs_a_correction(policy, dataset):
    with pytest.raises(PolicyError, match="no correction"):
        refine(policy, dataset, run_mean(policy), **FAST)
    with pytest.raises(PolicyError, match="scheme"):
        refine(policy, dataset, run_mean(policy, np.ones(7) * 1e-3), scheme="x", **FAST)


# ---------------------------------------------------------------------- reuse
def test_reuse_shifts_each_time_slice_by_the_accumulated_correction(policy, dataset):
    offset = np.r_[0.0, 0.05, 0.01, 0, 0, 0, 0]
    ex = run_mean(policy, offset, start=0.0, n=dataset.n_points)
    frozen_pts = dataset.points.copy()
    frozen_mean = policy.predict(0.8)[0].copy()
    new_pi, new_ds = reuse(policy, dataset, ex, task="cylinder", **FAST)
    # D_s at index j moved by delta_j, positions exactly
    for j in (0, 30, 99):
        rows = dataset.at_tau_index(j)
        np.testing.assert_allclose(new_ds.points[rows, 1:4] - dataset.points[rows, 1:4],
                                   np.broadcast_to(ex.deltas[j, :3], (len(rows), 3)), atol=1e-12)
    moved = new_ds.tau_index > 0
    assert {s.technique for s, m in zip(new_ds.sources, moved, strict=True) if m} == {"reuse"}
    assert {s.task for s, m in zip(new_ds.sources, moved, strict=True) if m} == {"cylinder"}
    # the new policy follows the shifted data; the original is unchanged
    m_new, _ = new_pi.predict(1.0)
    np.testing.assert_allclose(m_new[:3] - policy.predict(1.0)[0][:3], offset[:3], atol=3e-3)
    np.testing.assert_array_equal(dataset.points, frozen_pts)
    np.testing.assert_array_equal(policy.predict(0.8)[0], frozen_mean)


def test_reuse_refuses_an_execution_off_the_mean(policy, dataset):
    ex = run_mean(policy, np.r_[0.01, 0, 0, 0, 0, 0, 0], followed_mean=False)
    with pytest.raises(ReuseRefusedError, match="regression mean"):
        reuse(policy, dataset, ex, **FAST)


# ---------------------------------------------------------------------- mirroring
@pytest.mark.parametrize("hand_frame, flip", [
    ("hand_dh", np.diag([1.0, -1.0, -1.0])),    # l_hand_dh_frame: mirrored, turned pi about x
    ("hand", np.diag([-1.0, -1.0, 1.0])),       # URDF l_hand: mirrored, turned pi about z
])
def test_mirroring_reflects_through_the_sagittal_plane(dataset, hand_frame, flip):
    mir = mirror_dataset(dataset, hand_frame)
    assert mir.arm == "left" and {s.technique for s in mir.sources} == {"mirroring"}
    np.testing.assert_array_equal(mir.points[:, [0, 1, 3]], dataset.points[:, [0, 1, 3]])
    np.testing.assert_array_equal(mir.points[:, 2], -dataset.points[:, 2])
    M = np.diag([1.0, -1.0, 1.0])
    R = Rotation.from_quat(dataset.points[:, 4:], scalar_first=True).as_matrix()
    Rm = Rotation.from_quat(mir.points[:, 4:], scalar_first=True).as_matrix()
    np.testing.assert_allclose(Rm, M @ R @ M @ flip, atol=1e-12)
    twice = mirror_dataset(mir, hand_frame)
    np.testing.assert_allclose(twice.points, dataset.points, atol=1e-15)
    assert twice.arm == "right"


def test_mirrored_right_hand_pose_is_the_left_hand_pose_on_the_icub_model():
    """The flip table matches icub-models: same joint angles on both arms give mirrored hands."""
    import icub_models
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(icub_models.get_model_file("iCubGazeboV2_5")))
    data = model.createData()
    joints = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_prosup",
              "wrist_pitch", "wrist_yaw")
    rng = np.random.default_rng(0)
    rows = {"r": [], "l": []}
    for k in range(5):
        q = pin.neutral(model)
        angles = rng.uniform(-0.6, 0.6, 7) + np.r_[-0.5, 0.5, 0, 0.8, 0, 0, 0]
        for side in "rl":
            for name, a in zip(joints, angles, strict=True):
                q[model.joints[model.getJointId(f"{side}_{name}")].idx_q] = a
        pin.framesForwardKinematics(model, data, q)
        root = data.oMf[model.getFrameId("root_link")]
        for side in "rl":
            X = root.actInv(data.oMf[model.getFrameId(f"{side}_hand_dh_frame")])
            quat = Rotation.from_matrix(X.rotation).as_quat(scalar_first=True)
            rows[side].append(np.r_[k * 0.1, X.translation, quat])
    ds_r = Dataset(np.array(rows["r"]), np.ones(5), (Source(),) * 5, np.arange(5),
                   np.zeros(5), n_points=5)
    mir = mirror_dataset(ds_r)
    left = np.array(rows["l"])
    np.testing.assert_allclose(mir.points[:, 1:4], left[:, 1:4], atol=1e-3)  # model asymmetry
    dots = np.abs(np.sum(mir.points[:, 4:] * left[:, 4:], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-6)


def test_mirrored_policy_is_the_policy_of_the_mirrored_data(dataset, policy):
    mp = mirror_policy(policy)
    assert mp.arm == "left"
    refit = derive(mirror_dataset(dataset), k_range=[policy.n_components])
    taus = np.linspace(0, 1, 9)
    a_m, a_c = mp.predict_batch(taus)
    b_m, b_c = refit.predict_batch(taus)
    np.testing.assert_allclose(a_m, b_m, atol=1e-7)
    np.testing.assert_allclose(a_c, b_c, atol=1e-9)
    back = mirror_policy(mp)
    np.testing.assert_allclose(back.gmm.means, policy.gmm.means, atol=1e-15)
    np.testing.assert_allclose(back.gmm.covariances, policy.gmm.covariances, atol=1e-15)


def test_mirroring_other_frames_is_refused(dataset):
    from tpc_hw.policy.frames import dataset_in_frame
    obj = dataset_in_frame(dataset, np.r_[-0.3, 0.1, 0.0, 1, 0, 0, 0], "object:ball")
    with pytest.raises(PolicyError, match="root frame"):
        mirror_dataset(obj)


def test_execution_is_validated():
    with pytest.raises(PolicyError, match="shapes"):
        Execution(np.arange(3.0), np.zeros((3, 7)), np.zeros((2, 7)), np.zeros(3), True)
    with pytest.raises(PolicyError, match="increasing"):
        Execution(np.zeros(3), np.zeros((3, 7)), np.zeros((3, 7)), np.zeros(3), True)
    with pytest.raises(PolicyError, match="technique"):
        Source(technique="dance")
    assert isinstance(Dataset, type)
