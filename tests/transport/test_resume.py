"""Resume from the measured state (issue 12 finding 5): a frozen client (SIGSTOP) makes the
daemon's watchdog stop the arm; when the client thaws, its position stream, whose target ran
ahead meanwhile, must not make the arm jump to it at full speed.

The daemon runs in this process (sim arm on the monotonic clock) so the arm's velocity
reference can be sampled directly; the client is a real subprocess. Bounded waits only; the
assertion is on a speed ceiling, never on a duration.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.transport.servers import free_endpoint, sim_arm
from tpc_hw.robot.limits import icub_arm_limits
from tpc_hw.sim_backends.arm import SimArmConfig
from tpc_hw.transport.resume import OPEN_POS_TOL, ResumeGate, Setpoint
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import session_dict

REPO = Path(__file__).resolve().parents[2]
RIG = "resume"
ELBOW = 3

CLIENT = """
import sys, time, numpy as np
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
arm = RemoteDevice(RemoteConfig(protocol="arm", device="right_arm", rig=sys.argv[2],
                                connect=(sys.argv[1],), open_timeout_s=10.0)).open()
while arm.read().stamp.status.name != "OK":
    time.sleep(0.01)
q0 = arm.read().q.copy()
arm.activate()
t0 = time.monotonic()
print("streaming", flush=True)
for _ in range(6000):  # bounded: a minute at most
    q = q0.copy()
    q[3] = min(q0[3] + 0.1 * (time.monotonic() - t0), 1.7)  # the elbow target moves at 0.1 rad/s
    arm.send_position(q)
    time.sleep(0.01)
"""


@pytest.mark.integration
def test_a_thawed_position_stream_resumes_from_the_measured_state() -> None:
    ep = free_endpoint()
    arm = sim_arm()
    server = DeviceServer(arm, rig=RIG, session_conf=session_dict(listen=[ep]),
                          watchdog_s=0.2).start()
    client = subprocess.Popen([sys.executable, "-c", CLIENT, ep, RIG], stdout=subprocess.PIPE,
                              text=True, cwd=REPO)
    peak: list[float] = []
    sampling = threading.Event()
    done = threading.Event()

    def sample() -> None:
        for _ in range(20000):  # bounded
            if done.is_set():
                return
            if sampling.is_set():
                peak.append(abs(float(arm.commanded_velocity[ELBOW])))
            time.sleep(0.0005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        assert client.stdout is not None
        assert client.stdout.readline().startswith("streaming")
        deadline = time.monotonic() + 10.0
        while server.commands < 30 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.commands >= 30
        stops = server.watchdog_stops
        os.kill(client.pid, signal.SIGSTOP)  # frozen 1.5 s: the target runs 0.15 rad ahead
        deadline = time.monotonic() + 5.0
        while server.watchdog_stops == stops and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.watchdog_stops == stops + 1
        time.sleep(1.3)
        sampling.set()
        resumed_at = server.commands
        os.kill(client.pid, signal.SIGCONT)
        deadline = time.monotonic() + 5.0
        while server.commands < resumed_at + 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.commands >= resumed_at + 100  # a second of the resumed stream
        done.set()
        sampler.join(timeout=5.0)
        lim = arm.limits.dq_max[ELBOW]
        # the old daemon forwarded the jumped target: the elbow went at dq_max (1.745 rad/s)
        assert len(peak) > 100
        assert max(peak) < 0.5 * lim, (max(peak), lim)
        # then it catches the moving target up and follows the stream unchanged again
        deadline = time.monotonic() + 10.0
        while server.status()["resume_gate"] != "open" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.status()["resume_gate"] == "open"
    finally:
        done.set()
        if client.poll() is None:
            os.kill(client.pid, signal.SIGCONT)
            client.kill()
            client.wait(timeout=10)
        server.stop()


def _ramp(gate: ResumeGate, first: Setpoint, dt: float,
          max_ticks: int) -> tuple[list[float], float]:
    """The elbow's set-points: ``first`` (the gate's answer to the command at t = 0), then one
    per tick of ``dt`` until the gate opens (at most ``max_ticks``); and the last tick's time."""
    out, t = [first.values[ELBOW]], 0.0
    for _ in range(max_ticks):
        t += dt
        sp = gate.tick(t)
        if sp is None:
            break
        out.append(sp.values[ELBOW])
    return out, t


def test_a_velocity_target_ramps_from_the_measured_velocity() -> None:
    lim = icub_arm_limits("right")
    gate = ResumeGate(lim)
    target = np.zeros(7)
    target[ELBOW] = 1.5
    q = np.asarray(SimArmConfig().q0)
    dt = 0.005
    out, t = _ramp(gate, gate.command("velocity", target, q, np.zeros(7), 0.0), dt, 400)
    assert out[0] == 0.0  # starts from the measured (zero) velocity, not the target
    steps = np.diff(out)
    assert np.all(steps >= -1e-12)
    assert np.max(steps) <= gate.a_max[ELBOW] * dt + 1e-9
    assert out[-1] == pytest.approx(1.5) and not gate.closed
    # once open, commands pass unchanged; a stop closes it again
    assert gate.command("velocity", target, q, np.zeros(7), t).values[ELBOW] == 1.5
    gate.close()
    assert gate.command("velocity", target, q, np.zeros(7), t + dt).values[ELBOW] == 0.0


def test_a_position_target_is_approached_at_the_resume_speed() -> None:
    lim = icub_arm_limits("right")
    gate = ResumeGate(lim)
    q = np.asarray(SimArmConfig().q0)
    target = q.copy()
    target[ELBOW] += 0.3
    dt = 0.005
    p, _ = _ramp(gate, gate.command("position", target, q, np.zeros(7), 0.0), dt, 2000)
    assert p[0] == pytest.approx(q[ELBOW])
    assert np.max(np.abs(np.diff(p))) <= gate.v_max[ELBOW] * dt + 1e-9
    assert abs(p[-1] - target[ELBOW]) <= OPEN_POS_TOL and not gate.closed
