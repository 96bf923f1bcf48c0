"""Human angles -> iCub joints: the table reproduces the teacher's segment orientations on the
iCub model (icub-models URDF, pinocchio), and clamps to the limits."""

from __future__ import annotations

import icub_models
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.robot.limits import icub_arm_limits
from tpc_hw.teleop.human_arm import ANGLE_NAMES, R_BT, HumanArm
from tpc_hw.teleop.retarget import ICUB_ARM_JOINTS, MappingRow, Retargeting

R_ROOT_BODY = Rotation.from_matrix(np.diag([-1.0, -1.0, 1.0]))
"""iCub root_link (x back, y right, z up) from the body frame (x forward, y left, z up)."""


@pytest.fixture(scope="module")
def icub() -> tuple[pin.Model, pin.Data]:
    model = pin.buildModelFromUrdf(str(icub_models.get_model_file("iCubGazeboV2_5")))
    return model, model.createData()


def _link_rotations(icub: tuple[pin.Model, pin.Data], side: str, q7: np.ndarray) -> list[Rotation]:
    model, data = icub
    p = side[0] + "_"
    q = pin.neutral(model)
    for name, v in zip(ICUB_ARM_JOINTS, q7, strict=True):
        q[model.joints[model.getJointId(p + name)].idx_q] = v
    pin.framesForwardKinematics(model, data, q)
    return [Rotation.from_matrix(data.oMf[model.getFrameId(p + link)].rotation.copy())
            for link in ("upper_arm", "forearm", "hand")]


@pytest.mark.parametrize("side", ["right", "left"])
def test_icub_links_take_the_teachers_segment_orientations(icub, side: str) -> None:
    arm = HumanArm(side)
    rt = Retargeting(side)

    def human_in_root(h: np.ndarray) -> list[Rotation]:
        segs = arm.segment_orientations(h)
        return [R_ROOT_BODY * R_BT * segs[i] for i in range(3)]

    # constant link-frame conventions, from the N-pose = iCub zero configuration
    conv = [r.inv() * h for r, h in zip(_link_rotations(icub, side, np.zeros(7)),
                                        human_in_root(np.zeros(7)), strict=True)]
    rng = np.random.default_rng(2)
    for _ in range(40):
        h = rng.uniform(-0.6, 0.6, 7)
        robot = _link_rotations(icub, side, rt.unclamped(h))
        for r, c, want in zip(robot, conv, human_in_root(h), strict=True):
            assert ((r * c).inv() * want).magnitude() < 1e-6


def test_without_the_shoulder_frame_turn_the_copy_is_skewed(icub) -> None:
    # the 15 deg turn of the iCub shoulder is real: reading pitch/roll in the torso frame is off
    rt = Retargeting("right", shoulder_frame_yaw_rad=0.0)
    rt15 = Retargeting("right")
    h = np.deg2rad([50, 30, 0, 40, 0, 0, 0])
    assert np.max(np.abs(rt.unclamped(h) - rt15.unclamped(h))) > np.deg2rad(5)


def test_signs_follow_the_published_mapping() -> None:
    rt = Retargeting("right", shoulder_frame_yaw_rad=0.0)
    for name, joint, sign in [("shoulder_flexion", "shoulder_pitch", -1),
                              ("elbow_flexion", "elbow", 1),
                              ("shoulder_abduction", "shoulder_roll", 1)]:
        h = np.zeros(7)
        h[ANGLE_NAMES.index(name)] = 0.4
        assert rt.unclamped(h)[ICUB_ARM_JOINTS.index(joint)] == pytest.approx(sign * 0.4)


def test_targets_are_clamped_inside_the_limits_with_a_margin() -> None:
    lim = icub_arm_limits("right")
    rt = Retargeting("right", margin_rad=np.deg2rad(1.0))
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rt(rng.uniform(-3, 3, 7))
        assert np.all(q >= lim.q_min + np.deg2rad(1.0) - 1e-12)
        assert np.all(q <= lim.q_max - np.deg2rad(1.0) + 1e-12)
    inside = np.deg2rad([40, 40, 10, 50, 10, 10, -5])
    np.testing.assert_allclose(rt(inside), rt.unclamped(inside))
    assert not rt.last_clamped.any()
    rt(np.deg2rad([0, 0, 0, 0, 0, 0, 0]))  # roll 0 and elbow 0 are below the iCub's minimum
    assert rt.last_clamped[ICUB_ARM_JOINTS.index("shoulder_roll")]
    assert rt.last_clamped[ICUB_ARM_JOINTS.index("elbow")]


def test_delta_mode_moves_from_the_robot_start_pose() -> None:
    q_start = np.deg2rad([-30, 30, 0, 50, 0, 0, 0])
    rt = Retargeting("right", mode="delta", q_start=q_start)
    h0 = np.deg2rad([10, 40, 5, 30, 0, 0, 0])
    np.testing.assert_allclose(rt(h0), q_start)
    h1 = h0.copy()
    h1[3] += 0.2  # elbow flexes by 0.2 rad
    np.testing.assert_allclose(rt(h1) - q_start, [0, 0, 0, 0.2, 0, 0, 0], atol=1e-9)
    rt.reset()
    np.testing.assert_allclose(rt(h1), q_start)


def test_bad_tables_and_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        Retargeting("right", table=(MappingRow("elbow", "elbow_flexion", 1.0),))
    rows = tuple(MappingRow(j, "knee", 1.0) for j in ICUB_ARM_JOINTS)
    with pytest.raises(ValueError):
        Retargeting("right", table=rows)
    with pytest.raises(ValueError):
        Retargeting("right")(np.full(7, np.nan))
    with pytest.raises(ValueError):
        Retargeting("up")  # type: ignore[arg-type]
