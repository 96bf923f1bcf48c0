"""Two arms in one TPC loop (issue 15 Build 1): one schedule, per-arm corrections, one fate."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import ArmTask, LoopConfig, MultiArmLoop, TpcLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.sources import CallbackCorrection
from tpc_hw.errors import ConfigError
from tpc_hw.samples import JointState, Stamp

from .fakes import NAMES, FakeArm, FakeTouchpads, LinearModel, LinePolicy, PositionIk

START = np.array([-0.25, 0.20, 0.05])
END_R = np.array([-0.22, 0.24, 0.08])
END_L = np.array([-0.28, 0.17, 0.07])
OFFSET = np.array([0.0, -0.01, 0.005])  # the left hand, in the right hand's frame


class LoggingArm(FakeArm):
    """A fake arm logging (t_ns, dq) of every command and stop; optionally blocked (commands
    accepted but the joints do not move, as an arm held by an obstacle) or stale in a window."""

    def __init__(self, clock, name, *, blocked=False, stale=None) -> None:
        super().__init__(clock, name=name)
        self.log: list[tuple[int, np.ndarray]] = []
        self.blocked = blocked
        self.stale = stale  # (from_s, until_s) on the clock: samples keep the old stamp

    def send_velocity(self, dq) -> None:
        super().send_velocity(dq)
        self.log.append((self.clock.now_ns(), np.asarray(dq, float).copy()))
        if self.blocked:
            self.dq = np.zeros(7)

    def stop(self) -> None:
        super().stop()
        self.log.append((self.clock.now_ns(), np.zeros(7)))

    def _read(self) -> JointState:
        s = super()._read()
        if self.stale is not None:
            a, b = (round(x * 1e9) for x in self.stale)
            if a <= s.stamp.t_host_ns < b:
                return JointState(Stamp(s.stamp.seq, a), s.q, s.dq, NAMES)
        return s


def make(*, left_sources=(), right_sources=(), relative=False, right_kw=None, **cfg):
    clock = SimClock()
    right = LoggingArm(clock, "right_arm", **(right_kw or {}))
    left = LoggingArm(clock, "left_arm")
    right.open()
    left.open()
    model = LinearModel()
    left_policy = (
        LinePolicy(OFFSET, OFFSET, duration_s=2.0) if relative
        else LinePolicy(START, END_L, duration_s=2.0)
    )
    cfg.setdefault("use_delta_lambda", False)
    cfg.setdefault("settle_s", 1.0)
    loop = MultiArmLoop(
        [
            ArmTask(right, LinePolicy(START, END_R, duration_s=2.0), model, PositionIk(model),
                    sources=right_sources),
            ArmTask(left, left_policy, model, PositionIk(model), sources=left_sources,
                    relative_to="right_arm" if relative else None),
        ],
        clock=clock,
        config=LoopConfig(**cfg),
    )
    return loop, right, left, clock, model


def test_both_arms_move_together_under_one_schedule():
    loop, right, left, _, model = make()
    res = loop.run()
    assert res.completed and set(res.arms) == {"right_arm", "left_arm"}
    r, lft = res["right_arm"], res["left_arm"]
    assert np.array_equal(r.taus, lft.taus) and r.stats is lft.stats
    # every cycle commanded both arms, at the same clock times
    assert [t for t, _ in right.log] == [t for t, _ in left.log]
    mid = len(r.taus) // 2
    for rec, start, end in ((r, START, END_R), (lft, START, END_L)):
        frac = np.linalg.norm(rec.poses[mid, :3] - start) / np.linalg.norm(end - start)
        assert 0.3 < frac < 0.7  # halfway at half time: both moved at once
    assert np.allclose(model.fk(right.q)[:3], END_R, atol=2e-3)
    assert np.allclose(model.fk(left.q)[:3], END_L, atol=2e-3)


def _left_pad(clock, model):
    pads = FakeTouchpads(clock, name="left_pads")
    pads.open()
    for _ in range(30):  # a 30-frame swipe on T0 from the first cycles on
        pads.slide(np.array([0.0, 0, 0, 0, 0]), np.array([-40.0, 0, 0, 0, 0]))
    return pads, TouchpadCorrection(pads, model)


def test_a_correction_on_the_left_pad_changes_only_the_left_arm():
    plain, r0, l0, _, model = make()
    base = plain.run()
    loop, right, left, clock, model = make()
    pads, src = _left_pad(clock, model)
    loop.lanes[1].sources.append(src)
    res = loop.run()
    assert res.completed
    assert res["left_arm"].corrected.any() and not res["right_arm"].corrected.any()
    assert np.abs(res["left_arm"].deltas[-1, :3]).max() > 1e-3
    assert np.array_equal(res["right_arm"].poses, base["right_arm"].poses)  # untouched
    assert np.array_equal(res["right_arm"].deltas, np.zeros_like(res["right_arm"].deltas))
    moved = np.linalg.norm(model.fk(left.q)[:3] - model.fk(l0.q)[:3])
    assert moved > 1e-3
    assert np.array_equal(right.q, r0.q)


def test_a_stale_right_arm_holds_both_and_both_resume_from_measured():
    loop, right, left, _, _ = make(right_kw={"stale": (0.8, 1.1)})
    res = loop.run()
    assert res.completed
    for name in ("right_arm", "left_arm"):
        holds = res[name].holds
        assert holds and "right_arm" in holds[0].reason
        assert holds[0].released_ns is not None
    # while the right arm was stale (after its samples aged past max_age_s) no arm moved
    a, b = round((0.8 + 0.06) * 1e9), round(1.1e9)
    for arm in (right, left):
        inside = [dq for t, dq in arm.log if a <= t < b]
        assert inside and all(np.array_equal(dq, np.zeros(7)) for dq in inside)
        after = [dq for t, dq in arm.log if t >= b]
        assert any(np.abs(dq).max() > 0 for dq in after)  # and both moved on after it
    reasons = {loop.supervisor(n).holds[0].reason for n in ("left_arm", "right_arm")}
    assert len(reasons) == 1


@pytest.mark.parametrize("who", ["loop", "right_arm"])
def test_an_estop_stops_both_arms(who):
    box: dict = {}

    def trip(t_ns, q, pose):
        if t_ns >= 500_000_000 and "done" not in box:
            box["done"] = True
            if who == "loop":
                box["loop"].estop("test")
            else:
                box["loop"].supervisor(who).estop("right arm's own stop")
        return None

    loop, right, left, _, _ = make(left_sources=[CallbackCorrection(trip)])
    box["loop"] = loop
    res = loop.run()
    assert res.aborted is not None and res.aborted.startswith("e-stop")
    for arm in (right, left):
        assert arm.stops >= 1 and np.array_equal(arm.dq, np.zeros(7))
        t_stop = max(t for t, dq in arm.log if not dq.any())
        assert all(t <= t_stop for t, _ in arm.log)  # nothing sent after the stop
    assert loop.supervisor("right_arm").estopped and loop.supervisor("left_arm").estopped


def test_a_relative_policy_follows_the_other_hands_measured_pose():
    """The right arm is held off its plan (an obstacle: its joints do not move); the left
    policy, in the right hand's frame, is placed on the right hand's measured pose."""
    loop, right, left, _, model = make(relative=True, right_kw={"blocked": True})
    res = loop.run()
    assert res.completed
    lft = res["left_arm"]
    assert lft.relative_to == "right_arm"
    measured_right = model.fk(right.q)
    assert np.allclose(measured_right[:3], START, atol=1e-9)  # it never moved
    assert np.allclose(lft.frame_poses[-1], measured_right)
    end_left = model.fk(left.q)[:3]
    assert np.allclose(end_left, START + OFFSET, atol=2e-3)  # the measured frame...
    assert np.linalg.norm(end_left - (END_R + OFFSET)) > 0.03  # ...not the planned path
    # in the right hand's frame the executed left poses are the policy's constant offset
    rel = lft.relative_execution()
    assert np.allclose(rel.poses[-1, :3], OFFSET, atol=2e-3)


def test_relative_to_must_name_another_arm_of_the_loop():
    clock = SimClock()
    arm = FakeArm(clock, name="left_arm")
    model = LinearModel()
    task = ArmTask(arm, LinePolicy(START, END_L), model, PositionIk(model), relative_to="right")
    with pytest.raises(ConfigError, match="relative_to 'right' must name another arm"):
        MultiArmLoop([task], clock=clock)


def single_arm_loop() -> TpcLoop:
    """A TpcLoop on one fake arm following a line (delta_lambda off)."""
    clock = SimClock()
    arm = FakeArm(clock)
    arm.open()
    model = LinearModel()
    return TpcLoop(arm, LinePolicy(START, END_R), model=model, ik=PositionIk(model),
                   clock=clock, config=LoopConfig(use_delta_lambda=False))


def test_the_single_arm_loop_is_the_one_arm_case():
    loop = single_arm_loop()
    res = loop.run()
    assert res.completed and res.arm == "fake_arm" and res.frame_poses is None
    assert loop.arm_names == ("fake_arm",)


def test_a_relative_policy_with_delta_lambda_is_the_same_precomputed_or_per_cycle():
    """Sigma^-1 of the grid carried into the other hand's frame gives what delta_lambda gives
    on the transformed Sigma of each cycle."""
    runs = []
    for pre in (True, False):
        loop, right, left, _, _ = make(relative=True, use_delta_lambda=True, precompute_gmr=pre,
                                       right_kw={"blocked": True})
        runs.append(loop.run()["left_arm"])
    assert runs[0].completed and runs[1].completed
    assert np.allclose(runs[0].poses, runs[1].poses, atol=1e-9)


def test_sources_assigned_to_a_single_arm_loop_are_polled():
    """Observers (the lab view) wrap a loop's sources by assigning ``loop.sources``."""
    loop = single_arm_loop()
    calls = []
    loop.sources = [*loop.sources, CallbackCorrection(lambda t, q, p: calls.append(t))]
    loop.run()
    assert len(calls) > 100


class TurningModel(LinearModel):
    """The linear model whose hand also turns about the root z axis at ``rate`` rad/s of the
    loop clock (the basket hand turned by the teacher while it moves)."""

    def __init__(self, clock, rate: float) -> None:
        super().__init__()
        self.clock, self.rate, self.t0_ns = clock, rate, clock.now_ns()

    def fk(self, q):
        a = 0.5 * self.rate * (self.clock.now_ns() - self.t0_ns) * 1e-9
        return np.concatenate([super().fk(q)[:3], [np.cos(a), 0.0, 0.0, np.sin(a)]])


class HeldAt(LinePolicy):
    """A relative policy holding one pose: ``OFFSET`` turned ``angle`` rad about z."""

    def __init__(self, angle: float) -> None:
        super().__init__(OFFSET, OFFSET, duration_s=2.0)
        self.q = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])

    def predict(self, tau):
        mu, sigma = super().predict(tau)
        mu[3:] = self.q
        return mu, sigma


def test_a_relative_target_keeps_its_correction_when_its_mean_crosses_qw_zero():
    """The left policy holds the left hand 150 deg about z in the right hand's frame while the
    right hand turns 60 deg: in the root frame the mean passes 180 deg (qw = 0) at 1 s. The
    teacher's rotation correction (made before) is a quaternion increment in the mean's
    hemisphere; a mean flipped to qw >= 0 there would turn the correction around (-q + d is the
    rotation of q - d) and the target would jump. It stays continuous."""
    from tpc_hw.control.sources import Nudge, ScriptedCorrection

    clock = SimClock()
    right, left = LoggingArm(clock, "right_arm"), LoggingArm(clock, "left_arm")
    right.open()
    left.open()
    turning = TurningModel(clock, rate=np.deg2rad(30.0))  # 60 deg over the 2 s motion
    model = LinearModel()
    nudge = ScriptedCorrection([Nudge(0.2, 0.4, (0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0))])
    loop = MultiArmLoop(
        [
            ArmTask(right, LinePolicy(START, END_R, duration_s=2.0), turning, PositionIk(turning)),
            ArmTask(left, HeldAt(np.deg2rad(150.0)), model, PositionIk(model), sources=[nudge],
                    relative_to="right_arm"),
        ],
        clock=clock,
        # the position-only fake IK never carries out the rotation: keep the raw last delta
        config=LoopConfig(use_delta_lambda=False, settle_s=0.5, final_blend_s=0.0),
    )
    targets, means = [], []

    def watch(event, t_ns, arm, fields):
        if event == "prediction" and arm == "left_arm":
            targets.append(np.array(fields["target"][3:], dtype=float))
            means.append(np.array(fields["mean"][3:], dtype=float))

    loop.on_event.append(watch)
    res = loop.run()
    assert res.completed
    assert np.abs(res["left_arm"].deltas[-1][3:]).max() == pytest.approx(0.04, abs=1e-3)
    t = np.array(targets)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    step_deg = np.rad2deg(2 * np.arccos(np.clip(np.abs(np.sum(t[1:] * t[:-1], axis=1)), 0, 1)))
    assert step_deg.max() < 1.0  # 30 deg/s at 100 Hz: 0.3 deg a cycle; a flip: ~9 deg
    m = np.array(means)
    assert m[0, 0] > 0.2 and m[-1, 0] < -0.2  # the mean's qw went through 0 (kept continuous)


def test_a_correction_the_arm_could_not_carry_out_is_not_recorded_as_done():
    """The left arm is held (an obstacle: its joints do not move) while the teacher swipes its
    pad: the accumulated correction grows, but at the end of the final hold the hand is where
    it was. The last tau's recorded delta is what the arm carried out (none), so a reuse would
    not move the policy's end where the hand never went; the uncorrected right arm's stays 0."""
    clock = SimClock()
    right = LoggingArm(clock, "right_arm")
    left = LoggingArm(clock, "left_arm", blocked=True)
    right.open()
    left.open()
    model = LinearModel()
    pads, src = _left_pad(clock, model)
    loop = MultiArmLoop(
        [
            ArmTask(right, LinePolicy(START, END_R, duration_s=2.0), model, PositionIk(model)),
            ArmTask(left, LinePolicy(START, START, duration_s=2.0), model, PositionIk(model),
                    sources=[src]),
        ],
        clock=clock,
        config=LoopConfig(use_delta_lambda=False, settle_s=1.0),
    )
    res = loop.run()
    assert res.completed
    lft = res["left_arm"]
    assert lft.corrected.any()
    swiped = np.abs(lft.deltas[:, :3]).max(axis=1)
    assert swiped.max() > 5e-3  # the touch asked for this much
    assert np.allclose(lft.deltas[-1], 0.0, atol=1e-9)  # carried out: nothing
    assert np.allclose(lft.poses[-1, :3], START, atol=1e-9)
    assert np.array_equal(res["right_arm"].deltas, np.zeros_like(res["right_arm"].deltas))
