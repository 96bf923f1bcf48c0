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


def _line_policy_and_data(seed: int = 0):
    """A real GMR policy from 4 noisy straight demonstrations START -> END (2 s, then held)."""
    from tpc_hw.policy import tpc
    from tpc_hw.policy.dataset import Dataset

    rng = np.random.default_rng(seed)
    taus = np.linspace(0.0, 2.0, 201)
    s = np.clip(taus / 1.6, 0.0, 1.0)
    ramp = s * s * s * (10 - 15 * s + 6 * s * s)
    demos = []
    for _ in range(4):  # spread on the way (a 2 cm bump), converging on the end (as 002's)
        end = END + rng.normal(scale=0.001, size=3)
        bump = np.sin(np.pi * ramp)[:, None] * rng.normal(scale=0.02, size=3)
        p = START + ramp[:, None] * (end - START) + bump
        spread = 0.001 + 0.05 * (1.0 - ramp)[:, None]
        q = np.column_stack([np.ones(len(taus)), spread * rng.normal(size=(len(taus), 3))])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        demos.append(np.column_stack([taus, p, q]))
    data = Dataset.from_demonstrations(demos, n_points=100)
    return tpc.derive(data, range(1, 6), seed=seed), data


def _refine_with_a_late_nudge(final_blend_s: float):
    policy, data = _line_policy_and_data()
    clock = SimClock()
    arm = FakeArm(clock)
    arm.open()
    model = LinearModel()
    nudge = [Nudge(policy.duration_s + 0.3, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))]  # in the hold
    loop = TpcLoop(
        arm, policy, model=model, ik=PositionIk(model), sources=[ScriptedCorrection(nudge)],
        clock=clock,
        config=LoopConfig(use_delta_lambda=False, settle_s=1.5, final_blend_s=final_blend_s),
    )
    res = loop.run(data)
    return policy, res, model.fk(arm.q)


def test_a_correction_in_the_final_hold_moves_where_the_refined_policy_ends() -> None:
    """The teacher moves the hand 2 cm after the motion ended. The step it makes (the arm
    holding, tau at its end) is carried into the last second of the recorded approach, so the
    policy refined with the execution ends where the hand ended; left as a step in the last
    sample, GMR smooths it away and the refined policy ends off (control/final_hold.py)."""
    policy, res, end = _refine_with_a_late_nudge(final_blend_s=1.0)
    _, stepped, stepped_end = _refine_with_a_late_nudge(final_blend_s=0.0)
    assert np.array_equal(end, stepped_end)  # the same run; only the record differs
    assert res.deltas[-1][1] == pytest.approx(0.02, abs=1e-3)
    assert np.array_equal(res.poses[-1], stepped.poses[-1])  # the last row: the measured end
    assert res.poses[-1][1] == pytest.approx(end[1], abs=2e-3)
    before = res.taus <= res.taus[-1] - 1.0
    assert np.array_equal(res.poses[before], stepped.poses[before])  # earlier rows as recorded
    assert np.array_equal(res.deltas[before], stepped.deltas[before])
    assert np.linalg.norm(np.diff(stepped.poses[-2:, :3], axis=0)) > 0.015  # the step
    steps = np.linalg.norm(np.diff(res.poses[:, :3], axis=0), axis=1)
    assert steps.max() < 0.25 * 0.02  # spread: no step of the hold's size anywhere
    assert np.all(np.diff(res.deltas[~before, 1]) >= -1e-12)  # the delta ramps up to its end

    mu_end = res.policy.predict(res.policy.duration_s)[0]
    mu_step = stepped.policy.predict(stepped.policy.duration_s)[0]
    # of the 2 cm: blended 1.6 mm off here (w_D keeps the demonstrations a little weight),
    # stepped 13.9 mm (over seeds 0-5 of the demonstrations: 1.6-7.3 mm vs 9.3-17.0 mm)
    assert abs(mu_end[1] - end[1]) < 0.3 * 0.02
    assert abs(mu_step[1] - end[1]) > 0.4 * 0.02
    assert abs(mu_end[1] - end[1]) < 0.5 * abs(mu_step[1] - end[1])
