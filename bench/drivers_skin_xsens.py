"""Benchmark of the ROBOSKIN and XSens codecs, each beside its transport library's own rate
measured in the same run.

Printed:

* skin frames decoded per second by :class:`SkinDecoder` (raw ``(id, data)`` and python-can
  ``Message`` input, and decode + write into the patch vector), target >= 100 k/s = about ten
  times a saturated 1 Mbit/s bus; beside python-can's virtual-bus receive rate and an
  end-to-end emulator -> virtual bus -> driver rate;
* Xbus MTData2 messages parsed per second (stream parser + MTData2 decoder), target >= 100 k/s;
  beside pyserial reading the same bytes from a pty, in messages per second.

Every figure is the best of 3 runs, codec and baseline alike (the machine is shared). Rates are
wall-clock; the decoder rates are also given in process CPU time, with the load average, since
on a loaded machine the wall-clock rate measures the other processes as much as the codec.

Usage: ``./run bench drivers_skin_xsens [--quick]`` (``bench/drivers.py`` calls :func:`main`).
"""

from __future__ import annotations

import argparse
import os
import struct
import threading
import time
import tty
from collections.abc import Callable

import can
import serial

from tpc_hw.clock import MonotonicClock
from tpc_hw.drivers.roboskin.codec import SkinDecoder, skin_id
from tpc_hw.drivers.roboskin.config import BoardConfig, CompensationConfig
from tpc_hw.drivers.roboskin.driver import PatchState, RoboskinCan, RoboskinCanConfig
from tpc_hw.drivers.xsens.codec import XbusParser, build_frame
from tpc_hw.drivers.xsens.messages import MID
from tpc_hw.drivers.xsens.mtdata2 import decode_mtdata2, encode_packet
from tpc_hw.sim_backends.emulators.roboskin_board import SkinBoardEmulator

SKIN_TARGET = 100_000
XBUS_TARGET = 100_000
CAN_FRAME_BITS = 111 + 19  # 8-byte standard frame + typical bit stuffing and interframe space
BUS_SATURATED = 1_000_000 / CAN_FRAME_BITS
REPEATS = 3


def _rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def _skin_frames(n_cycles: int) -> list[tuple[int, bytes, float]]:
    frames = []
    for c in range(n_cycles):
        t = 0.05 * c
        for board in (8, 9):
            for tri in range(16):
                v = (c + tri) % 200 + 20
                aid = skin_id(board, tri)
                frames.append((aid, bytes([0x40] + [v] * 7), t))
                frames.append((aid, bytes([0xC0] + [v] * 5 + [0, 0]), t))
    return frames


def best_rate(run: Callable[[], tuple[int, float]], repeats: int = REPEATS) -> float:
    """The best of ``repeats`` runs (items per second): the machine is shared, the best run is
    the one least disturbed. Codec and baseline get the same treatment."""
    return max(_rate(*run()) for _ in range(repeats))


def bench_skin(n_cycles: int) -> dict[str, float]:
    frames = _skin_frames(n_cycles)
    boards = {8: range(16), 9: range(16)}
    msgs = [can.Message(arbitration_id=a, data=d, timestamp=t, is_extended_id=False)
            for a, d, t in frames]

    def raw() -> tuple[int, float]:
        dec = SkinDecoder(boards)
        t0 = time.perf_counter()
        for aid, data, t in frames:
            dec.feed(aid, data, t)
        return len(frames), time.perf_counter() - t0

    def message(clock: Callable[[], float] = time.perf_counter) -> tuple[int, float]:
        dec = SkinDecoder(boards)
        t0 = clock()
        for m in msgs:
            dec.feed_message(m)
        return len(msgs), clock() - t0

    def patch() -> tuple[int, float]:
        cfg = (BoardConfig(address=8), BoardConfig(address=9))
        state = PatchState(cfg, CompensationConfig(calibration_s=0.5))
        dec = SkinDecoder(boards)
        t0 = time.perf_counter()
        for m in msgs:
            u = dec.feed_message(m)
            if u is not None:
                state.apply(u)
        return len(msgs), time.perf_counter() - t0

    # python-can's own rates on the virtual bus: send, and receive of queued messages
    n_bus = min(len(msgs), 20_000)
    ch = f"bench-skin-{os.getpid()}"
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=ch, rx_queue_size=0)
    send_rates, recv_rates = [], []
    try:
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            for m in msgs[:n_bus]:
                tx.send(m)
            send_rates.append(_rate(n_bus, time.perf_counter() - t0))
            t0 = time.perf_counter()
            got = 0
            while rx.recv(0.0) is not None:
                got += 1
            recv_rates.append(_rate(got, time.perf_counter() - t0))
    finally:
        tx.shutdown()
        rx.shutdown()
    return {"decode_raw": best_rate(raw), "decode_msg": best_rate(message),
            "decode_msg_cpu": best_rate(lambda: message(time.process_time)),
            "decode_patch": best_rate(patch), "bus_recv": max(recv_rates),
            "bus_send": max(send_rates), "driver_e2e": bench_skin_driver()}


def bench_skin_driver(n_pumps: int = 5) -> float:
    """Frames/s through emulator -> virtual bus -> RoboskinCan reader thread (2 x 16 triangles,
    200 board cycles per pump, as fast as the bus takes them)."""
    ch = f"bench-skin-e2e-{os.getpid()}"
    emu = SkinBoardEmulator(ch, {8: range(16), 9: range(16)})
    cfg = RoboskinCanConfig(channel=ch, boards=(BoardConfig(address=8), BoardConfig(address=9)),
                            compensation=CompensationConfig(calibration_s=0.5))
    dev = RoboskinCan(cfg, clock=MonotonicClock())
    try:
        dev.open()
        emu.pump(0.0)
        t_emu = 0.0
        start = dev.decoder.stats.frames
        t0 = time.perf_counter()
        sent = 0
        for _ in range(n_pumps):
            t_emu += 10.0  # 200 cycles of 50 ms
            sent += emu.pump(t_emu)
        deadline = time.monotonic() + 60
        while dev.decoder.stats.frames - start < sent and time.monotonic() < deadline:
            time.sleep(0.001)
        return _rate(dev.decoder.stats.frames - start, time.perf_counter() - t0)
    finally:
        dev.close()
        emu.close()


def _mtdata2_frame(counter: int) -> bytes:
    payload = (encode_packet(0x1020, struct.pack(">H", counter & 0xFFFF))
               + encode_packet(0x1060, struct.pack(">I", counter * 100))
               + encode_packet(0x2010, struct.pack(">4f", 1, 0, 0, 0))
               + encode_packet(0x4020, struct.pack(">3f", 0.1, 0.2, 9.81))
               + encode_packet(0x8020, struct.pack(">3f", 0.01, 0.02, 0.5))
               + encode_packet(0xE020, struct.pack(">I", 3)))
    return build_frame(MID.MTData2, payload)


def bench_xbus(n_msgs: int) -> dict[str, float]:
    blob = b"".join(_mtdata2_frame(k) for k in range(n_msgs))
    frame_len = len(blob) // n_msgs
    chunks = [blob[i : i + 4096] for i in range(0, len(blob), 4096)]

    def parse_decode(clock: Callable[[], float] = time.perf_counter) -> tuple[int, float]:
        p = XbusParser(bids=frozenset({0xFF}))
        t0 = clock()
        n = 0
        for c in chunks:
            for m in p.feed(c):
                decode_mtdata2(m.data)
                n += 1
        return n, clock() - t0

    def frame_only() -> tuple[int, float]:
        p = XbusParser()
        t0 = time.perf_counter()
        n = sum(len(p.feed(c)) for c in chunks)
        return n, time.perf_counter() - t0

    def pty_read() -> tuple[int, float]:
        """pyserial reading the same bytes from a pty (a writer thread feeds the master)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        port = serial.Serial(os.ttyname(slave), 115200, timeout=0.1)

        def writer() -> None:
            view = memoryview(blob)
            while view:
                view = view[os.write(master, view[:4096]):]

        try:
            th = threading.Thread(target=writer, daemon=True)
            t0 = time.perf_counter()
            th.start()
            got = 0
            deadline = time.monotonic() + 30
            while got < len(blob) and time.monotonic() < deadline:
                got += len(port.read(max(1, port.in_waiting)))
            seconds = time.perf_counter() - t0
            th.join(timeout=5)
        finally:
            port.close()
            os.close(master)
            os.close(slave)
        return got // frame_len, seconds

    return {"parse_decode": best_rate(parse_decode),
            "parse_decode_cpu": best_rate(lambda: parse_decode(time.process_time)),
            "frame_only": best_rate(frame_only),
            "pty_read": best_rate(pty_read), "frame_len": float(frame_len)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller workloads")
    args, _ = ap.parse_known_args(argv)
    n_cycles = 300 if args.quick else 1500
    n_msgs = 20_000 if args.quick else 100_000

    s = bench_skin(n_cycles)
    print("ROBOSKIN skin frames (CAN, 8 bytes, 2 per triangle)")
    print(f"  SkinDecoder, (id, data) input     {s['decode_raw']:12,.0f} frames/s")
    print(f"  SkinDecoder, can.Message input    {s['decode_msg']:12,.0f} frames/s")
    print(f"    same, in process CPU time       {s['decode_msg_cpu']:12,.0f} frames/s"
          f"  (load average {os.getloadavg()[0]:.1f})")
    print(f"  decode + patch vector update      {s['decode_patch']:12,.0f} frames/s")
    print(f"  python-can virtual bus recv       {s['bus_recv']:12,.0f} frames/s  (baseline)")
    print(f"  python-can virtual bus send       {s['bus_send']:12,.0f} frames/s")
    print(f"  emulator -> bus -> driver thread  {s['driver_e2e']:12,.0f} frames/s  (end to end)")
    print(f"  saturated 1 Mbit/s bus            {BUS_SATURATED:12,.0f} frames/s")
    print(f"  ratio decoder / virtual-bus recv  {s['decode_msg'] / s['bus_recv']:12.2f}")
    print(f"  ratio decoder / saturated bus     {s['decode_msg'] / BUS_SATURATED:12.1f}")
    print(f"  target >= {SKIN_TARGET:,} frames/s (about 10x a saturated bus): "
          f"{'met' if s['decode_msg'] >= SKIN_TARGET else 'NOT met'}")

    x = bench_xbus(n_msgs)
    print(f"XSens Xbus MTData2 ({x['frame_len']:.0f}-byte frames: counter, time, quat, acc, "
          "gyro, status)")
    print(f"  parser + MTData2 decoder          {x['parse_decode']:12,.0f} msgs/s")
    print(f"    same, in process CPU time       {x['parse_decode_cpu']:12,.0f} msgs/s"
          f"  (load average {os.getloadavg()[0]:.1f})")
    print(f"  parser (framing + checksum) only  {x['frame_only']:12,.0f} msgs/s")
    print(f"  pyserial pty read, same bytes     {x['pty_read']:12,.0f} msgs/s  (baseline)")
    print(f"  ratio decoder / pyserial read     {x['parse_decode'] / x['pty_read']:12.2f}")
    print(f"  at 921600 baud a line carries     {92160 / x['frame_len']:12,.0f} msgs/s")
    print(f"  target >= {XBUS_TARGET:,} msgs/s: "
          f"{'met' if x['parse_decode'] >= XBUS_TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
