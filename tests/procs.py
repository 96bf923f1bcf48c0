"""Child processes of a test: never left running, every wait bounded."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from collections.abc import Iterator
from typing import Any

REAP_S = 10.0
"""How long a killed child may take to be reaped (s)."""


@contextlib.contextmanager
def reaped(proc: subprocess.Popen[Any]) -> Iterator[subprocess.Popen[Any]]:
    """Yield ``proc``; on the way out, however the block ends, SIGKILL and reap it if it still
    runs (``Popen``'s own context manager would wait for it unbounded)."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=REAP_S)


def kill_9(proc: subprocess.Popen[Any]) -> int:
    """A real ``kill -9`` (the child gets no chance to clean up), then reap; its return code."""
    proc.send_signal(signal.SIGKILL)
    return proc.wait(timeout=REAP_S)
