"""``icub.yarp_ft`` against the real YARP 3.5.0 ``analogServer`` + ``fakeAnalogSensor``.

Not collected by a plain ``pytest`` run (no ``test_`` prefix): test_real_yarp_ft.py runs it
inside a loopback-only network namespace. YARP 3.5.0's fakeAnalogSensor has ONE channel whose
value is its clock (``out[0] = Time::now()``, src/devices/fakeAnalogSensor), so this peer checks
the wire (port names, Vector, Stamp envelope) and that a vector of the wrong size never becomes
a wrench. The six-value path is checked with YARP's own ``yarp write`` publishing six floats
on ``/icub/right_arm/analog:o`` (a float64 Bottle has a Vector's bytes; no envelope). Waits are
bounded polls.
"""

from __future__ import annotations

import subprocess
import time

import pytest

from tests.yarp_real.peer import NS_PORT, YarpPeer, _listening, _wait, terminate
from tests.yarp_real.real_checks import wait_for
from tpc_hw.drivers.yarp.ft import IcubYarpFt, IcubYarpFtConfig
from tpc_hw.samples import Status

PORT = "/icubSim/right_arm/analog:o"


class AnalogPeer(YarpPeer):
    """yarpserver plus ``yarpdev --device analogServer --subdevice fakeAnalogSensor``."""

    def start_device(self) -> None:
        log = open(self.home / "yarpdev-analog.log", "wb")  # noqa: SIM115 - lives with it
        self.device = subprocess.Popen(
            [str(self.prefix / "bin" / "yarpdev"), "--device", "analogServer",
             "--subdevice", "fakeAnalogSensor", "--name", self.name, "--period", "10"],
            env=self._env(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            _wait(lambda: _listening(self.name) and _listening(f"{self.name}/rpc:i"),
                  "analogServer")
        except BaseException:
            terminate(self.device)
            raise


@pytest.fixture(scope="module")
def peer() -> AnalogPeer:
    p = AnalogPeer(name=PORT).start()
    try:
        yield p
    finally:
        logs = p.logs()
        p.stop()
        print(logs[-1500:])


def _driver(**kw: object) -> IcubYarpFt:
    return IcubYarpFt(IcubYarpFtConfig(name_server=f"127.0.0.1:{NS_PORT}", port=PORT, **kw))


def test_real_analog_server_stream_is_a_stamped_vector(peer: AnalogPeer) -> None:
    ft = _driver()
    with ft:
        wait_for(lambda: len(ft.last_vector) > 0 and ft.last_envelope != "")
        first = ft.last_envelope.split()
        wait_for(lambda: ft.last_envelope.split()[0] != first[0])
        count0, count1 = int(first[0]), int(ft.last_envelope.split()[0])
        t_env = float(ft.last_envelope.split()[1])
        value = ft.last_vector[0]
    assert count1 > count0  # the Stamp count of analogServer's envelope goes up
    assert abs(t_env - time.time()) < 5.0  # the Stamp time is the sender's (wall) clock
    assert abs(value - time.time()) < 5.0  # fakeAnalogSensor's one value: Time::now()


def test_real_one_channel_vector_is_never_a_wrench(peer: AnalogPeer) -> None:
    ft = _driver()
    with ft:
        wait_for(lambda: ft.layout_errors >= 10)
        sample = ft.read()
    assert len(ft.last_vector) == 1
    assert sample.stamp.status is Status.WAITING_FOR_FIRST_READ
    assert ft.messages == 0


def test_real_peer_restart_puts_the_driver_in_error_and_recover_reconnects(
        peer: AnalogPeer) -> None:
    ft = _driver()
    with ft:
        wait_for(lambda: ft.layout_errors >= 1)
        peer.stop_device()
        wait_for(lambda: _read_fails(ft))
        peer.start_device()
        ft.recover()
        n = ft.layout_errors
        wait_for(lambda: ft.layout_errors > n)


def _read_fails(ft: IcubYarpFt) -> bool:
    try:
        ft.read()
    except Exception:  # noqa: BLE001 - any DeviceError: the connection is gone
        return True
    return False


WRENCH = (1.5, -2.0, 18.25, 0.125, -0.5, 0.0625)
"""Fx Fy Fz (N), Tx Ty Tz (N·m) that ``yarp write`` publishes (each exact in binary)."""


def test_real_yarp_write_six_floats_on_the_arm_port_is_the_wrench(peer: AnalogPeer) -> None:
    """The six-value path with a real YARP 3.5 sender: ``yarp write`` (the companion's
    ``Companion::write``: one ``Bottle::fromString`` a stdin line, ``port.write(bot)``, no
    envelope) registers ``/icub/right_arm/analog:o`` (the driver's default port) and publishes
    six floats: a Bottle of float64 only is written specialised (``BottleImpl::synch``: tag
    LIST|FLOAT64, count, raw doubles), the bytes of a ``yarp::sig::Vector`` (``VectorBase::
    write``). No Stamp envelope: the driver's documented behaviour is ``t_device_s`` None."""
    name = IcubYarpFtConfig().port
    writer = subprocess.Popen([str(peer.prefix / "bin" / "yarp"), "write", name],
                              env=peer._env(), stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: _listening(name), timeout_s=10.0)
        ft = IcubYarpFt(IcubYarpFtConfig(name_server=f"127.0.0.1:{NS_PORT}"))
        with ft:
            line = (" ".join(repr(v) for v in WRENCH) + "\n").encode()
            deadline = time.monotonic() + 10.0
            while ft.messages < 3 and time.monotonic() < deadline:  # bounded: 10 s, 1000 lines
                assert writer.stdin is not None
                writer.stdin.write(line)
                writer.stdin.flush()
                time.sleep(0.01)
            sample = ft.read()
            envelope, layout_errors = ft.last_envelope, ft.layout_errors
    finally:
        if writer.stdin is not None:
            writer.stdin.close()
        terminate(writer)
    assert sample.stamp.status is Status.OK
    assert sample.force.tolist() == list(WRENCH[:3])
    assert sample.torque.tolist() == list(WRENCH[3:])
    assert sample.frame == "r_arm_ft"
    assert sample.stamp.t_device_s is None and envelope == ""  # yarp write sends no envelope
    assert layout_errors == 0
