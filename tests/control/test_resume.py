"""A frozen loop resumes from the measured state (issue 12, finding 5).

The loop measures its own clock: a cycle that starts (or ends) far after its deadline means the
process was stopped; the arm's watchdog has stopped the arm meanwhile, so the first command after
the freeze must ramp from the measured (zero) velocity, not continue the pre-freeze velocity.
Tested with a clock jump during the sleep, a cycle blocked inside, and a real SIGSTOP/SIGCONT of
a loop running in a subprocess on the monotonic clock.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from typing import Any

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.sources import CallbackCorrection
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset
from tpc_hw.robot.demos import reaching_demos
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import DEFAULT_Q0, SimArm, SimArmConfig

FREEZE_S = 2.0
RATE_HZ = 100.0


def reaching_policy(model: ArmModel, duration_s: float) -> tpc.Policy:
    """A policy from 3 reaching demonstrations (joint-space s-curves through FK)."""
    demos = reaching_demos(model, DEFAULT_Q0, duration_s, n_demos=3, n_samples=100,
                           noise_deg=2.0, end_frac=0.9)
    return tpc.derive(Dataset.from_demonstrations(demos, n_points=50), k_range=range(2, 5))


class SpyArm:
    """The sim arm, recording every velocity command with its clock time."""

    def __init__(self, arm: SimArm) -> None:
        self._arm = arm
        self.sent: list[tuple[int, np.ndarray]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._arm, name)

    def send_velocity(self, dq: np.ndarray) -> None:
        self._arm.send_velocity(dq)
        self.sent.append((self._arm.clock.now_ns(), np.array(dq, dtype=float)))


class JumpingClock(SimClock):
    """A simulated clock that jumps ``jump_s`` once, during the sleep before ``at_ns``."""

    def __init__(self, at_s: float, jump_s: float) -> None:
        super().__init__()
        self._at = self.now_ns() + round(at_s * 1e9)
        self._jump = round(jump_s * 1e9)

    def sleep_until(self, t_ns: int) -> None:
        super().sleep_until(t_ns)
        if self._jump and t_ns >= self._at:
            self.advance(self._jump)  # the process was stopped while it slept
            self._jump = 0


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


@pytest.fixture(scope="module")
def policy(model: ArmModel) -> tpc.Policy:
    return reaching_policy(model, 3.0)


def first_after_gap(sent: list[tuple[int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, float]:
    """(last command before the longest gap, first command after it, gap s)."""
    t = np.array([s[0] for s in sent])
    i = int(np.argmax(np.diff(t)))
    return sent[i][1], sent[i + 1][1], (t[i + 1] - t[i]) * 1e-9


@pytest.mark.parametrize("where", ["asleep", "inside_cycle"])
def test_first_command_after_a_freeze_ramps_from_the_measured_state(model, policy, where):
    at_s = 1.2  # mid-reach: the arm moves at ~0.2 rad/s on some joints
    if where == "asleep":
        clock: SimClock = JumpingClock(at_s, FREEZE_S)
        sources: list[Any] = []
    else:
        clock = SimClock()
        t_freeze = clock.now_ns() + round(at_s * 1e9)
        done = []

        def block(t_ns: int, q: np.ndarray, pose: np.ndarray) -> None:
            if t_ns >= t_freeze and not done:  # this cycle is stopped after its read
                done.append(t_ns)
                clock.advance_s(FREEZE_S)

        sources = [CallbackCorrection(block)]
    sim = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    sim.open()
    arm = SpyArm(sim)
    loop = TpcLoop(
        arm, policy, model=model, ik=IkController(model), sources=sources, clock=clock,
        config=LoopConfig(rate_hz=RATE_HZ, max_age_s=0.05),
    )
    res = loop.run()
    assert res.completed
    assert sim.watchdog_trips >= 1  # the arm stopped itself during the freeze
    assert res.stats.freezes >= 1
    before, after, gap = first_after_gap(arm.sent)
    assert gap >= FREEZE_S
    assert np.abs(before).max() > 0.1  # it was moving: the old loop resent this velocity
    # the first command starts from the measured (stopped) arm, within one acceleration step
    a_step = float(np.max(sim.limits.ddq_max)) / RATE_HZ
    assert np.abs(after).max() <= a_step + 0.01
    assert np.abs(after).max() < 0.25 * np.abs(before).max()


def test_no_freeze_is_seen_on_an_undisturbed_simulated_run(model, policy):
    clock = SimClock()
    sim = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    sim.open()
    loop = TpcLoop(
        sim, policy, model=model, ik=IkController(model), clock=clock,
        config=LoopConfig(rate_hz=RATE_HZ, max_age_s=0.05),
    )
    res = loop.run()
    assert res.completed and res.stats.freezes == 0 and loop.channel.resumes == 1


CHILD = textwrap.dedent(
    """
    import json, os, signal, sys
    import numpy as np
    from tpc_hw.clock import MonotonicClock
    from tpc_hw.control.loop import TpcLoop
    from tpc_hw.control.settings import LoopConfig
    from tpc_hw.control.sources import CallbackCorrection
    from tpc_hw.robot.ik import IkController
    from tpc_hw.robot.kinematics import ArmModel
    from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
    from tests.control.test_resume import SpyArm, reaching_policy

    model = ArmModel("right")
    policy = reaching_policy(model, 4.0)
    clock = MonotonicClock()
    sim = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    sim.open()
    arm = SpyArm(sim)
    said = []

    def tell(t_ns, q, pose):  # once the arm moves fast, the process stops itself (SIGSTOP)
        if not said and np.abs(loop.channel.dq_prev).max() > 0.15:
            said.append(t_ns)
            print("moving", flush=True)
            os.kill(os.getpid(), signal.SIGSTOP)  # the parent sends SIGCONT 1 s later

    loop = TpcLoop(arm, policy, model=model, ik=IkController(model), clock=clock,
                   sources=[CallbackCorrection(tell)],
                   # a busy machine stalls a Python loop for tens of ms: only the 1 s stop
                   # below must count as a freeze, and a stall must not end the run
                   config=LoopConfig(rate_hz=100.0, max_age_s=0.5, freeze_s=0.3,
                                     hold_timeout_s=10.0))
    res = loop.run()
    json.dump({"completed": res.completed, "freezes": res.stats.freezes,
               "trips": sim.watchdog_trips,
               "sent": [[t, dq.tolist()] for t, dq in arm.sent]}, sys.stdout)
    """
)


def _stopped(pid: int) -> bool:
    """The process is in state T (stopped by a signal), from /proc/PID/stat."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] == "T"


def test_a_sigstopped_loop_resumes_from_the_measured_state():
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD], cwd=root, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # imports and policy fit take a while on a busy machine
        assert line.strip() == "moving"  # mid-reach; the child stops itself now
        deadline = time.monotonic() + 30.0
        while not _stopped(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _stopped(proc.pid)
        time.sleep(1.0)  # well past the arm's 0.1 s watchdog
        proc.send_signal(signal.SIGCONT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0
    r = json.loads(out)
    assert r["completed"] and r["trips"] >= 1 and r["freezes"] >= 1
    sent = [(int(t), np.array(dq)) for t, dq in r["sent"]]
    before, after, gap = first_after_gap(sent)
    assert gap >= 0.9
    assert np.abs(before).max() > 0.1
    assert np.abs(after).max() < 0.25 * np.abs(before).max()


def test_a_frozen_teleop_loop_resumes_from_the_measured_state(model):
    from tpc_hw.control.settings import TeleopConfig
    from tpc_hw.control.teleop import TeleopLoop
    from tpc_hw.sim_backends.imu import SimImu, SimImuConfig

    clock = JumpingClock(0.2, FREEZE_S)  # mid-motion (the arm peaks near 0.9 rad/s)
    sim = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    imu = SimImu(SimImuConfig(orientation_noise_rad=0.0), clock=clock, name="imu")
    sim.open()
    imu.open()
    imu.set_angles(np.zeros(7))
    arm = SpyArm(sim)
    tl = TeleopLoop(imu, arm, model=model, clock=clock, config=TeleopConfig(rate_hz=RATE_HZ))
    tl.calibrate()
    imu.set_angles(np.radians([40, 20, 10, 50, 0, 0, 0]))  # the teacher moves: the arm follows
    res = tl.run(3.0)
    assert res.completed and res.stats.freezes >= 1 and sim.watchdog_trips >= 1
    before, after, gap = first_after_gap(arm.sent)
    assert gap >= FREEZE_S
    assert np.abs(before).max() > 0.1
    assert np.abs(after).max() < 0.25 * np.abs(before).max()
