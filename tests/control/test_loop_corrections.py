"""How corrections combine with delta_lambda, the final hold and quaternion hemispheres."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import LoopConfig, TpcLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.sources import Nudge, ScriptedCorrection
from tpc_hw.robot.kinematics import ArmModel

from .fakes import FakeArm, FakeTouchpads, LinearModel, LinePolicy, PositionIk

START = np.array([-0.25, 0.20, 0.05])
END = np.array([-0.22, 0.24, 0.08])


def _run(sources, *, use_delta_lambda: bool, sigma: float, settle_s: float = 1.0):
    clock = SimClock()
    arm = FakeArm(clock)
    arm.open()
    model = LinearModel()
    loop = TpcLoop(
        arm,
        LinePolicy(START, END, duration_s=2.0, sigma=sigma),
        model=model,
        ik=PositionIk(model),
        sources=sources,
        clock=clock,
        config=LoopConfig(use_delta_lambda=use_delta_lambda, settle_s=settle_s),
    )
    return loop.run(), model.fk(arm.q)


def test_a_correction_counts_once_with_delta_lambda_on() -> None:
    """A 2 cm correction moves the arm's end 2 cm compared with the same run uncorrected.

    delta_lambda measures the deviation on the pose without the correction the arm already
    carries: counted twice, the correction would run away until the lambda_max envelope stops
    it (5.4 cm here)."""
    nudge = [Nudge(0.5, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))]
    res, end = _run([ScriptedCorrection(nudge)], use_delta_lambda=True, sigma=1e-4)
    _, plain_end = _run([], use_delta_lambda=True, sigma=1e-4)
    assert res.deltas[-1][1] == pytest.approx(0.02, abs=1e-3)
    assert end[1] - plain_end[1] == pytest.approx(0.02, abs=3e-3)
    assert np.allclose(end[[0, 2]], plain_end[[0, 2]], atol=3e-3)


def test_corrections_during_the_final_hold_are_recorded_at_the_last_tau() -> None:
    """A teacher who corrects after the motion ended (tau at its end, the arm holding) still
    shapes the execution: the last row carries the pose and the accumulated correction."""
    nudge = [Nudge(2.3, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))]  # after the 2 s motion
    res, end = _run([ScriptedCorrection(nudge)], use_delta_lambda=False, sigma=1e-4, settle_s=1.5)
    assert res.corrected[-1] and not res.corrected[:-1].any()
    assert res.deltas[-1][1] == pytest.approx(0.02, abs=1e-3)
    assert res.poses[-1][1] == pytest.approx(end[1], abs=2e-3)


@pytest.mark.parametrize("flip", [1.0, -1.0])
def test_touch_increments_follow_the_targets_quaternion_hemisphere(flip: float) -> None:
    """q and -q are one rotation; an increment added to a target written as -q must be the
    negated increment, or the touch turns the hand the wrong way."""
    clock = SimClock()
    pads = FakeTouchpads(clock)
    pads.open()
    model = ArmModel("right")
    q = np.array([-0.75, 0.45, 0.15, 1.05, -0.35, -0.10, 0.05])
    tc = TouchpadCorrection(pads, model)
    target = model.fk(q)
    target[3:] *= flip
    pads.slide(np.array([0, 0, 0, 0, 30.0]), np.zeros(5))  # T4: a wrist turn
    inc = tc.correction(clock.now_ns(), q, target)
    assert inc is not None
    moved = target + inc
    moved[3:] /= np.linalg.norm(moved[3:])
    expect = model.fk(q + tc.last_dq)
    assert abs(float(np.dot(moved[3:], expect[3:]))) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(moved[:3], expect[:3])
