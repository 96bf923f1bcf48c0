"""The TPC loop's force/torque guard (issue 14: the safety supervisor uses the FT sensor):
an unexpected wrench on the upper-arm sensor holds the arm with its reason, while the arm's own
weight moving through a large motion does not."""

from __future__ import annotations

import numpy as np
import pytest

from tests.control.test_limits_one_source import Q_START, JointLinePolicy, zero_delta_lambda
from tpc_hw.clock import SimClock
from tpc_hw.control.ft_guard import FtGuard, FtGuardConfig
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.sources import CallbackCorrection
from tpc_hw.robot.ft_load import FtLoadModel
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.models import arm_model_for
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
from tpc_hw.sim_backends.ft import SimForceTorque, SimForceTorqueConfig


def _rig(clock: SimClock) -> tuple[SimArm, SimForceTorque]:
    arm = SimArm(SimArmConfig(side="right", q0=tuple(Q_START)), clock=clock, name="right_arm")
    arm.open()
    ft = SimForceTorque(SimForceTorqueConfig(side="right", rate_hz=500.0), arm=arm, clock=clock,
                        name="right_arm_ft", seed=3)
    ft.open()
    return arm, ft


def _loop(arm: SimArm, ft: SimForceTorque, clock: SimClock, sources=(), **kw) -> TpcLoop:
    model = arm_model_for(arm)
    return TpcLoop(
        arm, JointLinePolicy(model), model=model, ik=IkController(model), clock=clock,
        sources=sources, config=LoopConfig(settle_s=0.5, hold_timeout_s=0.3),
        delta_lambda=zero_delta_lambda, ft=ft, ft_load=FtLoadModel("right"), **kw,
    )


def test_the_arms_own_weight_through_a_large_motion_is_not_a_contact() -> None:
    clock = SimClock()
    arm, ft = _rig(clock)
    res = _loop(arm, ft, clock).run()
    assert res.aborted is None and not res.holds
    # the motion changed the load on the sensor by more than the guard's limit: compensated
    load = FtLoadModel("right")
    change = load.gravity_wrench(arm.read().q)[:3] - load.gravity_wrench(Q_START)[:3]
    assert np.linalg.norm(change) > FtGuardConfig().force_n


@pytest.mark.parametrize("touching", [False, True])
def test_a_push_outside_expected_contact_holds_the_arm_with_its_reason(touching: bool) -> None:
    clock = SimClock()
    arm, ft = _rig(clock)
    pushed: list[int] = []

    def push_at_half_a_second(t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        if t_ns >= 0.5e9 and not pushed:  # someone leans on the forearm mid-motion, 20 N
            ft.push((0.05, 0.0, 0.0), (0.0, 0.0, 20.0), 5.0)
            pushed.append(t_ns)
        # a touching source makes the contact expected: the higher contact limits apply
        return np.zeros(7) if touching and pushed else None

    src = CallbackCorrection(push_at_half_a_second)
    res = _loop(arm, ft, clock, sources=[src]).run()
    assert pushed
    if touching:  # 20 N is within the contact limit (40 N): no FT hold
        assert not any("FT sensor" in h.reason for h in res.holds)
    else:
        assert res.holds and "FT sensor" in res.holds[0].reason
        assert "outside expected contact" in res.holds[0].reason
        assert res.aborted is not None and "FT sensor" in res.aborted
        assert np.abs(arm.read().dq).max() < 0.05  # the arm was stopped


def test_a_missing_ft_reading_holds_the_arm() -> None:
    clock = SimClock()
    arm, ft = _rig(clock)
    ft.close()  # the sensor vanished

    res = _loop(arm, ft, clock, ft_guard=FtGuard()).run()
    assert res.holds and "FT sensor" in res.holds[0].reason
