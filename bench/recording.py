"""Recorder throughput: SkinFrame (and arm JointState) payloads written per second.

Feeds codec payloads of simulated skin / arm samples, restamped at a stream rate (skin 20 Hz,
its device rate, and 5 kHz, the transport bench's target SkinFrame rate; arm 1 kHz, the sim
board rate), to ``Recorder.write_payload`` as fast as it takes them (bounded: ``--n`` payloads
and ``--max-s`` seconds), the way ``StreamRecorder`` does for each zenoh sample, and prints
payloads/s: the recorder keeps up with a stream if its rate is above the stream's. Before/after:
run this file with another checkout's interpreter from that checkout (it imports ``tpc_hw``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from tpc_hw.clock import SimClock
from tpc_hw.recording.writer import Recorder
from tpc_hw.registry import get_backend
from tpc_hw.samples import Stamp
from tpc_hw.transport import codec


def payloads(backend: str, n: int, stamp_step_s: float) -> list[bytes]:
    """``n`` payloads of 200 distinct sim samples, restamped ``stamp_step_s`` apart."""
    clock = SimClock()
    dev = get_backend(backend)(None, clock=clock, name="dev", seed=1)
    base = []
    with dev:
        while len(base) < 200:
            clock.advance_s(0.05)
            base.append(dev.read())
    return [codec.encode(dataclasses.replace(
        base[i % len(base)], stamp=Stamp(i, round(i * stamp_step_s * 1e9))))
        for i in range(n)]


def rate(topic: str, data: list[bytes], max_s: float) -> float:
    with tempfile.TemporaryDirectory() as d:
        rec = Recorder(Path(d) / "b.mcap")
        rec.write_payload(topic, data[0], log_time_ns=0)  # warm-up: the arm's URDF model loads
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
    # samples stamped at the sim devices' own rates: skin 20 Hz (every frame gets its Foxglove
    # twin), arm 1 kHz (its twins are decimated to VIEW_HZ), and skin stamped at 5 kHz, the
    # transport bench's target SkinFrame rate through a daemon and proxy
    for name, backend, topic, step in (("SkinFrame 20 Hz", "sim.skin", "tpc/b/skin/state", 0.05),
                                       ("SkinFrame 5 kHz", "sim.skin", "tpc/b/skin/state", 2e-4),
                                       ("JointState (arm)", "sim.arm", "tpc/b/arm/state", 0.001)):
        data = payloads(backend, args.n, step)
        r = rate(topic, data, args.max_s)
        print(f"recorder {name:<17} {len(data[0]):6d} B payload: {r:9.0f} payloads/s")
    print("(compare: the sim skin streams 20 Hz per device, bench/transport.py's target is "
          ">= 5000 SkinFrames/s through daemon + proxy)")


if __name__ == "__main__":
    main()
