"""What the lab view observes, without a browser: device proxies, the TPC loop tap, the
teleoperation pause, and the ``tpc-hw view`` command's loopback rule."""

from __future__ import annotations

import numpy as np
import pytest

from tests.view.helpers import taught_policy
from tpc_hw.cli import main
from tpc_hw.control import workflow
from tpc_hw.control.rig_session import RigSession
from tpc_hw.control.settings import TeleopConfig
from tpc_hw.control.teleop import TeleopLoop
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.view.probe import PAUSE_REASON, LiveState, ObservedDevice, observe_session


class _Pads:
    protocol = "touchpads"
    name = "pads"

    def __init__(self) -> None:
        self.reads = 0
        self.state = type("S", (), {"value": "active"})()
        self.extra = "forwarded"

    def read(self):
        from tpc_hw.samples import Stamp, TouchFrame

        self.reads += 1
        z = np.zeros(5)
        return TouchFrame(Stamp(self.reads, 0), z + 1.0, z, np.zeros(5, bool))


def test_the_view_never_reads_a_device_a_loop_is_reading():
    state = LiveState()
    dev = _Pads()
    obs = ObservedDevice(dev, state)
    assert obs.extra == "forwarded"
    obs.read()  # the loop's read: seen by the view
    assert state.touch is not None and state.touch_motion[:, 0].tolist() == [1.0] * 5
    obs.poll()  # just read by the loop: the view must not consume the pads' motion
    assert dev.reads == 1
    obs.last_read_wall -= 10.0  # nobody has read it for a while: the view reads it
    obs.poll()
    assert dev.reads == 2


@pytest.fixture(scope="module")
def policy():
    return taught_policy("right")


def test_loop_tap_sees_every_correction_and_the_final_delta(policy):
    pol, ds = policy
    state = LiveState()
    with RigSession.open(None, only=("right_arm", "touchpads")) as s:
        observe_session(s, state)
        swipes = [workflow.SwipeSpec(0, 0.0, -300.0, 0.5, 0.4)]
        res = workflow.execute(s, pol, ds, swipes=swipes, on_loop=state.watch_loop)
    w = state.current()
    assert res.completed and res.corrected.any()
    assert w.kind == "tpc" and w.side == "right" and len(w.corrections) > 0
    np.testing.assert_allclose(w.delta, res.deltas[-1], atol=1e-12)
    assert w.mean_path is not None and w.mean_path.shape[1] == 3
    assert w.cycles >= len(res.taus) and w.commanded is not None
    assert "right_arm" in state.joints  # the measured joints the loop read


class _ArmReads:
    """The arm as the loop reads it: pauses the view at read ``at[0]``, resumes at ``at[1]``."""

    def __init__(self, arm, state: LiveState, at: tuple[int, int]) -> None:
        self._arm, self._state, self.at = arm, state, at
        self.n = 0
        self.q: dict[int, np.ndarray] = {}

    def __getattr__(self, name):
        return getattr(self._arm, name)

    def read_latest(self, max_age_s):
        self.n += 1
        if self.n == self.at[0]:
            assert self._state.pause()
        elif self.n == self.at[1]:
            assert self._state.resume()
        s = self._arm.read_latest(max_age_s)
        self.q[self.n] = np.asarray(s.q, dtype=float).copy()
        return s


def test_view_pauses_and_resumes_a_teleoperation_loop_with_its_own_methods():
    state = LiveState()
    with RigSession.open(None, only=("right_arm", "imu")) as s:
        observe_session(s, state)
        imu, arm = s.require("imu"), s.arm("right")
        imu.set_angles(np.zeros(7))
        loop = TeleopLoop(imu, arm, model=ArmModel("right"), clock=s.clock,
                          config=TeleopConfig(hold_timeout_s=5.0))
        loop.calibrate()
        state.watch_loop(loop)
        imu.set_angles(np.array([0.6, 0.4, 0.0, 0.9, 0.0, 0.0, 0.0]))  # the teacher moves
        reads = loop.arm = _ArmReads(arm, state, (30, 60))
        res = loop.run(1.0)
    assert res.completed
    assert [h.reason for h in res.holds] == [f"paused: {PAUSE_REASON}"]
    assert res.holds[0].released_ns is not None
    # still while paused (the hold stops the arm), moving again after the resume
    pause_moves = np.abs(reads.q[59] - reads.q[50]).max()
    after_moves = np.abs(reads.q[90] - reads.q[60]).max()
    assert pause_moves < 1e-3 and after_moves > 5e-3, (pause_moves, after_moves)
    # rows are recorded only while the arm follows: the paused cycles left none
    assert len(res.demonstration) == reads.n - (60 - 30)


def test_view_refuses_a_non_loopback_address(capsys):
    assert main(["view", "--host", "0.0.0.0", "--max-s", "0"]) == 2  # an input error
    assert "not a loopback address" in capsys.readouterr().err
