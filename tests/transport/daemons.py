"""Real daemon processes for the transport tests: ``python -m tpc_hw serve ...`` on loopback.

Every wait is bounded; :meth:`Daemon.kill` sends a real SIGKILL. Ports are picked by binding to
port 0 (:func:`tpc_hw.transport.zenoh_config.free_port`).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tpc_hw.transport.zenoh_config import free_port


def write_rig(folder: str | Path, name: str, devices: dict[str, dict[str, Any]]) -> Path:
    """A rig TOML with ``[rig] name`` and one ``[devices.X]`` table per entry (flat values)."""
    lines = [f'[rig]\nname = "{name}"\nclock = "monotonic"\n']
    for dev, table in devices.items():
        lines.append(f"[devices.{dev}]")
        for k, v in table.items():
            lines.append(f"{k} = {_toml(v)}")
        lines.append("")
    path = Path(folder) / f"{name}.toml"
    path.write_text("\n".join(lines))
    return path


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


class Daemon:
    """One ``tpc-hw serve`` subprocess listening on ``endpoint``."""

    def __init__(self, rig_path: str | Path, devices: Sequence[str], endpoint: str | None = None,
                 extra: Sequence[str] = (), *,
                 command: Sequence[str] = (sys.executable, "-m", "tpc_hw"),
                 env: dict[str, str] | None = None, cwd: str | Path | None = None) -> None:
        """``command`` is how ``tpc-hw`` is run (an installed ``.../bin/tpc-hw``, say), in
        ``env`` (default: this process's) and ``cwd``."""
        self.rig_path = str(rig_path)
        self.devices = list(devices)
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.extra = list(extra)
        self.command = list(command)
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.cwd = cwd
        self.proc: subprocess.Popen[str] | None = None
        self._log = tempfile.NamedTemporaryFile(  # noqa: SIM115 (lives as long as the daemon)
            "w+", prefix="tpc-serve-", suffix=".log", delete=False)

    def start(self) -> Daemon:
        self.proc = subprocess.Popen(
            [*self.command, "serve", *self.devices, "--rig", self.rig_path,
             "--listen", self.endpoint, "--log-level", "info", *self.extra],
            stdout=subprocess.PIPE, stderr=self._log, text=True, env=self.env, cwd=self.cwd)
        return self

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Block until the daemon prints its ``ready`` line (bounded generously: a loaded host
        takes seconds to import and start it)."""
        assert self.proc is not None and self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"daemon exited with {self.proc.returncode}: {self.log()}")
            r, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if r and self.proc.stdout.readline().startswith("ready"):
                return
        raise TimeoutError(f"daemon not ready within {timeout_s} s: {self.log()}")

    def log(self) -> str:
        self._log.flush()
        return Path(self._log.name).read_text()[-3000:]

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive:
            assert self.proc is not None
            self.proc.send_signal(sig)

    def freeze(self) -> None:
        """SIGSTOP: the process hangs (no samples, no replies; the TCP link stays up)."""
        self.signal(signal.SIGSTOP)

    def thaw(self) -> None:
        self.signal(signal.SIGCONT)

    def kill(self) -> int:
        """SIGKILL and reap (bounded)."""
        assert self.proc is not None
        self.thaw()
        self.signal(signal.SIGKILL)
        return self.proc.wait(timeout=10)

    def terminate(self, timeout_s: float = 10.0) -> int:
        """SIGTERM and wait (bounded); SIGKILL if it does not exit in time."""
        assert self.proc is not None
        self.thaw()
        self.signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
            raise

    def close(self) -> None:
        if self.alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.terminate(5.0)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()
        with contextlib.suppress(OSError):
            os.unlink(self._log.name)

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
