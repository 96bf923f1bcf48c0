"""Teleoperation loop on a fake arm: limits hold through a sudden jump of the teacher's arm."""

from __future__ import annotations

import numpy as np

from tpc_hw.clock import SimClock
from tpc_hw.control.settings import TeleopConfig
from tpc_hw.control.teleop import TeleopLoop
from tpc_hw.sim_backends.imu import SimImu, SimImuConfig

from .fakes import FakeArm, LinearModel, limits


def test_a_jump_of_the_teacher_arm_stays_within_the_joint_limits():
    clock = SimClock()
    lim = limits(v=1.0, a=5.0, j=100.0, q=2.0)
    arm = FakeArm(clock, lim=lim)
    imu = SimImu(SimImuConfig(orientation_noise_rad=0.0), clock=clock, name="imu")
    arm.open()
    imu.open()
    imu.set_angles(np.zeros(7))
    tl = TeleopLoop(
        imu, arm, model=LinearModel(), clock=clock, config=TeleopConfig(tracking_gain=0.0)
    )
    tl.calibrate()
    imu.set_angles(np.radians([60, 30, 20, 80, 20, 20, 10]))  # instantaneous jump
    res = tl.run(3.0)
    assert res.completed
    cmds = np.array(arm.commands)
    scale = TeleopConfig().smoothing_scale
    assert np.all(np.abs(cmds) <= lim.dq_max * scale + 1e-9)
    acc = np.diff(cmds, axis=0) / 0.01
    assert np.all(np.abs(acc) <= lim.ddq_max * scale * (1 + 1e-6))
    assert np.allclose(arm.q, res.q_targets[-1], atol=0.02)  # and it gets there


def test_teleop_estop_from_the_loop_ends_the_recording():
    clock = SimClock()
    arm = FakeArm(clock)
    imu = SimImu(SimImuConfig(), clock=clock, name="imu")
    arm.open()
    imu.open()
    tl = TeleopLoop(imu, arm, model=LinearModel(), clock=clock)
    tl.calibrate()
    tl.estop("teacher fell")
    res = tl.run(1.0)
    assert res.aborted == "e-stop: teacher fell" and len(res.demonstration) == 0
    assert np.array_equal(arm.dq, np.zeros(7))
