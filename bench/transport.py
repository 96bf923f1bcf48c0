"""Transport benchmark: latency and throughput of samples through a daemon and a remote proxy,
beside raw zenoh-python, in the same run, at SkinFrame and JointState sizes.

Both paths cross a process boundary on loopback TCP (peer mode, scouting off): a publisher
subprocess and this process as the subscriber. Latency = receive time minus the time the
sample was taken (``time.monotonic_ns``, one clock for both processes on Linux), with samples
paced at 1 kHz in 5 alternating rounds per path (the verdict: the median of the tpc rounds'
p50 over the median of the raw rounds' p50; each round's own ratio is printed beside);
throughput = samples received per second with the publisher running flat out for 2 s.

* raw: ``publisher.put(bytes)`` of the payload size -> subscriber callback ``to_bytes()``.
* tpc: a DeviceServer reading a device (pre-built frames, a fresh stamp per read), codec
  encode, put -> RemoteDevice header check, store, listener (the moment ``read()`` can return
  the sample; ``read()`` then validates and decodes it, cost printed beside).

Also printed: the CPU time of each stage the transport adds (the daemon's read + encode, the
proxy's header check and read(), the arm command's sign and verify), measured in process.

Targets (issue 7): tpc p50 latency <= 1.5 x raw; >= 5000 SkinFrames/s through the proxy.
Run: ``./run bench transport`` (``--quick`` for a short run).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from tpc_hw.interfaces import Device  # noqa: E402
from tpc_hw.kinds import get_kind  # noqa: E402
from tpc_hw.samples import JointState, SkinFrame, Stamp  # noqa: E402
from tpc_hw.transport import codec  # noqa: E402
from tpc_hw.transport.zenoh_config import free_port, open_session, session_dict  # noqa: E402

RIG = "bench"


def make_frame(kind: str) -> Any:
    rng = np.random.default_rng(0)
    if kind == "skin":
        n = 360
        return SkinFrame(Stamp(0, 0), rng.integers(0, 256, n, dtype=np.uint8),
                         rng.random(n) * 255, rng.integers(0, 12, (n, 3)).astype(np.int32),
                         np.ones(n, dtype=bool))
    return JointState(Stamp(0, 0), rng.normal(size=7), rng.normal(size=7),
                      tuple(f"j{i}" for i in range(7)))


class BenchDevice(Device):
    """Produces a new sample (pre-built arrays, fresh stamp) on every read, built as a driver
    builds one: the sample class called with the stamp and the arrays."""

    def __init__(self, kind: str, name: str) -> None:
        super().__init__(None, name=name)
        self.protocol = kind if kind == "skin" else "imu"  # imu: no arm command path needed
        self._frame = make_frame(kind)
        self._cls = type(self._frame)
        self._arrays = tuple(getattr(self._frame, f.name) for f in dataclasses.fields(self._frame)
                             if f.name != "stamp")
        self._seq = 0
        if kind == "skin":
            self.taxel_ids = self._frame.taxel_ids

    def _read(self) -> Any:
        self._seq += 1
        return self._cls(Stamp(self._seq, time.monotonic_ns()), *self._arrays)

    def calibrate_baseline(self, duration_s: float = 1.0) -> None:
        pass


# -- publisher side (subprocess) -------------------------------------------------------------
def publisher(mode: str, kind: str, endpoint: str, rate_hz: float, seconds: float) -> None:
    s = open_session(session_dict(listen=[endpoint]))
    if mode == "raw":
        size = len(codec.encode(make_frame(kind)))
        pub = s.declare_publisher(f"bench/raw/{kind}")
        body = bytes(size - 8)
        print("ready", flush=True)
        sys.stdin.readline()
        t_end = time.monotonic() + seconds
        period = 0.0 if rate_hz <= 0 else 1.0 / rate_hz
        nxt = time.monotonic()
        while time.monotonic() < t_end:
            pub.put(time.monotonic_ns().to_bytes(8, "little") + body)
            if period:
                nxt += period
                d = nxt - time.monotonic()
                if d > 0:
                    time.sleep(d)
    else:
        from tpc_hw.transport.server import DeviceServer

        dev = BenchDevice(kind, kind)
        server = DeviceServer(dev, rig=RIG, session=s, rate_hz=rate_hz if rate_hz > 0 else 1e6)
        # publish only after the go line: start() runs the publishing thread
        print("ready", flush=True)
        sys.stdin.readline()
        server.start()
        time.sleep(seconds)
        server.stop()
    s.close()


# -- subscriber side -------------------------------------------------------------------------
def _spawn(mode: str, kind: str, endpoint: str, rate_hz: float, seconds: float) -> Any:
    p = subprocess.Popen([sys.executable, __file__, "--role", "pub", "--mode", mode, "--kind",
                          kind, "--endpoint", endpoint, "--rate", str(rate_hz), "--seconds",
                          str(seconds)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout is not None and p.stdout.readline().startswith("ready")
    return p


def run_raw(kind: str, rate_hz: float, seconds: float) -> tuple[np.ndarray, float]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    lat: list[int] = []
    times: list[float] = []
    p = _spawn("raw", kind, ep, rate_hz, seconds)
    s = open_session(session_dict(connect=[ep]))

    def cb(sample: Any) -> None:
        data = sample.payload.to_bytes()
        lat.append(time.monotonic_ns() - int.from_bytes(data[:8], "little"))
        times.append(time.monotonic())

    sub = s.declare_subscriber(f"bench/raw/{kind}", cb)
    time.sleep(0.5)  # link up and subscription propagated
    assert p.stdin is not None
    p.stdin.write("go\n")
    p.stdin.flush()
    p.wait(timeout=seconds + 30)
    time.sleep(0.2)
    sub.undeclare()
    s.close()
    return _summarise(lat, times)


def run_tpc(kind: str, rate_hz: float, seconds: float) -> tuple[np.ndarray, float]:
    from tpc_hw.transport.remote import RemoteConfig, RemoteDevice, log

    # each round's publisher ends before the proxy closes: its "daemon gone" is expected here
    log.setLevel(logging.ERROR)

    ep = f"tcp/127.0.0.1:{free_port()}"
    lat: list[int] = []
    times: list[float] = []
    p = _spawn("tpc", kind, ep, rate_hz, seconds)
    assert p.stdin is not None
    p.stdin.write("go\n")
    p.stdin.flush()
    protocol = "skin" if kind == "skin" else "imu"
    dev = RemoteDevice(RemoteConfig(protocol=protocol, device=kind, rig=RIG,  # type: ignore[arg-type]
                                    connect=(ep,), open_timeout_s=20.0))
    if protocol == "imu":
        dev._kind = get_kind("arm")  # the bench streams JointState payloads as an "imu" device
    t_ready = [0.0]

    def listener(stamp: Any, rx_ns: int) -> None:
        if t_ready[0] and time.monotonic() >= t_ready[0]:
            lat.append(rx_ns - stamp.t_host_ns)
            times.append(time.monotonic())

    dev.add_listener(listener)
    dev.open()
    t_ready[0] = time.monotonic()
    p.wait(timeout=seconds + 30)
    time.sleep(0.2)
    rejected = dev.rejected.total
    dev.close()
    if rejected:
        print(f"  (proxy rejected {rejected} payloads: {dev.rejected.last})")
    return _summarise(lat, times)


def _cpu_us(fn: Any, n: int = 2000) -> float:
    """CPU time of one ``fn()`` (us): the best of 5 runs of ``n`` calls (time.process_time)."""
    best = float("inf")
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, time.process_time() - t0)
    return best / n * 1e6


def stage_cpu(kind: str) -> dict[str, float]:
    """CPU time of each stage our transport adds to raw zenoh, measured in this process with no
    network: the daemon's read + encode, the proxy's header check on arrival and its read()
    (decode + restamp); for JointState also the arm command path (client encode + HMAC sign,
    daemon HMAC verify + decode)."""
    from tpc_hw.transport.auth import ClientSession, OwnerSession

    dev = BenchDevice(kind, kind)
    dev.open()
    frame = dev.read()
    payload = codec.encode(frame)
    stamp = Stamp(1, 2)
    out = {"daemon read+encode": _cpu_us(lambda: codec.encode(dev.read())),
           "proxy header check": _cpu_us(lambda: codec.peek_header(payload)),
           "proxy read(): decode + restamp": _cpu_us(
               lambda: codec.restamp(codec.decode(payload), stamp))}
    if kind != "skin":
        owner = OwnerSession("bench")
        client = ClientSession(owner.session_id, owner.secret)
        values = np.zeros(7)
        cmd = codec.encode(codec.ArmCommand(stamp, "velocity", values))
        proofs = iter([client.sign_command(cmd) for _ in range(5 * 2000)])
        out["command encode+sign"] = _cpu_us(lambda: client.sign_command(
            codec.encode(codec.ArmCommand(stamp, "velocity", values))))
        out["command verify+decode"] = _cpu_us(
            lambda: (owner.verify_command(cmd, next(proofs)), codec.decode(cmd)))
    dev.close()
    return out


def _summarise(lat: list[int], times: list[float]) -> tuple[np.ndarray, float]:
    a = np.asarray(lat, dtype=float) * 1e-3  # us
    if len(times) < 2:
        return a, 0.0
    # steady-state rate: drop the first and last 10 % of the arrival window
    t = np.asarray(times)
    lo, hi = np.quantile(t, [0.1, 0.9])
    inside = np.count_nonzero((t >= lo) & (t <= hi))
    return a, inside / max(hi - lo, 1e-9)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", default="bench")
    ap.add_argument("--mode", default="raw")
    ap.add_argument("--kind", default="skin")
    ap.add_argument("--endpoint", default="")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default="", help="also write the figures to this JSON file")
    args = ap.parse_args()
    if args.role == "pub":
        publisher(args.mode, args.kind, args.endpoint, args.rate, args.seconds)
        return 0
    lat_s = 1.0 if args.quick else 2.0
    thr_s = 1.0 if args.quick else 2.0
    rounds = 1 if args.quick else 5
    print(f"transport bench: loopback TCP, peer mode, publisher in a subprocess "
          f"(pid {os.getpid()} subscribes); latency at 1 kHz, {rounds} alternating round(s) of "
          f"{lat_s} s per path (median of the rounds' p50/p99); throughput flat out for {thr_s} s")
    results: dict[str, Any] = {}
    ok = True
    for kind in ("skin", "joint"):
        size = len(codec.encode(make_frame(kind)))
        row: dict[str, Any] = {"payload_bytes": size}
        runs: dict[str, list[np.ndarray]] = {"raw": [], "tpc": []}
        for _ in range(rounds):  # alternate so that machine load hits both paths alike
            for mode, fn in (("raw", run_raw), ("tpc", run_tpc)):
                runs[mode].append(fn(kind, 1000.0, lat_s)[0])
        for mode, fn in (("raw", run_raw), ("tpc", run_tpc)):
            _, thr = fn(kind, 0.0, thr_s)
            row[mode] = {"n": int(sum(len(a) for a in runs[mode])),
                         "p50_us": float(np.median([np.median(a) for a in runs[mode]])),
                         "p99_us": float(np.median([np.quantile(a, 0.99) for a in runs[mode]])),
                         "per_s": thr}
        row["cpu_us"] = stage_cpu(kind)
        row["read_decode_us"] = row["cpu_us"]["proxy read(): decode + restamp"]
        ratio = row["tpc"]["p50_us"] / row["raw"]["p50_us"]
        row["p50_ratio"] = ratio
        # each round's tpc p50 over the raw p50 measured just before it (host drift cancels)
        row["round_ratios"] = [float(np.median(t) / np.median(r))
                               for r, t in zip(runs["raw"], runs["tpc"], strict=True)]
        name = "SkinFrame" if kind == "skin" else "JointState"
        print(f"\n{name} ({size} B payload)")
        for mode in ("raw", "tpc"):
            r = row[mode]
            print(f"  {mode:<4} latency p50 {r['p50_us']:8.1f} us  p99 {r['p99_us']:8.1f} us "
                  f"(n={r['n']})   throughput {r['per_s']:9.0f} /s")
        print(f"  (tpc latency is to the sample being available to read(); read() then "
              f"validates and decodes it: {row['read_decode_us']:.1f} us CPU, once per read)")
        print("  CPU per stage (in process, best of 5 x 2000): " + ", ".join(
            f"{k} {v:.1f} us" for k, v in row["cpu_us"].items()))
        print("  raw p50 per round (us): " + ", ".join(
            f"{np.median(a):.0f}" for a in runs["raw"]) + ";  tpc/raw p50 per round: " +
            ", ".join(f"{x:.2f}" for x in row["round_ratios"]))
        print(f"  tpc/raw p50 latency ratio {ratio:.2f} (target <= 1.5)   "
              f"tpc/raw throughput ratio {row['tpc']['per_s'] / max(row['raw']['per_s'], 1):.2f}")
        if kind == "skin":
            meets = row["tpc"]["per_s"] >= 5000
            print(f"  SkinFrames/s through daemon+proxy {row['tpc']['per_s']:.0f} "
                  f"(target >= 5000: {'met' if meets else 'NOT met'})")
            ok &= meets
        ok &= ratio <= 1.5
        results[name] = row
    print(f"\ntargets {'met' if ok else 'NOT all met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(main())
