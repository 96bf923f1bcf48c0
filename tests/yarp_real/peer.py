"""A real YARP 3.5 peer (yarpserver + ``yarpdev --device controlBoard_nws_yarp --subdevice
fakeMotionControl``) for tests, run ONLY inside a network namespace that has nothing but
loopback (yarpserver always starts a multicast listener, shared/reference/yarp_controlboard.md
section 1.3). The YARP build comes from ``tools/build_yarp.sh`` (a cache folder outside the
repository). Every wait is bounded; processes are stopped by PID.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

NS_PORT = 10000
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 10.0


def default_prefix() -> Path:
    env = os.environ.get("TPC_HW_YARP_PREFIX")
    if env:
        return Path(env)
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "tpc-hw" / "yarp-3.5"


def is_built(prefix: Path) -> bool:
    return all((prefix / "bin" / exe).is_file() for exe in ("yarpserver", "yarpdev")) and (
        prefix / ".tpc-hw-built").is_file()


def only_loopback() -> bool:
    """True if this process's network namespace has no interface but ``lo`` (via netlink)."""
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, timeout=5)
    names = [line.split(":")[1].strip().split("@")[0] for line in out.stdout.splitlines() if line]
    return out.returncode == 0 and names == ["lo"]


def _query(port_name: str) -> bytes:
    """The name server's reply to ``NAME_SERVER query PORT`` (b"" if it cannot be asked)."""
    try:
        with socket.create_connection(("127.0.0.1", NS_PORT), timeout=0.5) as s:
            s.sendall(f"NAME_SERVER query {port_name}\n".encode())
            data = b""
            while b"*** end of message" not in data:
                part = s.recv(4096)
                if not part:
                    break
                data += part
    except OSError:
        return b""
    return data


def _registered(port_name: str) -> bool:
    """True once ``port_name`` has a registration: the port may not listen yet (below)."""
    return f"registration name {port_name} ".encode() in _query(port_name)


def _listening(port_name: str) -> bool:
    """True once ``port_name`` is registered AND its address accepts a TCP connection.

    YARP 3.5's ``Port::open`` registers the name first and only then listens
    (libYARP_os/src/yarp/os/Port.cpp: ``NetworkBase::registerContact`` before
    ``core.listen``), so a client that connects as soon as the name is registered can meet
    ``Connection refused``. The probe connects and closes without a header; the port drops
    such a connection."""
    m = re.search(rb"registration name (\S+) ip (\S+) port (\d+)", _query(port_name))
    if m is None or m.group(1).decode() != port_name:
        return False
    try:
        with socket.create_connection((m.group(2).decode(), int(m.group(3))), timeout=0.5):
            return True
    except OSError:
        return False


def _wait(cond, what: str, timeout_s: float = START_TIMEOUT_S) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"yarp peer: {what} not ready within {timeout_s} s")
        time.sleep(0.05)


class YarpPeer:
    """yarpserver on 127.0.0.1:10000 plus one fake 16-joint controlboard under ``name``."""

    def __init__(self, name: str = "/icubSim/right_arm", joints: int = 16,
                 prefix: Path | None = None) -> None:
        self.name, self.joints = name, joints
        self.prefix = prefix or default_prefix()
        self.home = Path(tempfile.mkdtemp(prefix="tpc-hw-yarp-"))
        self.server: subprocess.Popen | None = None
        self.device: subprocess.Popen | None = None
        self.device_starts = 0

    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        p = self.prefix
        env.update(PATH=f"{p / 'bin'}:{env.get('PATH', '')}", LD_LIBRARY_PATH=str(p / "lib"),
                   YARP_DATA_DIRS=str(p / "share" / "yarp"), HOME=str(self.home),
                   YARP_CONFIG_HOME=str(self.home / "config"),
                   YARP_DATA_HOME=str(self.home / "data"), YARP_CACHE_HOME=str(self.home / "cache"))
        return env

    def start(self) -> YarpPeer:
        if not only_loopback():
            raise RuntimeError("refusing to start yarpserver outside a network namespace that has "
                               "only loopback (run under `unshare -n`)")
        conf = self.home / "config"
        conf.mkdir(parents=True, exist_ok=True)
        (conf / "yarp.conf").write_text(f"127.0.0.1 {NS_PORT} yarp\n")
        log = open(self.home / "yarpserver.log", "wb")  # noqa: SIM115 - lives with the process
        self.server = subprocess.Popen(
            [str(self.prefix / "bin" / "yarpserver"), "--ip", "127.0.0.1", "--socket", str(NS_PORT),
             "--portdb", ":memory:", "--subdb", ":memory:"],
            env=self._env(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        _wait(lambda: _registered("/root"), "yarpserver")
        self.start_device()
        return self

    def start_device(self) -> None:
        self.device = self.spawn_board("controlBoard_nws_yarp", self.name)

    def spawn_board(self, device: str, name: str) -> subprocess.Popen:
        """Start one ``yarpdev --device DEVICE --subdevice fakeMotionControl`` under ``name``
        and wait until its ports are registered (stop it with :func:`terminate`)."""
        log = open(self.home / f"yarpdev{self.device_starts}.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(
            [str(self.prefix / "bin" / "yarpdev"), "--device", device,
             "--subdevice", "fakeMotionControl", "--name", name,
             "--GENERAL::Joints", str(self.joints)],
            env=self._env(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.device_starts += 1
        try:
            _wait(lambda: all(_listening(f"{name}/{p}") for p in ("rpc:i", "command:i",
                                                                  "state:o")), "yarpdev")
        except BaseException:
            terminate(proc)
            raise
        return proc

    def stop_device(self) -> None:
        if self.device is not None:
            terminate(self.device)
            self.device = None

    def restart_device(self) -> None:
        """Kill the board (every client connection dies) and start a fresh one."""
        self.stop_device()
        self.start_device()

    def freeze(self) -> None:
        if self.device is not None:
            os.kill(self.device.pid, signal.SIGSTOP)

    def unfreeze(self) -> None:
        if self.device is not None:
            os.kill(self.device.pid, signal.SIGCONT)

    def stop(self) -> None:
        self.unfreeze()
        self.stop_device()
        if self.server is not None:
            terminate(self.server)
            self.server = None

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
                         for p in sorted(self.home.glob("*.log")))


def terminate(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGCONT)
        proc.terminate()
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_TIMEOUT_S)
