"""The control layer on the real modules: iCub kinematics + IK, sim arm, touchpads and IMUs,
and the policy module (teach -> derive -> execute with corrections -> refine / reuse)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.mapping import SKIN_CLASSES, TouchpadCorrection, skin_class_increment
from tpc_hw.control.settings import LoopConfig, TeleopConfig
from tpc_hw.control.teleop import TeleopLoop
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
from tpc_hw.sim_backends.base import FaultConfig
from tpc_hw.sim_backends.imu import SimImu, SimImuConfig
from tpc_hw.sim_backends.touchpads import SimTouchpads

START = np.radians([20, 15, 0, 40, 0, 0, 0])


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


@pytest.mark.parametrize("side", ["right", "left"])
def test_skin_forward_is_along_the_real_forearm(side):
    m = ArmModel(side)
    for qd in ([0, 10, 0, 90, 0, 0, 0], [-30, 30, 0, 45, 0, 0, 0], [-50, 20, 30, 80, 20, 0, 0]):
        q = np.radians(qd)
        R = m.forearm_rotation(q)
        fwd = skin_class_increment(SKIN_CLASSES.index("forward"), R, 1.0, 0.1, side=side)[:3]
        assert np.allclose(fwd, m.forearm_axis(q), atol=1e-3)
    # reaching posture: forearm forward (root -x), 'up' is up, 'out' away from the body
    R = m.forearm_rotation(np.radians([0, 10, 0, 90, 0, 0, 0]))
    up = skin_class_increment(SKIN_CLASSES.index("up"), R, 1.0, 0.1, side=side)[:3]
    out = skin_class_increment(SKIN_CLASSES.index("out"), R, 1.0, 0.1, side=side)[:3]
    assert up[2] > 0.9
    assert out[1] * (1 if side == "right" else -1) > 0.9  # root +y is the robot's right


def test_touchpad_slides_on_the_icub_translate_or_rotate(model):
    clock = SimClock()
    pads = SimTouchpads(clock=clock, name="touchpads")
    pads.open()
    src = TouchpadCorrection(pads, model)
    q = np.radians([-30, 30, 0, 45, 0, 0, 0])
    pose = model.fk(q)
    R = model.wrist_rotation(q)

    def slide(*moves):
        for pad, du, dv in moves:
            pads.swipe(pad, du, dv, 0.05)
        clock.advance_s(0.05)
        return src.correction(clock.now_ns(), q, pose)

    src.correction(clock.now_ns(), q, pose)  # drain
    # across the arm, physically agreeing on T0 and T2: translation along the wrist x axis
    eps = slide((0, 0.0, -400.0), (2, 0.0, 400.0))
    assert src.touching
    d = eps[:3]
    assert np.linalg.norm(d) == pytest.approx(2 * 1e-4 * 20, rel=0.1)
    assert abs(float(np.dot(d / np.linalg.norm(d), R[:, 0]))) > 0.95
    assert np.linalg.norm(eps[3:]) < 0.02
    # along the arm, disagreeing: a rotation about the wrist x axis (5 joints cannot also
    # hold the hand point still, so some translation comes with it, as on the robot)
    clock.advance_s(0.1)
    src.correction(clock.now_ns(), q, pose)
    rot = slide((0, 400.0, 0.0), (2, -400.0, 0.0))
    q0 = Rotation.from_quat(pose[3:], scalar_first=True)
    q1 = Rotation.from_quat((pose + rot)[3:], scalar_first=True)
    rv = (q1 * q0.inv()).as_rotvec()
    assert np.linalg.norm(rv) == pytest.approx(2 * 1e-3 * 20, rel=0.15)
    assert abs(float(np.dot(rv / np.linalg.norm(rv), R[:, 0]))) > 0.9


def test_teleop_drives_the_sim_arm_and_records_a_demonstration(model):
    clock = SimClock()
    arm = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    imu = SimImu(SimImuConfig(), clock=clock, name="imu")
    arm.open()
    imu.open()
    imu.set_angles(np.zeros(7))
    tl = TeleopLoop(imu, arm, model=model, clock=clock)
    tl.calibrate()
    goal = np.radians([40, 20, 10, 50, 10, 10, 5])
    imu.set_trajectory(lambda t: goal * min(t / 1.0, 1.0))
    res = tl.run(2.0)
    assert res.completed and res.holds == []
    demo = res.demonstration
    assert demo.shape == (201, 8) and np.all(np.diff(demo[:, 0]) > 0)
    assert np.allclose(np.linalg.norm(demo[:, 4:], axis=1), 1.0)
    q_final = arm.read().q
    assert np.allclose(q_final, res.q_targets[-1], atol=0.02)
    assert np.allclose(demo[-1, 1:4], model.fk(q_final)[:3], atol=2e-3)
    assert np.linalg.norm(demo[-1, 1:4] - demo[0, 1:4]) > 0.05  # the hand really moved


def test_teleop_holds_on_a_frozen_imu_and_says_why(model):
    clock = SimClock()
    arm = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    imu = SimImu(SimImuConfig(faults=FaultConfig(freeze_after_s=0.5)), clock=clock, name="imu")
    arm.open()
    imu.open()
    imu.set_trajectory(lambda t: np.radians([40, 20, 10, 50, 10, 10, 5]) * min(t, 1.0))
    tl = TeleopLoop(imu, arm, model=model, clock=clock, config=TeleopConfig(hold_timeout_s=0.3))
    tl.calibrate()
    res = tl.run(2.0)
    assert not res.completed and "imu" in res.aborted and "old" in res.aborted
    assert res.holds and res.holds[0].reason.startswith("imu")
    assert np.allclose(arm.commanded_velocity, 0)
    assert res.demonstration[-1, 0] <= 0.5 + 0.1 + 1e-6  # freeze + max_age: no stale rows


@pytest.fixture(scope="module")
def taught(model):
    """Three teleoperated demonstrations on the sim rig and the derived policy."""
    clock = SimClock()
    arm = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    imu = SimImu(SimImuConfig(), clock=clock, name="imu")
    arm.open()
    imu.open()
    imu.set_angles(np.zeros(7))
    tl = TeleopLoop(imu, arm, model=model, clock=clock)
    tl.calibrate()
    demos = []
    for i in range(3):
        goal = np.radians([50 + 5 * i, 25, 10, 70 - 5 * i, 10, 10, 5])
        imu.set_angles(START)
        tl.run(0.6)
        imu.set_trajectory(lambda t, g=goal: START + (g - START) * min(t / 1.5, 1.0))
        demos.append(tl.run(2.0).demonstration)
    ds = Dataset.from_demonstrations(demos, n_points=50)
    return ds, tpc.derive(ds, k_range=range(1, 5))


def execute(model, policy, dataset, *, mode, swipe=True, **cfg):
    clock = SimClock()
    arm = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    pads = SimTouchpads(clock=clock, name="touchpads")
    arm.open()
    pads.open()
    loop = TpcLoop(
        arm,
        policy,
        model=model,
        ik=IkController(model),
        sources=[TouchpadCorrection(pads, model)],
        clock=clock,
        config=LoopConfig(mode=mode, **cfg),
    )
    if swipe:
        pads.swipe(0, 0.0, -300.0, 0.4)
        pads.swipe(2, 0.0, 300.0, 0.4)
    return loop.run(dataset), arm


def test_execute_with_a_touch_correction_then_refine(model, taught):
    ds, policy = taught
    res, arm = execute(model, policy, ds, mode="refine", settle_s=0.5)
    assert res.completed and res.corrected.any()
    shift = res.deltas[-1]
    assert np.linalg.norm(shift[:3]) == pytest.approx(2 * 1e-4 * 120, rel=0.15)
    assert not res.followed_mean
    # the executed end pose carries the correction
    end = policy.predict(policy.duration_s)[0]
    assert np.allclose(res.poses[-1][:3] - end[:3], shift[:3], atol=0.01)
    assert isinstance(res.policy, tpc.Policy) and len(res.dataset) == len(ds) + ds.n_points
    assert res.dataset.is_correction[-ds.n_points :].all()
    assert np.allclose(arm.commanded_velocity, 0)


def test_reuse_follows_the_mean_and_shifts_the_dataset(model, taught):
    ds, policy = taught
    res, _ = execute(model, policy, ds, mode="reuse")
    assert res.followed_mean and res.completed
    new_end = res.policy.predict(res.policy.duration_s)[0]
    old_end = policy.predict(policy.duration_s)[0]
    assert np.allclose(new_end[:3] - old_end[:3], res.deltas[-1][:3], atol=5e-3)
    assert len(res.dataset) == len(ds)


def test_no_touch_no_refinement(model, taught):
    ds, policy = taught
    res, _ = execute(model, policy, ds, mode="refine", swipe=False)
    assert res.completed and not res.corrected.any()
    assert res.policy is None and "no correction" in res.note
