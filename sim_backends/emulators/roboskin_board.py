"""ROBOSKIN skin boards (MTB / MTB4) on a python-can bus, speaking the real wire protocol.

Written from ``shared/reference/roboskin_can.md`` (firmware behaviour of ``mtb3/main_V3.c`` and
the embot MTB4 skin service), independently of the driver's codec; only named constants are
shared. Each emulated board:

* listens for class-2 commands addressed to it (or broadcast 0xF): ``SET_BRD_CFG`` (skin type,
  period, no-load; disables every triangle), ``SET_TRIANG_CFG`` (range, shift, enable, CDC
  offset; rejected if first > last or > 15), ``SET_TXMODE`` (0 start, 1 stop);
* streams every period, per enabled triangle, a head ``[0x40, P0..P6]`` and a tail
  ``[0xC0, P7..P11, oor >> 4, (oor & 0xF) << 4 | err]`` on ID ``cls << 8 | addr << 4 | tri``,
  class 4 once configured (class 3 before, as the MTB3 legacy configuration).

Taxel bytes come from a *source* ``(board, triangle, t_s) -> 12 ints``: the built-in
:class:`PatternSource` (no-load level, scripted presses, optional slow drift) or
:class:`DeviceSource` which samples any TactileSkin device (e.g. ``SimSkin``) by taxel id.
Fault knobs: frames dropped / duplicated / sent tail-first with a probability, triangles not
connected (error nibble 2), taxels out of range, short (DLC 6) tails without diagnostics.

Time: :meth:`pump` emits every cycle due up to the given emulated time (use it with a
SimClock); :meth:`start` runs a thread on the monotonic clock instead. Messages carry the
emulated send time as their timestamp (``preserve_timestamps``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from tpc_hw.drivers.roboskin.codec import (
    CLASS_PERIODIC_ANALOGSENSOR,
    CLASS_PERIODIC_SKIN,
    CLASS_POLLING_ANALOGSENSOR,
    ERROR_NOTCONNECTED,
    HEAD_MARKER,
    TAIL_MARKER,
)
from tpc_hw.drivers.roboskin.config import (
    BROADCAST_ADDRESS,
    OP_SET_BRD_CFG,
    OP_SET_TRIANG_CFG,
    OP_SET_TXMODE,
)

Source = Callable[[int, int, float], Any]
MAX_CYCLES_PER_PUMP = 200
BAD_MARKERS = (0x00, 0x41, 0x80, 0xC1, 0x3F, 0xFF)
"""First bytes that are neither marker: each half's top bit both ways, and near misses."""


@dataclass
class Press:
    board: int
    triangle: int
    taxels: tuple[int, ...]
    depth: int
    t0: float
    t1: float


class PatternSource:
    """Built-in taxel pattern: ``no_load`` everywhere, minus scripted presses and drift.

    ``drift_per_s``: bytes per second the rest level falls (thermal drift, lower = looks
    pressed); values are clipped to 0..255.
    """

    def __init__(self, no_load: int = 240, drift_per_s: float = 0.0) -> None:
        self.no_load = no_load
        self.drift_per_s = drift_per_s
        self.presses: list[Press] = []
        self._lock = threading.Lock()

    def press(self, board: int, triangle: int, taxels: tuple[int, ...] = tuple(range(12)),
              depth: int = 80, t0: float = 0.0, duration_s: float = 1e9) -> None:
        """From emulated time ``t0`` (s) for ``duration_s``, lower those taxels by ``depth``."""
        with self._lock:
            self.presses.append(Press(board, triangle, tuple(taxels), depth, t0, t0 + duration_s))

    def release(self) -> None:
        with self._lock:
            self.presses.clear()

    def __call__(self, board: int, triangle: int, t: float) -> list[int]:
        base = self.no_load - self.drift_per_s * t
        vals = [base] * 12
        with self._lock:
            for p in self.presses:
                if p.board == board and p.triangle == triangle and p.t0 <= t < p.t1:
                    for k in p.taxels:
                        vals[k] -= p.depth
        return [int(min(255, max(0, round(v)))) for v in vals]


class DeviceSource:
    """Samples a TactileSkin device (``read().raw`` by ``taxel_ids`` rows board, triangle, k).

    Taxels the device does not have read as ``default``. The device is read at most once per
    emulated cycle time.
    """

    def __init__(self, device: Any, default: int = 240) -> None:
        self.device = device
        self.default = default
        self._index: dict[tuple[int, int], list[int]] = {}
        for row, (b, t, k) in enumerate(np.asarray(device.taxel_ids).tolist()):
            self._index.setdefault((int(b), int(t)), [-1] * 12)[int(k)] = row
        self._raw: np.ndarray | None = None
        self._t = None

    def __call__(self, board: int, triangle: int, t: float) -> list[int]:
        if self._t != t:
            self._raw = np.asarray(self.device.read().raw)
            self._t = t
        rows = self._index.get((board, triangle))
        if rows is None or self._raw is None:
            return [self.default] * 12
        return [int(self._raw[r]) if r >= 0 else self.default for r in rows]


@dataclass
class BoardState:
    """Firmware state of one board (power-up: legacy class 3, not streaming)."""

    address: int
    present: set[int] = field(default_factory=lambda: set(range(16)))
    skin_type: int = 0
    period_ms: int = 50
    no_load: int = 245
    shift: int = 2
    cdc: dict[int, int] = field(default_factory=dict)
    enabled: set[int] = field(default_factory=set)
    streaming: bool = False
    new_configuration: bool = False
    next_t: float = 0.0
    commands: int = 0


class SkinBoardEmulator:
    """Several skin boards on one python-can channel.

    ``boards``: board address -> triangle slots physically present (enabled slots that are not
    present report "not connected"). ``drop_prob``/``dup_prob``/``swap_prob``: per-frame
    probabilities of loss, duplication, and per-triangle tail-before-head order;
    ``bad_marker_prob``: per-frame probability that data[0] is neither 0x40 nor 0xC0 (a
    corrupted or foreign frame on a skin ID). ``record``: keep every frame put on the bus, as
    sent, in ``sent_frames`` (id, data, timestamp).
    """

    def __init__(
        self,
        channel: str,
        boards: dict[int, Any],
        *,
        interface: str = "virtual",
        source: Source | None = None,
        seed: int = 0,
        drop_prob: float = 0.0,
        dup_prob: float = 0.0,
        swap_prob: float = 0.0,
        bad_marker_prob: float = 0.0,
        record: bool = False,
        out_of_range: set[tuple[int, int, int]] | None = None,
        short_tail: bool = False,
    ) -> None:
        self.bus = can.Bus(interface=interface, channel=channel, preserve_timestamps=True)
        self.boards = {a: BoardState(a, present=set(p)) for a, p in boards.items()}
        self.source: Source = source or PatternSource()
        self.rng = np.random.default_rng(seed)
        self.drop_prob, self.dup_prob, self.swap_prob = drop_prob, dup_prob, swap_prob
        self.bad_marker_prob = bad_marker_prob
        self.sent_frames: list[tuple[int, bytes, float]] | None = [] if record else None
        self.out_of_range = out_of_range or set()
        self.short_tail = short_tail
        self.frozen = False
        self.sent = 0
        self.dropped = 0
        self.rejected_commands = 0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()

    # -- commands ----------------------------------------------------------------------------
    def poll_commands(self, max_frames: int = 10_000) -> int:
        """Apply every pending host command (non-blocking); returns how many were read."""
        n = 0
        while n < max_frames:
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            n += 1
            self._handle(msg)
        return n

    def _handle(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        if msg.is_extended_id or (aid >> 8) != CLASS_POLLING_ANALOGSENSOR or msg.dlc < 1:
            return
        dst = aid & 0xF
        targets = list(self.boards.values()) if dst == BROADCAST_ADDRESS else (
            [self.boards[dst]] if dst in self.boards else [])
        d = bytes(msg.data)
        op = d[0] & 0x7F
        with self._lock:
            for b in targets:
                b.commands += 1
                if op == OP_SET_BRD_CFG and len(d) >= 4:
                    b.skin_type, b.period_ms, b.no_load = d[1] & 0xF, d[2], d[3]
                    b.enabled.clear()
                    b.new_configuration = True
                elif op == OP_SET_TRIANG_CFG and len(d) >= 7:
                    first, last, shift, ena = d[1], d[2], d[3], d[4] & 1
                    if first > 15 or last > 15 or first > last:
                        self.rejected_commands += 1
                        continue
                    for t in range(first, last + 1):
                        b.cdc[t] = d[5] | (d[6] << 8)
                        if ena:
                            b.enabled.add(t)
                        else:
                            b.enabled.discard(t)
                    b.shift = shift
                    b.new_configuration = True
                elif op == OP_SET_TXMODE and len(d) >= 2:
                    start = d[1] == 0
                    if start and not b.streaming:
                        b.next_t = -1.0  # first cycle at the next pump
                    b.streaming = start
                    if start:
                        b.new_configuration = True
                else:
                    self.rejected_commands += 1

    # -- streaming ---------------------------------------------------------------------------
    def _send(self, aid: int, data: bytes, t: float) -> None:
        if self.drop_prob and self.rng.random() < self.drop_prob:
            self.dropped += 1
            return
        if self.bad_marker_prob and self.rng.random() < self.bad_marker_prob:
            data = bytes([BAD_MARKERS[int(self.rng.integers(len(BAD_MARKERS)))]]) + data[1:]
        msg = can.Message(arbitration_id=aid, data=data, is_extended_id=False, timestamp=t)
        copies = 2 if self.dup_prob and self.rng.random() < self.dup_prob else 1
        for _ in range(copies):
            self.bus.send(msg)
            self.sent += 1
            if self.sent_frames is not None:
                self.sent_frames.append((aid, data, t))

    def _triangle_frames(self, b: BoardState, tri: int, t: float) -> tuple[bytes, bytes]:
        vals = [int(v) & 0xFF for v in self.source(b.address, tri, t)]
        err = 0 if tri in b.present else ERROR_NOTCONNECTED
        oor = 0
        for k in range(12):
            if (b.address, tri, k) in self.out_of_range:
                oor |= 1 << k
        head = bytes([HEAD_MARKER, *vals[0:7]])
        tail_vals = [TAIL_MARKER, *vals[7:12]]
        if not self.short_tail:
            tail_vals += [(oor >> 4) & 0xFF, ((oor & 0xF) << 4) | err]
        return head, bytes(tail_vals)

    def _cycle(self, b: BoardState, t: float) -> None:
        cls = CLASS_PERIODIC_SKIN if b.new_configuration else CLASS_PERIODIC_ANALOGSENSOR
        for tri in sorted(b.enabled):
            head, tail = self._triangle_frames(b, tri, t)
            aid = (cls << 8) | (b.address << 4) | tri
            swap = self.swap_prob and self.rng.random() < self.swap_prob
            order = (tail, head) if swap else (head, tail)
            for data in order:
                self._send(aid, data, t)

    def pump(self, t_s: float) -> int:
        """Process commands, then emit every cycle due by emulated time ``t_s``; frames sent."""
        self.poll_commands()
        before = self.sent
        with self._lock:
            if self.frozen:
                return 0
            for b in self.boards.values():
                if not b.streaming or not b.enabled:
                    b.next_t = max(b.next_t, t_s)
                    continue
                period = max(b.period_ms, 1) * 1e-3
                if b.next_t < 0:
                    b.next_t = t_s
                if t_s - b.next_t > MAX_CYCLES_PER_PUMP * period:
                    b.next_t = t_s - MAX_CYCLES_PER_PUMP * period
                while b.next_t <= t_s:
                    self._cycle(b, b.next_t)
                    b.next_t += period
        return self.sent - before

    def start(self, tick_s: float = 0.002) -> None:
        """Run in a thread on the monotonic clock (emulated time = seconds since creation)."""
        if self._thread is not None:
            return
        self._stop.clear()

        def run() -> None:
            while not self._stop.wait(tick_s):
                try:
                    self.pump(time.monotonic() - self._t0)
                except can.CanError:
                    return

        self._thread = threading.Thread(target=run, name="skin-board-emulator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def freeze(self) -> None:
        """Stop sending anything (boards keep their state)."""
        with self._lock:
            self.frozen = True

    def close(self) -> None:
        self.stop()
        self.bus.shutdown()

    def __enter__(self) -> SkinBoardEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """Run emulated skin boards on a python-can channel for a while (e.g. on ``vcan0`` with
    ``--interface socketcan``, to watch with candump)::

        python -m tpc_hw.sim_backends.emulators.roboskin_board vcan0 --interface socketcan
    """
    import argparse

    ap = argparse.ArgumentParser(description="emulated ROBOSKIN boards on a CAN channel")
    ap.add_argument("channel")
    ap.add_argument("--interface", default="virtual")
    ap.add_argument("--boards", default="8,9", help="comma-separated board addresses")
    ap.add_argument("--seconds", type=float, default=60.0, help="run time (default 60 s)")
    args = ap.parse_args(argv)
    boards = {int(b): range(16) for b in args.boards.split(",")}
    emu = SkinBoardEmulator(args.channel, boards, interface=args.interface)
    try:
        emu.start()
        print(f"skin boards {sorted(boards)} on {args.interface}:{args.channel}; they stream "
              "once configured (SET_BRD_CFG, SET_TRIANG_CFG, SET_TXMODE 0)", flush=True)
        time.sleep(max(0.0, args.seconds))
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
