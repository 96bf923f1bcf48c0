"""IK controller: converges on reachable targets, flags unreachable ones, keeps every limit."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel, pose_error
from tpc_hw.robot.limits import within_coupled_limits

REST = np.deg2rad([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])
ONE_DEG = np.deg2rad(1.0)


@pytest.fixture(scope="module", params=["right", "left"])
def arm(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel(request.param)


def errors(arm: ArmModel, q: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    p, R = arm.placement(q)
    e = pose_error(target, p, R)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def within_limits(arm: ArmModel, q: np.ndarray) -> bool:
    """Box limits and the coupled shoulder/elbow limits."""
    box = np.all(q >= arm.limits.q_min - 1e-12) and np.all(q <= arm.limits.q_max + 1e-12)
    return bool(box) and within_coupled_limits(q, tol=1e-9)


def feasible_q(arm: ArmModel, rng: np.random.Generator, inset: float = 0.0) -> np.ndarray:
    """A random posture inside the box (shrunk by ``inset`` rad) and the coupled limits."""
    for _ in range(1000):
        q = rng.uniform(arm.limits.q_min + inset, arm.limits.q_max - inset)
        if within_coupled_limits(q, tol=-inset):
            return q
    raise AssertionError("no feasible posture found")


def test_solve_converges_on_random_reachable_targets(arm: ArmModel) -> None:
    ik = IkController(arm)
    rng = np.random.default_rng(10)
    for _ in range(40):
        target = arm.fk(feasible_q(arm, rng))
        res = ik.solve(REST, target)
        assert res.converged and res.reachable
        assert res.pos_err_m <= 1e-3 and res.rot_err_rad <= ONE_DEG
        assert within_limits(arm, res.q)
        pe, re = errors(arm, res.q, target)  # the reported errors are the real ones
        assert pe == pytest.approx(res.pos_err_m, abs=1e-12)
        assert re == pytest.approx(res.rot_err_rad, abs=1e-12)


def test_unreachable_target_gives_a_flagged_best_effort(arm: ArmModel) -> None:
    ik = IkController(arm)
    start = arm.fk(REST)
    target = start.copy()
    target[:3] += np.array([-0.8, 0.0, 0.3])  # 85 cm away: beyond the arm's reach
    res = ik.solve(REST, target)
    assert not res.converged and not res.reachable
    assert within_limits(arm, res.q)
    assert res.pos_err_m < np.linalg.norm(target[:3] - start[:3]) - 0.1  # it got closer
    pe, _ = errors(arm, res.q, target)
    assert pe == pytest.approx(res.pos_err_m, abs=1e-12)


def test_solve_rejects_a_malformed_target(arm: ArmModel) -> None:
    ik = IkController(arm)
    with pytest.raises(ValueError, match="target_pose"):
        ik.solve(REST, np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="target_pose"):
        ik.solve(REST, np.zeros(3))


def _smooth(k: int, dt: float, duration: float) -> float:
    s = min(1.0, k * dt / duration)
    return s * s * (3 - 2 * s)


@pytest.mark.parametrize("feedforward", [False, True])
def test_velocity_loop_follows_a_moving_target_within_all_limits(
    arm: ArmModel, feedforward: bool
) -> None:
    """The use in the TPC loop: a smooth target trajectory (here 3 s), then a hold (1 s)."""
    ik = IkController(arm)
    rng = np.random.default_rng(11)
    dt = 0.01
    for _ in range(6):
        # both limit sets are convex: the joint-space segment between two feasible postures is
        # feasible, so the target path is reachable all along
        qa, qb = feasible_q(arm, rng, 0.1), feasible_q(arm, rng, 0.1)
        q = qa.copy()
        lag = 0.0
        for k in range(400):
            target = arm.fk(qa + _smooth(k, dt, 3.0) * (qb - qa))
            twist = None
            if feedforward:  # the target's twist: J(q_t) dq_t
                q_t = qa + _smooth(k, dt, 3.0) * (qb - qa)
                dq_t = (_smooth(k + 1, dt, 3.0) - _smooth(k, dt, 3.0)) / dt * (qb - qa)
                twist = arm.jacobian(q_t) @ dq_t
            dq = ik.velocity(q, target, dt, twist)
            assert np.all(np.abs(dq) <= arm.limits.dq_max * (1 + 1e-9))
            q = q + dq * dt
            assert within_limits(arm, q)
            lag = max(lag, errors(arm, q, target)[0])
        pe, re = errors(arm, q, target)
        assert pe < 1e-3 and re < ONE_DEG, (pe, np.rad2deg(re))
        # it tracks along the way, not only at the end; feedforward removes most of the lag
        assert lag < (0.015 if feedforward else 0.15), lag


def test_velocity_never_drives_a_joint_through_its_limit(arm: ArmModel) -> None:
    ik = IkController(arm)
    q = REST.copy()
    q[3] = arm.limits.q_max[3] - 0.02  # elbow almost fully flexed
    # a target that needs more elbow flexion than the joint has
    q_far = q.copy()
    q_far[3] = arm.limits.q_max[3] + 0.5
    target = arm.fk(q_far)
    for _ in range(300):
        dq = ik.velocity(q, target, 0.01)
        q = q + dq * 0.01
        assert q[3] <= arm.limits.q_max[3]
        assert within_limits(arm, q)


def test_null_space_moves_joints_off_a_limit_without_moving_the_hand(arm: ArmModel) -> None:
    ik = IkController(arm)
    q = REST.copy()
    q[2] = arm.limits.q_max[2] - np.deg2rad(4.0)  # shoulder yaw near its upper limit
    target = arm.fk(q)
    margin0 = arm.limits.q_max[2] - q[2]
    for _ in range(300):
        q = q + ik.velocity(q, target, 0.01) * 0.01
    pe, re = errors(arm, q, target)
    assert arm.limits.q_max[2] - q[2] > margin0 + np.deg2rad(2.0)
    assert pe < 1e-3 and re < ONE_DEG


def test_damping_keeps_the_step_bounded_at_a_singularity(arm: ArmModel) -> None:
    ik = IkController(arm, gain=1.0)
    # rank-deficient Jacobian (two identical columns and a zero one): the DLS step stays finite
    # and below |v| / (2 lambda), the bound of s / (s^2 + lambda^2)
    J = arm.jacobian(REST).copy()
    J[:, 1] = J[:, 0]
    J[:, 6] = 0.0
    J[:, 5] = 0.0
    v = np.array([0.05, -0.02, 0.03, 0.1, 0.0, -0.1])
    dq = ik._dls(J * ik._w_col, v * ik._w, np.zeros(7), ik.sigma_eps)
    assert np.all(np.isfinite(dq))
    assert np.linalg.norm(dq) <= np.linalg.norm(v * ik._w) / (2 * ik.damping_max) + 1e-9
    # and a control step towards an unreachable target from a stretched arm stays in the limits
    q = REST.copy()
    q[3] = arm.limits.q_min[3]  # elbow at its most extended
    target = arm.fk(q)
    target[:3] += 0.5 * arm.forearm_axis(q)  # straight out along the arm, out of reach
    for _ in range(200):
        dq = ik.velocity(q, target, 0.01)
        assert np.all(np.isfinite(dq))
        assert np.all(np.abs(dq) <= arm.limits.dq_max * (1 + 1e-9))
        q = q + dq * 0.01
        assert within_limits(arm, q)


def test_velocity_rejects_bad_input_with_value_error(arm: ArmModel) -> None:
    ik = IkController(arm)
    with pytest.raises(ValueError, match="dt"):
        ik.velocity(REST, arm.fk(REST), 0.0)
    bad = arm.fk(REST)
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ik.velocity(REST, bad, 0.01)
    q = REST.copy()
    q[2] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        ik.velocity(q, arm.fk(REST), 0.01)
    zero_quat = arm.fk(REST)
    zero_quat[3:] = 0.0
    with pytest.raises(ValueError, match="quaternion"):
        ik.velocity(REST, zero_quat, 0.01)


def test_velocity_keeps_the_coupled_shoulder_limits(arm: ArmModel) -> None:
    """Targets that need a forbidden shoulder posture: the arm slides along the coupled limit."""
    ik = IkController(arm)
    rng = np.random.default_rng(12)
    active = 0
    for _ in range(6):
        while True:  # a target posture inside the box but violating a coupled limit
            q_bad = rng.uniform(arm.limits.q_min, arm.limits.q_max)
            if not within_coupled_limits(q_bad):
                break
        target = arm.fk(q_bad)
        q = feasible_q(arm, rng, 0.05)
        for _ in range(300):
            q = q + ik.velocity(q, target, 0.01) * 0.01
            assert within_limits(arm, q)
            active += int(ik.last_coupled.any())
    assert active > 0  # the coupled limits were actually met on the way


def test_without_coupled_limits_the_box_is_all_that_is_kept(arm: ArmModel) -> None:
    ik = IkController(arm, coupled=False)
    q = REST.copy()
    q[1] = np.deg2rad(40.0)  # shoulder roll; the torso-clearance line is at ~25 deg
    target_q = q.copy()
    target_q[1] = np.deg2rad(5.0)
    target = arm.fk(target_q)
    for _ in range(300):
        q = q + ik.velocity(q, target, 0.01) * 0.01
    assert not within_coupled_limits(q)
    ik_c = IkController(arm)
    q = REST.copy()
    q[1] = np.deg2rad(40.0)
    for _ in range(300):
        q = q + ik_c.velocity(q, target, 0.01) * 0.01
        assert within_coupled_limits(q, tol=1e-9)
