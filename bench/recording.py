"""Recorder throughput: SkinFrame (and arm JointState) payloads written per second.

Feeds codec payloads of the simulated skin / arm to ``Recorder.write_payload`` as fast as it
takes them (bounded: ``--n`` payloads and ``--max-s`` seconds), the way ``StreamRecorder`` does
for each zenoh sample, and prints payloads/s. Compare with the SkinFrame rate that
``bench/transport.py`` prints ("SkinFrames/s through daemon+proxy"): the recorder keeps up if
its rate is above it. Run the same script against another checkout (``PYTHONPATH=...``) for a
before/after figure.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tpc_hw.clock import SimClock
from tpc_hw.recording.writer import Recorder
from tpc_hw.registry import get_backend
from tpc_hw.transport import codec


def payloads(backend: str, n: int) -> list[bytes]:
    clock = SimClock()
    dev = get_backend(backend)(None, clock=clock, name="dev", seed=1)
    out = []
    with dev:
        while len(out) < n:
            clock.advance_s(0.01)
            out.append(codec.encode(dev.read()))
    return out


def rate(topic: str, data: list[bytes], max_s: float) -> float:
    with tempfile.TemporaryDirectory() as d:
        rec = Recorder(Path(d) / "b.mcap")
        t0 = time.perf_counter()
        k = 0
        for k, p in enumerate(data, 1):
            rec.write_payload(topic, p, log_time_ns=k)
            if time.perf_counter() - t0 > max_s:
                break
        dt = time.perf_counter() - t0
        rec.close()
    return k / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--max-s", type=float, default=10.0)
    args = ap.parse_args()
    for name, backend, topic in (("SkinFrame", "sim.skin", "tpc/b/skin/state"),
                                 ("JointState (arm)", "sim.arm", "tpc/b/arm/state")):
        data = payloads(backend, min(args.n, 2000))
        data = (data * (args.n // len(data) + 1))[: args.n]
        r = rate(topic, data, args.max_s)
        print(f"recorder {name:<17} {len(data[0]):6d} B payload: {r:9.0f} payloads/s")


if __name__ == "__main__":
    main()
