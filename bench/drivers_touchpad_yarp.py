"""Benchmark of the touchpad codecs and of the YARP arm driver, each beside the underlying
library's own rate measured in the same run.

Printed:

* evdev: ``input_event`` records decoded per second by :class:`EvdevDecoder` (frames of REL_X,
  REL_Y, MSC_TIMESTAMP, SYN_REPORT) beside ``struct.iter_unpack`` of the same bytes (the bare
  unpacking the codec is built on), and beside ``os.read`` of the same bytes from a pty;
* serial pads: frames decoded per second by :class:`SerialPadDecoder` beside pyserial reading
  the same bytes from a pty, and the two together (pyserial read + decode);
* YARP: ``IcubYarpArm.send_velocity`` commands per second to the Python controlboard emulator
  (``[vmog]`` PortablePair on ``/command:i``, limit checks and encoding included) beside
  ``socket.sendall`` of the identical pre-encoded message to the same port and to a discard
  sink; plus the encode-only rate.

* linearity of the stream decoders: :class:`EvdevDecoder` on 1 MiB of multi-touch frames mixed
  with garbage (one feed, and 64-byte feeds) beside the first 256 KiB of it, and the YARP
  :class:`MessageDecoder` on one 1 MiB message in 512-byte feeds beside a 256 KiB one; a linear
  decoder takes about 4x the time for 4x the input.

Usage: ``./run bench drivers_touchpad_yarp [--quick]`` (``bench/drivers.py`` calls :func:`main`).
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import threading
import time
import tty

import numpy as np
import serial

from tpc_hw.drivers.touchpad import evdev
from tpc_hw.drivers.touchpad import serial as spad
from tpc_hw.drivers.yarp import bottle, wire
from tpc_hw.drivers.yarp.bottle import vocab
from tpc_hw.drivers.yarp.controlboard import IcubYarpArm, IcubYarpArmConfig
from tpc_hw.sim_backends.emulators.touchpad_evdev import noisy_mt_stream
from tpc_hw.sim_backends.emulators.yarp_controlboard import YarpEmulator


def _rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def _best(fn, repeat: int = 3, timer=time.perf_counter) -> float:  # noqa: ANN001 - callables
    """Best of ``repeat`` runs of ``fn`` on ``timer`` (wall clock; ``time.process_time``: the CPU
    time of this process, so the machine's other load is not counted)."""
    best = float("inf")
    for _ in range(repeat):
        t = timer()
        fn()
        best = min(best, timer() - t)
    return best


def _pty_pair() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    os.close(slave)
    return master, name


def _pump(master: int, data: bytes) -> threading.Thread:
    def run() -> None:
        view = memoryview(data)
        while view:
            n = os.write(master, view[:4096])
            view = view[n:]

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _read_pty(data: bytes, decode: bool, use_pyserial: bool) -> float:
    master, name = _pty_pair()
    dec = spad.SerialPadDecoder()
    port = serial.Serial(name, timeout=1.0) if use_pyserial else None
    fd = -1 if port else os.open(name, os.O_RDONLY | os.O_NOCTTY)
    try:
        t0 = time.perf_counter()
        pump = _pump(master, data)
        got = 0
        while got < len(data):
            chunk = port.read(max(1, port.in_waiting)) if port else os.read(fd, 65536)
            if not chunk:
                break
            got += len(chunk)
            if decode:
                dec.feed(chunk)
        elapsed = time.perf_counter() - t0
        pump.join(5)
    finally:
        if port:
            port.close()
        else:
            os.close(fd)
        os.close(master)
    return elapsed


def bench_evdev(n_frames: int) -> dict[str, float]:
    frame = b"".join(evdev.encode_event(1.7e9, t, c, v) for t, c, v in (
        (evdev.EV_REL, evdev.REL_X, 3), (evdev.EV_REL, evdev.REL_Y, -2),
        (evdev.EV_MSC, evdev.MSC_TIMESTAMP, 1000), (evdev.EV_SYN, evdev.SYN_REPORT, 0)))
    data = frame * n_frames
    n_events = 4 * n_frames
    dt_codec = _best(lambda: evdev.EvdevDecoder().feed(data))
    dt_unpack = _best(lambda: list(struct.iter_unpack("<qqHHi", data)))
    master, name = _pty_pair()
    fd = os.open(name, os.O_RDONLY | os.O_NOCTTY)
    t0 = time.perf_counter()
    pump = _pump(master, data)
    got = 0
    while got < len(data):
        got += len(os.read(fd, 65536))
    dt_read = time.perf_counter() - t0
    pump.join(5)
    os.close(fd)
    os.close(master)
    return {"codec": _rate(n_events, dt_codec), "iter_unpack": _rate(n_events, dt_unpack),
            "pty_read": _rate(n_events, dt_read)}


def bench_serial(n_frames: int) -> dict[str, float]:
    data = b"".join(spad.encode_report(i, i % 5, bool(i & 1), i % 17 - 8, 3, i)
                    for i in range(n_frames))
    dt_codec = _best(lambda: spad.SerialPadDecoder().feed(data))
    dt_read = min(_read_pty(data, decode=False, use_pyserial=True) for _ in range(2))
    dt_both = min(_read_pty(data, decode=True, use_pyserial=True) for _ in range(2))
    return {"codec": _rate(n_frames, dt_codec), "pyserial": _rate(n_frames, dt_read),
            "pyserial_decode": _rate(n_frames, dt_both)}


def _sink() -> tuple[socket.socket, threading.Thread]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def run() -> None:
        conn, _ = srv.accept()
        conn.recv(4096)  # handshake
        conn.sendall(b"YA\0\0\0\0RP")
        while conn.recv(1 << 16):
            pass
        conn.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return srv, t


def bench_yarp(n_cmds: int) -> dict[str, float]:
    v = np.full(7, 0.01)
    head = [vocab("vmog"), 7, list(range(7))]
    msg = wire.data_message(bottle.encode_command_message(head, np.degrees(v).tolist()), False)
    dt_encode = _best(lambda: [wire.data_message(bottle.encode_command_message(
        head, np.degrees(v).tolist()), False) for _ in range(n_cmds)])
    out: dict[str, float] = {"encode": _rate(n_cmds, dt_encode), "msg_bytes": len(msg)}
    with YarpEmulator("/bench/arm", 16, q0_deg=[0.0, 30.0, 0.0, 45.0] + [0.0] * 12) as emu:
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix="/bench/arm",
                                watchdog_s=5.0, stream_period_s=0.05)
        with IcubYarpArm(cfg) as dev:
            dev.activate()
            before = emu.board.stream_commands
            t0 = time.perf_counter()
            for _ in range(n_cmds):
                dev.send_velocity(v)
            dt_driver = time.perf_counter() - t0
            deadline = time.monotonic() + 30
            while emu.board.stream_commands - before < n_cmds and time.monotonic() < deadline:
                time.sleep(0.01)
            dt_received = time.perf_counter() - t0
            out["driver"] = _rate(n_cmds, dt_driver)
            out["received"] = emu.board.stream_commands - before
            out["emulator_consumed"] = _rate(int(out["received"]), dt_received)
            dev.stop()
        port = emu.board._ports["command:i"].port
        sock = socket.create_connection(("127.0.0.1", port))
        sock.sendall(wire.handshake("fast_tcp", "/bench/raw"))
        sock.recv(8)
        before = emu.board.stream_commands
        t0 = time.perf_counter()
        for _ in range(n_cmds):
            sock.sendall(msg)
        out["socket_emulator"] = _rate(n_cmds, time.perf_counter() - t0)
        deadline = time.monotonic() + 30
        while emu.board.stream_commands - before < n_cmds and time.monotonic() < deadline:
            time.sleep(0.001)
        out["socket_emulator_consumed"] = _rate(emu.board.stream_commands - before,
                                                time.perf_counter() - t0)
        sock.close()
    srv, t = _sink()
    sock = socket.create_connection(srv.getsockname())
    sock.sendall(wire.handshake("fast_tcp", "/bench/raw"))
    sock.recv(8)
    t0 = time.perf_counter()
    for _ in range(n_cmds):
        sock.sendall(msg)
    out["socket_sink"] = _rate(n_cmds, time.perf_counter() - t0)
    sock.close()
    t.join(5)
    srv.close()
    return out


def _cpu(fn) -> float:  # noqa: ANN001 - a timed callable
    return _best(fn, timer=time.process_time)


def _feed_all(decoder: object, data: bytes, chunk: int) -> None:
    feed = decoder.feed  # type: ignore[attr-defined]
    for i in range(0, len(data), chunk):
        feed(data[i : i + chunk])


def bench_linearity(evdev_mod=evdev, wire_mod=wire) -> dict[str, float]:  # noqa: ANN001
    """CPU seconds to decode 1 MiB and 256 KiB (the modules may be swapped to compare)."""
    big = noisy_mt_stream(1 << 20)
    small = big[: 1 << 18]
    out: dict[str, float] = {}
    for name, chunk in (("evdev_whole", len(big)), ("evdev_64", 64)):
        out[name + "_1m"] = _cpu(lambda c=chunk: _feed_all(evdev_mod.EvdevDecoder(), big, c))
        out[name + "_256k"] = _cpu(
            lambda c=chunk: _feed_all(evdev_mod.EvdevDecoder(), small, c))
    n = wire_mod.MAX_MESSAGE - 64
    blob = bytes(i * 7 % 251 for i in range(n))
    msgs = {k: wire_mod.data_message(bottle.encode([vocab("data"), blob[:m]]), False)
            for k, m in (("1m", n), ("256k", n // 4))}
    for k, msg in msgs.items():
        out["yarp_512_" + k] = _cpu(
            lambda m=msg: _feed_all(wire_mod.MessageDecoder(), m, 512))
    return out


def print_linearity(li: dict[str, float]) -> None:
    print("Stream decoders, 4x the input (linear: about 4x the CPU time)")
    for key, what in (("evdev_whole", "evdev, garbage-mixed, one feed    "),
                      ("evdev_64", "evdev, garbage-mixed, 64 B feeds  "),
                      ("yarp_512", "YARP, one message, 512 B feeds    ")):
        big, small = li[key + "_1m"], li[key + "_256k"]
        print(f"  {what}{big:8.3f} s per MiB  {small:8.3f} s per 256 KiB  "
              f"ratio {big / small:6.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller workloads")
    args, _ = ap.parse_known_args(argv)
    n_ev = 20_000 if args.quick else 100_000
    n_ser = 20_000 if args.quick else 100_000
    n_cmd = 5_000 if args.quick else 20_000

    e = bench_evdev(n_ev)
    print("Touchpad evdev (struct input_event, 24 bytes; 4 events per SYN_REPORT frame)")
    print(f"  EvdevDecoder                      {e['codec']:12,.0f} events/s")
    print(f"  struct.iter_unpack, same bytes    {e['iter_unpack']:12,.0f} events/s  (baseline)")
    print(f"  os.read from a pty, same bytes    {e['pty_read']:12,.0f} events/s  (baseline)")
    print(f"  ratio decoder / iter_unpack       {e['codec'] / e['iter_unpack']:12.2f}")
    print(f"  ratio decoder / pty read          {e['codec'] / e['pty_read']:12.2f}")
    print(f"  a pad at 125 Hz x 5 pads sends    {125 * 5 * 6:12,.0f} events/s (about)")

    s = bench_serial(n_ser)
    print(f"Touchpad serial (our {spad.FRAME_SIZE}-byte frames, CRC-16/CCITT-FALSE)")
    print(f"  SerialPadDecoder                  {s['codec']:12,.0f} frames/s")
    print(f"  pyserial pty read, same bytes     {s['pyserial']:12,.0f} frames/s  (baseline)")
    print(f"  pyserial pty read + decode        {s['pyserial_decode']:12,.0f} frames/s")
    print(f"  ratio decoder / pyserial read     {s['codec'] / s['pyserial']:12.2f}")
    print(f"  ratio read+decode / pyserial read {s['pyserial_decode'] / s['pyserial']:12.2f}")
    print(f"  at 115200 baud a line carries     {11520 / spad.FRAME_SIZE:12,.0f} frames/s")

    print_linearity(bench_linearity())

    y = bench_yarp(n_cmd)
    print(f"YARP velocity commands ([vmog] 7 joints on /command:i, {y['msg_bytes']:.0f} bytes)")
    print(f"  IcubYarpArm.send_velocity         {y['driver']:12,.0f} cmds/s  (to the emulator)")
    print(f"  emulator consumed                 {y['emulator_consumed']:12,.0f} cmds/s  "
          f"({y['received']:.0f}/{n_cmd} received)")
    print(f"  encode only (Bottle + framing)    {y['encode']:12,.0f} cmds/s")
    print(f"  socket.sendall -> emulator        {y['socket_emulator']:12,.0f} cmds/s  "
          "(baseline; the kernel buffer absorbs it)")
    print(f"  emulator consumed from sendall    {y['socket_emulator_consumed']:12,.0f} cmds/s  "
          "(baseline: the emulator's own limit)")
    print(f"  socket.sendall -> discard sink    {y['socket_sink']:12,.0f} cmds/s  (baseline)")
    print(f"  ratio driver / sendall emulator   {y['driver'] / y['socket_emulator']:12.2f}")
    print(f"  ratio driver / emulator's limit   "
          f"{y['emulator_consumed'] / y['socket_emulator_consumed']:12.2f}")
    print(f"  ratio driver / sendall sink       {y['driver'] / y['socket_sink']:12.2f}")
    print(f"  needed: one per 20 ms per arm     {50:12,.0f} cmds/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
