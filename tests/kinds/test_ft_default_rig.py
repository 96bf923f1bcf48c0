"""The embedded default rig's FT sensor (``[devices.ft]``, sim.ft with its default noise, drift
and mounting offset) under the TPC loop's FT guard: a normal run, the arm moving through a large
motion with nobody touching it, is never held."""

from __future__ import annotations

from tests.control.test_limits_one_source import Q_START, JointLinePolicy, zero_delta_lambda
from tpc_hw.clock import SimClock
from tpc_hw.config import build_device, load_rig
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.robot.ft_load import FtLoadModel
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.models import arm_model_for
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig


def test_the_default_rigs_ft_sensor_does_not_hold_a_normal_run() -> None:
    clock = SimClock()
    rig = load_rig()
    spec = rig.devices["ft"]
    assert spec.protocol == "ft"
    arm = SimArm(SimArmConfig(side=spec.config.side, q0=tuple(Q_START)), clock=clock,
                 name="right_arm")
    ft = build_device(spec, clock, seed=rig.meta.seed)
    with arm, ft:
        ft.attach(arm=arm)  # the sim sensor feels the sim arm's posture
        model = arm_model_for(arm)
        loop = TpcLoop(arm, JointLinePolicy(model), model=model, ik=IkController(model),
                       clock=clock, config=LoopConfig(settle_s=0.5, hold_timeout_s=0.3),
                       delta_lambda=zero_delta_lambda, ft=ft, ft_load=FtLoadModel(spec.config.side))
        res = loop.run()
    assert loop.lanes[0].ft_guard is not None  # the guard ran on every cycle
    assert res.aborted is None and not res.holds
