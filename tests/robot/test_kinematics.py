"""Forward kinematics and Jacobians of the iCub arm models (pinocchio, icub-models URDF)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tpc_hw.robot.kinematics import (
    ArmModel,
    pose_error,
    quat_wxyz_from_rotation,
    rotation_from_quat_wxyz,
)

REST = np.deg2rad([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module", params=["right", "left"])
def arm(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel(request.param)


def random_q(arm: ArmModel, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(arm.limits.q_min, arm.limits.q_max)


def test_model_has_the_seven_arm_joints(arm: ArmModel) -> None:
    p = arm.side[0]
    assert arm.model.nq == 7
    assert arm.joint_names == tuple(
        f"{p}_{j}"
        for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_prosup",
                  "wrist_pitch", "wrist_yaw")
    )
    assert arm.limits.names == arm.joint_names


def test_pose_is_position_and_unit_quaternion_with_positive_w(arm: ArmModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = arm.fk(random_q(arm, rng))
        assert pose.shape == (7,)
        assert abs(np.linalg.norm(pose[3:]) - 1.0) < 1e-12
        assert pose[3] >= 0.0
        # an iCub hand stays within an arm's length (~0.45 m) of the shoulder
        assert np.linalg.norm(pose[:3] - np.array([0.0, 0.0, 0.17])) < 0.6


def test_jacobian_matches_finite_differences_of_fk(arm: ArmModel) -> None:
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(5):
        q = random_q(arm, rng)
        J = arm.jacobian(q)
        p0, R0 = arm.placement(q)
        Jn = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            p1, R1 = arm.placement(q + dq)
            Jn[:3, i] = (p1 - p0) / eps
            Jn[3:, i] = pin.log3(R1 @ R0.T) / eps  # angular velocity in root axes
        np.testing.assert_allclose(J, Jn, atol=1e-5)
        p, R, J2 = arm.fk_jacobian(q)
        np.testing.assert_allclose(J2, J)
        np.testing.assert_allclose(p, p0)
        np.testing.assert_allclose(R, R0)


def test_left_arm_mirrors_the_right_arm_across_the_sagittal_plane() -> None:
    right, left = ArmModel("right"), ArmModel("left")
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = random_q(right, rng)
        pr, pl = right.fk(q)[:3], left.fk(q)[:3]
        np.testing.assert_allclose(pl, pr * np.array([1.0, -1.0, 1.0]), atol=2e-3)


def test_root_frame_convention_raising_the_arm_forward_moves_the_hand_forward_and_up() -> None:
    arm = ArmModel("right")
    low = arm.fk(REST)[:3]
    q = REST.copy()
    q[0] = np.deg2rad(-80.0)  # shoulder pitch negative: arm raised forward
    high = arm.fk(q)[:3]
    assert high[2] > low[2] + 0.1  # z up
    assert low[1] > 0.05  # right arm on +y
    assert high[0] < 0.0  # in front of the robot is -x


def test_torso_posture_moves_the_arm_and_is_validated() -> None:
    base = ArmModel("right").fk(REST)
    bent = ArmModel("right", torso_q=(0.0, 0.0, 0.4)).fk(REST)  # torso_pitch forward
    yawed = ArmModel("right", torso_q=(0.4, 0.0, 0.0)).fk(REST)
    assert np.linalg.norm(bent[:3] - base[:3]) > 0.05
    assert np.linalg.norm(yawed[:3] - base[:3]) > 0.05
    # yaw about the vertical torso axis keeps the hand height
    assert abs(yawed[2] - base[2]) < 0.02
    with pytest.raises(ValueError, match="torso_q"):
        ArmModel("right", torso_q=(0.0, 0.0))


def test_wrist_frame_follows_prosup_but_not_the_wrist_joints(arm: ArmModel) -> None:
    R = arm.wrist_rotation(REST)
    q = REST.copy()
    q[5:] += 0.3  # wrist pitch and yaw
    np.testing.assert_allclose(arm.wrist_rotation(q), R, atol=1e-12)
    np.testing.assert_allclose(arm.forearm_rotation(q), arm.forearm_rotation(REST), atol=1e-12)
    q[4] += 0.3  # prosup turns the forearm about its own axis
    R2 = arm.wrist_rotation(q)
    assert np.linalg.norm(pin.log3(R2 @ R.T)) == pytest.approx(0.3, abs=1e-9)
    # ... and that axis is the forearm axis
    axis = pin.log3(R2 @ R.T) / 0.3
    assert abs(abs(axis @ arm.forearm_axis(REST)) - 1.0) < 1e-9


def test_forearm_axis_points_from_elbow_to_wrist(arm: ArmModel) -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = random_q(arm, rng)
        a = arm.forearm_axis(q)
        assert abs(np.linalg.norm(a) - 1.0) < 1e-12
        elbow = arm.frame_pose(f"{arm.side[0]}_elbow_1", q)[:3]
        wrist = arm.frame_pose(arm.wrist_frame, q)[:3]
        d = (wrist - elbow) / np.linalg.norm(wrist - elbow)
        assert a @ d > 0.9


def test_frame_pose_of_the_hand_is_fk_and_unknown_frames_are_refused(arm: ArmModel) -> None:
    np.testing.assert_allclose(arm.frame_pose(arm.ee_frame, REST), arm.fk(REST))
    with pytest.raises(ValueError, match="no frame"):
        arm.frame_pose("nose", REST)


def test_copy_has_independent_data(arm: ArmModel) -> None:
    other = arm.copy()
    assert other.data is not arm.data
    np.testing.assert_allclose(other.fk(REST), arm.fk(REST))


def test_quaternion_helpers_round_trip_and_pose_error() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        R = pin.exp3(rng.normal(size=3))
        q = quat_wxyz_from_rotation(R)
        np.testing.assert_allclose(rotation_from_quat_wxyz(q), R, atol=1e-12)
        np.testing.assert_allclose(rotation_from_quat_wxyz(-q), R, atol=1e-12)
        w = rng.normal(size=3) * 0.5
        target = np.concatenate([[0.1, 0.2, 0.3], quat_wxyz_from_rotation(pin.exp3(w) @ R)])
        e = pose_error(target, np.zeros(3), R)
        np.testing.assert_allclose(e[:3], [0.1, 0.2, 0.3])
        np.testing.assert_allclose(e[3:], w, atol=1e-9)
    with pytest.raises(ValueError, match="quaternion"):
        rotation_from_quat_wxyz(np.zeros(4))


def test_touch_kinematics_reuses_the_last_pass_only_at_the_same_joints() -> None:
    """The cycle's fk_jacobian serves the touch mapping at the same q: the same numbers as a
    fresh pass, and never the previous q's after the joints moved."""
    arm, fresh = ArmModel("right"), ArmModel("right")
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = random_q(arm, rng)
        arm.fk_jacobian(q)
        for qq in (q, q + 0.05, q):  # a hit, a miss at other joints, a hit again
            if qq is not q:
                arm.placement(np.zeros(7))  # other pinocchio work in between
            got = arm.touch_kinematics(qq)
            want = fresh.touch_kinematics(qq)
            for g, w in zip(got, want, strict=True):
                assert np.array_equal(g, w)
            arm.fk_jacobian(qq)
    assert np.array_equal(arm.touch_kinematics(q)[1], fresh.wrist_rotation(q))
