"""The robot's brief class motion before each prompt (003 §3.1) on the sim arm."""

from __future__ import annotations

import numpy as np

from tpc_hw.calibration.arm_demo import ArmMover
from tpc_hw.clock import SimClock
from tpc_hw.control.mapping import skin_class_increment
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import SimArm


def test_the_arm_moves_along_the_class_and_comes_back_stopped():
    clock = SimClock()
    arm = SimArm(clock=clock, seed=0).open()
    arm.activate()
    model = ArmModel("right")
    q0 = arm.read().q.copy()
    mover = ArmMover(arm, model, speed_m_s=0.02, duration_s=0.8)
    path = []
    orig = arm.send_velocity

    def spy(dq):
        orig(dq)
        path.append(model.fk(arm.read().q)[:3])

    arm.send_velocity = spy  # type: ignore[method-assign]
    mover.demonstrate(2)  # up
    p0 = model.fk(q0)[:3]
    far = max(path, key=lambda p: np.linalg.norm(p - p0))
    want = skin_class_increment(2, model.forearm_rotation(q0), 1.0, 0.0)[:3]
    assert (far - p0) @ want > 0.008  # moved ~1.6 cm up along the class direction
    clock.advance_s(0.5)
    assert np.linalg.norm(model.fk(arm.read().q)[:3] - p0) < 0.004  # and back
    assert not np.any(arm.commanded_velocity)  # stopped
