"""SIGINT and SIGTERM mid-motion stop the arm and end the command with 128 + signal
(issue 12, finding 6). Real subprocesses, real signals; every wait is bounded.

``execute``, ``teach`` and ``up --policy`` run a sim rig on the monotonic clock (real time), so
the signal lands while the TPC or teleoperation loop is driving the arm; the command must not
report success, must exit 130/143 and must say the arm was measured still after the stop.
``serve`` is checked from a client: the last arm state the daemon published is at rest.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.sim_rig import teach_and_derive, write_sim_rig
from tests.transport.daemons import Daemon, write_rig
from tpc_hw.cli import signals
from tpc_hw.errors import DeviceError
from tpc_hw.samples import Status
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice

REPO = Path(__file__).resolve().parents[2]
SIGS = [signal.SIGINT, signal.SIGTERM]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A policy taught on the sim clock (fast) and a real-time copy of the rig to run it on."""
    d = tmp_path_factory.mktemp("signals")
    teach_and_derive(write_sim_rig(d / "sim.toml", "sig"), d, demos=2, duration_s=6.0,
                     rest_s=0.2, k_max=2)
    write_sim_rig(d / "rt.toml", "sig", clock="monotonic")
    return d


class Cli:
    def __init__(self, *args: str) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tpc_hw", *args],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.out = ""

    def wait_for(self, needle: str, timeout_s: float = 90.0) -> None:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while needle not in self.out:
            left = deadline - time.monotonic()
            assert left > 0 and self.proc.poll() is None, f"no {needle!r}: {self.out}"
            r, _, _ = select.select([self.proc.stdout], [], [], min(left, 0.5))
            if r:
                self.out += self.proc.stdout.readline()

    def interrupt(self, sig: int, after_s: float) -> tuple[int, str, str]:
        time.sleep(after_s)  # into the motion (the run lasts several seconds)
        assert self.proc.poll() is None, "finished before the signal"
        self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=10)
            raise AssertionError(f"did not exit after {sig!r}: {err}") from None
        return self.proc.returncode, self.out + out, err


def _stopped_cleanly(code: int, err: str, sig: int, command: str) -> None:
    assert code == 128 + sig, err
    assert "Traceback" not in err, err
    assert f"tpc-hw {command}: {signal.Signals(sig).name}: arm stopped: right_arm still" in err, err


POLICY_RUNS = [  # (command, the line it prints once moving, what only a success prints)
    ("execute", "execute: running", "execution:"),
    ("up", "up: running", "execution over zenoh"),
]


@pytest.mark.parametrize(("command", "running", "success"), POLICY_RUNS,
                         ids=[r[0] for r in POLICY_RUNS])
@pytest.mark.parametrize("sig", SIGS, ids=lambda s: signal.Signals(s).name)
def test_a_policy_run_stops_the_arm_on_a_signal(files, command, running, success, sig):
    """``execute`` and ``up --policy``: the signal lands in the TPC loop."""
    cli = Cli(command, "--rig", str(files / "rt.toml"), "--policy", str(files / "policy.npz"))
    cli.wait_for(running)
    code, out, err = cli.interrupt(sig, 1.5)
    _stopped_cleanly(code, err, sig, command)
    assert success not in out  # no success report


@pytest.mark.parametrize("sig", SIGS, ids=lambda s: signal.Signals(s).name)
def test_teach_stops_the_arm_on_a_signal(files, tmp_path, sig):
    out_file = tmp_path / "demos.npz"
    cli = Cli(
        "teach",
        "--rig",
        str(files / "rt.toml"),
        "--out",
        str(out_file),
        "--demos",
        "1",
        "--duration",
        "6.0",
        "--rest",
        "0.2",
    )
    cli.wait_for("recording")
    code, out, err = cli.interrupt(sig, 1.0)
    _stopped_cleanly(code, err, sig, "teach")
    assert "wrote" not in out


def test_up_without_a_policy_ends_on_a_signal(files):
    cli = Cli("up", "--rig", str(files / "rt.toml"))
    cli.wait_for("daemon(s)")
    code, _, err = cli.interrupt(signal.SIGTERM, 0.5)
    assert code == 128 + signal.SIGTERM and "Traceback" not in err


VEL = np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("sig", SIGS, ids=lambda s: signal.Signals(s).name)
def test_serve_stops_the_arm_before_it_exits(tmp_path, sig):
    rig = write_rig(
        tmp_path,
        "sigserve",
        {"right_arm": {"backend": "sim.arm", "side": "right", "rate_hz": 200.0, "watchdog_s": 5.0}},
    )
    with Daemon(rig, ["right_arm"], extra=["--watchdog", "5.0"]) as daemon:
        daemon.wait_ready()
        cfg = RemoteConfig(
            protocol="arm",
            device="right_arm",
            rig="sigserve",  # type: ignore[arg-type]
            connect=(daemon.endpoint,),
            stale_after_s=0.2,
            open_timeout_s=10.0,
        )
        arm = RemoteDevice(cfg).open()
        try:
            arm.activate()
            moving = 0.0
            for _ in range(300):  # bounded: ~3 s
                arm.send_velocity(VEL)
                s = arm.read()
                if s.stamp.status is Status.OK:
                    moving = float(np.max(np.abs(s.dq)))
                if moving > 0.1:
                    break
                time.sleep(0.01)
            assert moving > 0.1  # mid-motion
            daemon.signal(sig)
            last_dq = None
            for _ in range(1000):  # bounded: ~10 s; the client keeps commanding meanwhile
                with contextlib.suppress(DeviceError):
                    arm.send_velocity(VEL)
                try:
                    s = arm.read()
                except DeviceError:  # the proxy saw the daemon go
                    break
                if s.stamp.status is Status.OK:
                    last_dq = float(np.max(np.abs(s.dq)))
                elif not daemon.alive:
                    break
                time.sleep(0.01)
            assert daemon.proc is not None
            assert daemon.proc.wait(timeout=10) == 128 + sig
            assert last_dq is not None and last_dq < 0.02, f"last published |dq| {last_dq}"
            assert "arm stopped" in daemon.log()
        finally:
            arm.close()


IN_A_CALLBACK = """
import ctypes, signal, sys
from tpc_hw.cli import signals
signals.install()  # what `tpc-hw ...` does for every command
libc = ctypes.CDLL(None)
CMP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))
calls = answered = 0
def cmp(a, b):  # called back by C, as numba's compiler calls back while a kernel compiles
    global calls, answered
    calls += 1
    if calls == 1:
        signal.raise_signal(int(sys.argv[1]))  # the handler runs here, inside the C call
    answered += 1
    return a[0] - b[0]
values = (ctypes.c_int * 64)(*range(64, 0, -1))
try:
    libc.qsort(values, 64, ctypes.sizeof(ctypes.c_int), CMP(cmp))
    for _ in range(10**6):  # bounded: the interrupt must land before this ends
        len(values)
    print("not interrupted", flush=True)
except KeyboardInterrupt as exc:  # as tpc_hw.cli.main does
    print("interrupted after", calls, "calls,", answered, "answered", flush=True)
    sys.exit(signals.exit_code(exc))
"""


@pytest.mark.parametrize("sig", SIGS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_inside_a_c_callback_still_interrupts_after_the_call(sig):
    """CPython cannot raise out of a ctypes callback (it prints the exception and the C call
    goes on); the interrupt must not be lost: it lands once the C call has returned, and the
    callbacks in between are not disturbed."""
    res = subprocess.run([sys.executable, "-c", IN_A_CALLBACK, str(int(sig))], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 128 + sig, res.stdout + res.stderr
    _, calls, _, answered, _ = res.stdout.split(maxsplit=1)[1].split()
    # only the callback the signal landed in was cut (CPython's doing); the C call went on
    assert int(calls) > 1 and int(answered) == int(calls) - 1, res.stdout
    assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr, res.stderr


def test_a_swallowed_interrupt_is_pending_until_checked_and_is_not_a_second_signal():
    latch = signals.SignalLatch()
    latch.check()  # nothing pending: no-op
    with pytest.raises(signals.Interrupted) as first:
        latch(signal.SIGTERM, None)
    assert latch.was_swallowed(first.value) and latch.pending
    assert not latch.was_swallowed(first.value)  # once per raise
    assert not latch.was_swallowed(signals.Interrupted(signal.SIGTERM))  # not raised by it
    with pytest.raises(signals.Interrupted) as again:
        latch.check()  # a loop's check delivers it
    assert again.value.signum == signal.SIGTERM and not latch.pending
    latch(signal.SIGINT, None)  # a second signal while the stop runs: counted, not raised
    assert latch.ignored == 1 and latch.signum == signal.SIGTERM
