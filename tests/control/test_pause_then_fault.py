"""A pause and a device fault are timed apart (found by the lab view's browser test): one stale
arm read right after a pause longer than ``hold_timeout_s`` must not end the execution as if
the arm had been stale for the whole pause."""

from __future__ import annotations

from tests.control.test_limits_one_source import Q_START, JointLinePolicy, zero_delta_lambda
from tpc_hw.clock import SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.errors import StaleDataError
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.models import arm_model_for
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig

PAUSE_AT_S, RESUME_AT_S, HOLD_TIMEOUT_S = 0.4, 2.4, 0.5


class OperatorArm(SimArm):
    """A sim arm whose reads also play the operator: pause at 0.4 s, resume at 2.4 s (the
    pause outlasts hold_timeout_s four times), and the first read after the resume is stale."""

    loop: TpcLoop | None = None
    stale_reads = 0
    resumed = False

    def read_latest(self, max_age_s: float):
        t = self.clock.now_ns() * 1e-9
        loop = self.loop
        if loop is not None and PAUSE_AT_S <= t < RESUME_AT_S and not loop._paused.is_set():
            loop.pause("operator pause (test)")
        if loop is not None and t >= RESUME_AT_S and loop._paused.is_set():
            loop.resume()  # takes effect at the next cycle, whose read is late
            self.resumed = True
        elif self.resumed and not self.stale_reads:
            self.stale_reads += 1
            raise StaleDataError(f"{self.name}: one late sample after the resume")
        return super().read_latest(max_age_s)


def test_a_stale_read_after_a_long_pause_holds_briefly_and_the_run_goes_on() -> None:
    clock = SimClock()
    arm = OperatorArm(SimArmConfig(side="right", q0=tuple(Q_START)), clock=clock, name="arm")
    arm.open()
    model = arm_model_for(arm)
    loop = TpcLoop(
        arm, JointLinePolicy(model), model=model, ik=IkController(model), clock=clock,
        config=LoopConfig(settle_s=0.5, hold_timeout_s=HOLD_TIMEOUT_S),
        delta_lambda=zero_delta_lambda,
    )
    arm.loop = loop
    res = loop.run()
    reasons = [h.reason for h in res.holds]
    assert arm.stale_reads == 1
    assert any(r.startswith("paused:") for r in reasons)
    assert any("late sample" in r for r in reasons)
    assert res.aborted is None, res.aborted
    arm.close()
