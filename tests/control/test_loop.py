"""The TPC loop (Algorithm 1 of 002) on fakes: tracking, corrections, pauses, holds, e-stop."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.control.loop import LoopConfig, TpcLoop
from tpc_hw.control.safety import SafetyConfig
from tpc_hw.control.sources import CallbackCorrection, Nudge, ScriptedCorrection
from tpc_hw.errors import StaleDataError
from tpc_hw.interfaces import State

from .fakes import FakeArm, LinearModel, LinePolicy, PositionIk, zero_delta_lambda

START = np.array([-0.25, 0.20, 0.05])
END = np.array([-0.22, 0.24, 0.08])


def make(clock=None, *, sources=(), policy=None, safety=None, dl=zero_delta_lambda, **cfg):
    clock = clock or SimClock()
    arm = FakeArm(clock)
    arm.open()
    model = LinearModel()
    loop = TpcLoop(
        arm,
        policy or LinePolicy(START, END, duration_s=2.0),
        model=model,
        ik=PositionIk(model),
        sources=sources,
        clock=clock,
        config=LoopConfig(**cfg),
        safety=safety,
        delta_lambda=dl,
    )
    return loop, arm, clock


def test_uncorrected_execution_tracks_the_policy_and_records_every_tau():
    loop, arm, _ = make(settle_s=1.0)
    res = loop.run()
    assert res.completed
    n = int(2.0 * 100) + 1
    assert res.taus.shape == (n,) and res.poses.shape == (n, 7)
    assert np.allclose(np.diff(res.taus), 0.01)
    assert not res.corrected.any() and np.allclose(res.deltas, 0)
    assert np.allclose(LinearModel().fk(arm.q)[:3], END, atol=2e-3)
    assert arm.state is State.INACTIVE  # activated for the run, deactivated after
    assert np.array_equal(arm.dq, np.zeros(7))  # left still
    assert res.stats.cycles == n + 100 and res.stats.missed_deadlines == 0


def test_runs_are_deterministic_on_the_sim_clock():
    a = make()[0].run()
    b = make()[0].run()
    assert np.array_equal(a.poses, b.poses)


def test_precomputed_gmr_gives_the_same_execution():
    nudge = [Nudge(0.5, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))]
    a = make(sources=[ScriptedCorrection(nudge)], precompute_gmr=False)[0].run()
    b = make(sources=[ScriptedCorrection(nudge)], precompute_gmr=True)[0].run()
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.deltas, b.deltas)


def test_a_correction_accumulates_into_delta_and_shifts_the_execution():
    nudge = ScriptedCorrection([Nudge(0.5, 0.4, (0.0, 0.05, 0, 0, 0, 0, 0))])  # 2 cm along y
    loop, arm, _ = make(sources=[nudge], settle_s=1.0)
    res = loop.run()
    on = res.corrected
    assert on.any() and not on[:45].any() and not on[95:].any()
    assert res.deltas[-1][1] == pytest.approx(0.02, abs=1e-3)
    # the last tau records the correction as the arm carried it out by the end of the hold
    # (control/final_hold.py): across it, only what remains of the arm's settling (~20 um)
    assert np.all(np.abs(res.deltas[-1][[0, 2]]) < 1e-4)
    before = res.deltas[res.taus <= res.taus[-1] - 1.0][-1]  # before the hold's 1 s window
    assert np.allclose(before[[0, 2]], 0) and before[1] == pytest.approx(0.02, abs=1e-3)
    # the arm ends where the policy ends plus the accumulated correction
    assert LinearModel().fk(arm.q)[1] == pytest.approx(END[1] + 0.02, abs=2e-3)


def test_one_correction_is_clamped_by_the_safety_layer():
    huge = CallbackCorrection(lambda t, q, pose: np.array([0.5, 0, 0, 0, 0, 0, 0]))
    loop, _, _ = make(sources=[huge], safety=SafetyConfig(max_correction_m=0.001))
    res = loop.run()
    steps = np.diff(res.deltas[:, 0])
    assert np.all(steps <= 0.001 + 1e-12) and steps.max() == pytest.approx(0.001)
    assert res.safety_counts["correction_clamp"] > 0


def test_pause_while_correcting_holds_tau():
    nudge = ScriptedCorrection([Nudge(0.5, 0.3, (0.0, 0.05, 0, 0, 0, 0, 0))])
    loop, _, _ = make(sources=[nudge], pause_while_correcting=True)
    res = loop.run()
    n = int(2.0 * 100) + 1
    assert res.taus.shape == (n,)
    assert res.stats.cycles >= n + 29  # ~30 cycles spent paused at one tau
    assert res.corrected.sum() == 1  # the whole correction landed on one tau
    assert res.deltas[-1][1] == pytest.approx(0.015, abs=1e-3)


def test_contact_caps_the_hand_speed_in_the_loop():
    touching = ScriptedCorrection([Nudge(0.0, 10.0, (0, 0, 0, 0, 0, 0, 0))])  # touch, no motion
    far = LinePolicy(START, START + [0.3, 0.0, 0.0], duration_s=0.5)
    loop, arm, _ = make(sources=[touching], policy=far, safety=SafetyConfig(contact_speed_m_s=0.1))
    loop.run()
    J = LinearModel().jacobian(np.zeros(7))[:3]
    speeds = [np.linalg.norm(J @ c) for c in arm.commands]
    assert max(speeds) <= 0.1 + 1e-9
    assert max(speeds) == pytest.approx(0.1, rel=1e-6)


class FlakySource:
    """Raises StaleDataError between t_from and t_to (s on the loop clock), else no touch."""

    def __init__(self, clock, t_from, t_to):
        self.clock, self.t0 = clock, clock.now_ns()
        self.t_from, self.t_to = t_from, t_to
        self.device = type("D", (), {"name": "touchpads"})()  # declared, as sources do

    touching = False

    def correction(self, t_ns, q, pose):
        t = (t_ns - self.t0) * 1e-9
        if self.t_from <= t < self.t_to:
            raise StaleDataError("newest sample is 0.2 s old (max 0.05 s)")
        return None


def test_a_stale_source_holds_the_arm_says_why_and_resumes_without_a_jump():
    clock = SimClock()
    src = FlakySource(clock, 0.5, 0.8)
    loop, arm, _ = make(clock, sources=[src])
    cmds: list[tuple[int, np.ndarray]] = []
    orig = arm.send_velocity
    arm.send_velocity = lambda dq: (cmds.append((clock.now_ns(), np.array(dq))), orig(dq))[1]
    res = loop.run()
    assert res.completed
    assert len(res.holds) == 1 and "touchpads" in res.holds[0].reason
    assert "old" in res.holds[0].reason and res.holds[0].released_ns is not None
    t0 = res.holds[0].t_ns
    during = [c for t, c in cmds if t0 <= t < res.holds[0].released_ns]
    assert during == []  # no motion command while held; stop() was called instead
    assert arm.stops > 0
    after = [c for t, c in cmds if t >= res.holds[0].released_ns]
    assert np.max(np.abs(after[0])) <= 10.0 * 0.01 + 1e-9  # restarts from rest: a_max * dt
    assert res.taus.size == 201  # tau did not advance while held


def test_a_failed_arm_ends_the_execution_with_the_reason_and_no_crash():
    loop, arm, _ = make(hold_timeout_s=0.2)
    arm.fail_reads = set(range(50, 10_000))
    res = loop.run()
    assert not res.completed and "fake_arm" in res.aborted and "held" in res.aborted
    assert np.array_equal(arm.dq, np.zeros(7))
    assert res.policy is None


def test_estop_from_a_source_callback_ends_the_run_and_stops_the_arm():
    box: dict = {}

    def press(t, q, pose):
        if (t - box.setdefault("t0", t)) * 1e-9 >= 0.3:
            box["loop"].estop("operator")
        return None

    loop, arm, _ = make(sources=[CallbackCorrection(press)])
    box["loop"] = loop
    res = loop.run()
    assert res.aborted == "e-stop: operator"
    assert np.array_equal(arm.dq, np.zeros(7))
    assert res.taus.size < 40


def test_monotonic_clock_run_counts_cycles_and_timing():
    clock = MonotonicClock()
    loop, _, _ = make(clock, policy=LinePolicy(START, END, duration_s=0.1), rate_hz=200.0)
    res = loop.run()
    assert res.completed and res.taus.size == 21
    s = res.stats.summary()
    assert s["cycles"] == res.stats.cycles >= 21
    assert res.stats.stage_ns.shape == (res.stats.cycles, 8)
    assert s["compute_p50_us"] > 0 and s["jitter_p99_us"] >= 0


def test_reuse_mode_follows_the_mean():
    calls = []

    def dl(mu, sigma, z, lam):
        calls.append(1)
        return np.zeros(7)

    loop, _, _ = make(mode="reuse", dl=dl)
    res = loop.run()
    assert res.followed_mean and calls == []
    loop2, _, _ = make(mode="refine", dl=dl)
    res2 = loop2.run()
    assert not res2.followed_mean and len(calls) > 0


def test_estop_from_another_thread_on_the_monotonic_clock():
    import threading

    clock = MonotonicClock()
    loop, arm, _ = make(clock, policy=LinePolicy(START, END, duration_s=30.0))
    timer = threading.Timer(0.2, loop.estop, args=("red button",))
    timer.start()
    try:
        res = loop.run()
    finally:
        timer.cancel()
    assert res.aborted == "e-stop: red button"
    assert arm.stops >= 1 and np.array_equal(arm.dq, np.zeros(7))
    assert res.taus.size < 30 * 100


class BrokenPolicy(LinePolicy):
    def predict(self, tau):
        if tau >= 0.5:
            raise ValueError("GMR covariance is singular")
        return super().predict(tau)


def test_a_failing_policy_holds_the_arm_and_reports_instead_of_crashing():
    loop, arm, _ = make(policy=BrokenPolicy(START, END), hold_timeout_s=0.1)
    res = loop.run()
    assert res.aborted is not None and "policy: GMR covariance is singular" in res.aborted
    assert np.array_equal(arm.dq, np.zeros(7))
    assert res.taus.size == 50  # recorded up to the failure


def test_a_nan_joint_reading_is_a_hold_with_the_reason():
    loop, arm, clock = make(hold_timeout_s=0.1)
    orig = arm._read

    def bad():
        s = orig()
        if arm.reads > 20:
            s.q[:] = np.nan
        return s

    arm._read = bad
    res = loop.run()
    assert "non-finite joint state" in res.aborted


def test_devices_on_another_sim_clock_are_refused():
    from tpc_hw.errors import ConfigError

    arm = FakeArm(SimClock())
    model = LinearModel()
    with pytest.raises(ConfigError, match="another clock"):
        TpcLoop(arm, LinePolicy(START, END), model=model, ik=PositionIk(model), clock=SimClock())


def test_operator_pause_holds_then_resumes_from_rest():
    clock = SimClock()
    box: dict = {}

    def operator(t, q, pose):
        s = (t - box.setdefault("t0", t)) * 1e-9
        if s >= 0.3 and not box.get("paused"):
            box["paused"] = True
            box["loop"].pause("teacher asked")
        return None

    loop, arm, _ = make(clock, sources=[CallbackCorrection(operator)])
    box["loop"] = loop
    cmds: list[tuple[int, np.ndarray]] = []
    orig_send, orig_stop = arm.send_velocity, arm.stop

    def send(dq):
        cmds.append((clock.now_ns(), np.array(dq)))
        orig_send(dq)

    def stop():
        if box.get("paused") and len(arm.commands) and clock.now_ns() - box["t0"] > 0.6e9:
            loop.resume()
        orig_stop()

    arm.send_velocity, arm.stop = send, stop
    res = loop.run()
    assert res.completed
    assert [h.reason for h in res.holds] == ["paused: teacher asked"]
    h = res.holds[0]
    assert h.released_ns is not None and h.released_ns - h.t_ns >= 0.29e9
    assert not [c for t, c in cmds if h.t_ns <= t < h.released_ns]
    after = [c for t, c in cmds if t >= h.released_ns]
    assert np.max(np.abs(after[0])) <= 10.0 * 0.01 + 1e-9
