"""The per-cycle shortcuts of the TPC loop give the execution of the plain per-tau path."""

from __future__ import annotations

import numpy as np

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.sources import Nudge, ScriptedCorrection
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig

from .test_resume import reaching_policy


def execute(model: ArmModel, policy, precompute: bool, q0_offset: float):
    clock = SimClock()
    q0 = tuple(np.asarray(SimArmConfig().q0) + q0_offset)
    arm = SimArm(SimArmConfig(q0=q0), clock=clock, name="right_arm")
    arm.open()
    nudge = ScriptedCorrection([Nudge(0.5, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))])
    loop = TpcLoop(
        arm, policy, model=model, ik=IkController(model), sources=[nudge], clock=clock,
        config=LoopConfig(rate_hz=100.0, precompute_gmr=precompute),
    )
    return loop.run()


def test_precomputed_gmr_and_sigma_inverse_follow_the_same_path_as_tpc_delta_lambda():
    model = ArmModel("right")
    policy = reaching_policy(model, 2.0)
    # start off the mean, so delta_lambda (002 eq 2.4) is not zero
    a = execute(model, policy, False, 0.08)
    b = execute(model, policy, True, 0.08)
    assert a.completed and b.completed
    assert np.abs(a.poses - a.poses[0]).max() > 0.01  # it moved
    assert np.allclose(a.poses, b.poses, atol=1e-9)
    assert np.allclose(a.deltas, b.deltas, atol=1e-12)
