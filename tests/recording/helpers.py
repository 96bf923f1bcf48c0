"""Make recordings from simulated devices on a simulated clock (deterministic, fast)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tpc_hw.clock import SimClock
from tpc_hw.recording.writer import Recorder
from tpc_hw.registry import get_backend
from tpc_hw.transport import keys


def record_sim(path: Path, protocol: str, *, rig: str = "rec", device: str | None = None,
               seconds: float = 2.0, step_s: float = 0.01) -> list[Any]:
    """Record a sim device of ``protocol`` for ``seconds``; returns the samples written."""
    device = device or protocol
    clock = SimClock()
    dev = get_backend(f"sim.{protocol}")(None, clock=clock, name=device, seed=3)
    written = []
    topic = keys.state_key(rig, device)
    with dev, Recorder(path) as rec:
        last = None
        for _ in range(round(seconds / step_s)):
            clock.advance_s(step_s)
            s = dev.read()
            if s.stamp.ok and s.stamp.seq != last:
                rec.write_sample(topic, s, log_time_ns=s.stamp.t_host_ns)
                written.append(s)
                last = s.stamp.seq
    return written
