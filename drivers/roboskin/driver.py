"""``roboskin.can``: a ROBOSKIN patch over any python-can interface (socketcan, pcan, virtual...).

Thin I/O around :class:`~tpc_hw.drivers.roboskin.codec.SkinDecoder`: ``open()`` creates the
python-can bus, sends the start-up configuration (SET_BRD_CFG, SET_TRIANG_CFG per range of
enabled triangles, SET_TXMODE start) and starts a reader thread; the thread decodes frames,
writes taxel bytes into the patch vector, stamps them with the injected clock
(``self.clock.now_ns()``) and runs iCub skinManager's drift compensation every
``compensation.period_s`` of bus time (message timestamps). ``read()`` only copies the latest
state and never blocks.

A failing bus (adapter unplugged, interface down, bus shut down) ends the reader thread with a
:class:`~tpc_hw.errors.DeviceIOError`; the next ``read()`` raises it and the device enters
ERROR; ``recover()`` reconnects and reconfigures. A reader thread of our own is used instead of
``can.Notifier`` because the Notifier keeps polling a failed bus after a handled error.

Taxel order of the SkinFrame: boards in config order, their triangles in config order, 12
taxels each; ``taxel_ids`` rows are (board CAN address, triangle slot, taxel 0..11).
``stamp.t_host_ns`` is the injected clock when the newest triangle arrived; ``stamp.t_device_s``
the CAN timestamp of that frame (adapter or kernel time, s), the time base of the pairing
and of the compensation.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can
import numpy as np

from tpc_hw.config import ranged
from tpc_hw.drivers.roboskin.codec import (
    CLASS_PERIODIC_ANALOGSENSOR,
    CLASS_PERIODIC_SKIN,
    ERROR_OK,
    TAXELS_PER_TRIANGLE,
    SkinDecoder,
    TriangleUpdate,
)
from tpc_hw.drivers.roboskin.compensation import DriftCompensator
from tpc_hw.drivers.roboskin.config import (
    BoardConfig,
    Command,
    CompensationConfig,
    start_commands,
    startup_commands,
    stop_commands,
)
from tpc_hw.errors import DeviceIOError, DeviceTimeoutError, ProtocolError
from tpc_hw.interfaces import Device
from tpc_hw.kinds.skin import SKIN
from tpc_hw.samples import SkinFrame, Stamp

MAX_COMPENSATION_CATCH_UP = 100


@dataclass(frozen=True)
class RoboskinCanConfig:
    """Rig parameters of ``roboskin.can`` (``[devices.NAME]`` + ``[[devices.NAME.boards]]``)."""

    interface: str = "virtual"
    """python-can interface name: socketcan, pcan, kvaser, virtual, ..."""
    channel: str = "tpc-skin"
    bitrate: int = ranged(1_000_000, 10_000, 1_000_000, "bit/s (ROBOSKIN: 1 Mbit/s)")
    boards: tuple[BoardConfig, ...] = (
        BoardConfig(address=8, triangles=tuple(range(16))),
        BoardConfig(address=9, triangles=tuple(range(14))),
    )
    """Default: the forearm patch of ``sim.skin`` (30 triangles, 360 taxels)."""
    configure: bool = True
    """Send the start-up configuration at open (False: the boards are configured elsewhere)."""
    config_repeats: int = ranged(1, 1, 5, "send the config this many times (MTB4 issue #671: 2)")
    config_settle_s: float = ranged(0.01, 0.0, 2.0, "wait between configuration and TX start, s")
    legacy_class3: bool = False
    """Also accept skin data on class 3 (MTB boards never configured with the new commands)."""
    max_pair_gap_s: float = ranged(0.02, 0.0005, 1.0, "max time between the halves of a triangle")
    """Used up to half the shortest board period (see :func:`pair_gap_s`)."""
    rx_poll_s: float = ranged(0.05, 0.001, 1.0, "reader thread receive timeout")
    triangle_timeout_s: float = ranged(0.5, 0.01, 60.0, "a triangle silent this long is invalid")
    compensation: CompensationConfig = field(default_factory=CompensationConfig)

    def __post_init__(self) -> None:
        addrs = [b.address for b in self.boards]
        if not addrs or len(set(addrs)) != len(addrs):
            raise ValueError(f"boards need distinct addresses, got {addrs}")


def pair_gap_s(config: RoboskinCanConfig) -> float:
    """The pairing window: ``max_pair_gap_s``, at most half the shortest streaming period, so
    halves of two cycles can never pair (a 5 ms period gives 2.5 ms)."""
    shortest = min(b.period_ms for b in config.boards) * 1e-3
    return min(config.max_pair_gap_s, 0.5 * shortest)


def patch_layout(boards: tuple[BoardConfig, ...]) -> tuple[np.ndarray, dict[tuple[int, int], int]]:
    """``taxel_ids`` (N, 3) int32 and (board, triangle) -> first row of that triangle."""
    rows: list[tuple[int, int, int]] = []
    offsets: dict[tuple[int, int], int] = {}
    for b in boards:
        for t in b.triangles:
            offsets[(b.address, t)] = len(rows)
            rows.extend((b.address, t, k) for k in range(TAXELS_PER_TRIANGLE))
    return np.asarray(rows, dtype=np.int32).reshape(-1, 3), offsets


class PatchState:
    """The patch vector updated by triangle updates (shared by the driver and log replay)."""

    def __init__(self, boards: tuple[BoardConfig, ...], params: CompensationConfig,
                 triangle_timeout_s: float = 0.5) -> None:
        self.boards = boards
        self.taxel_ids, self.offsets = patch_layout(boards)
        n = len(self.taxel_ids)
        self.raw = np.zeros(n, dtype=np.uint8)
        self.seen = np.zeros(n, dtype=bool)
        self.last_seen = np.full(n, -np.inf)
        self.triangle_timeout_s = triangle_timeout_s
        self.connected = np.zeros(n, dtype=bool)
        self.in_range = np.ones(n, dtype=bool)
        self.pressure = np.zeros(n)
        self.masked = np.zeros(n, dtype=bool)
        for b in boards:
            for t in b.triangles:
                for k in b.thermal_pads:
                    self.masked[self.offsets[(b.address, t)] + k] = True
        self.params = params
        self.compensator = DriftCompensator(n, params)
        self.updates = 0
        self.last_t: float | None = None
        self._next_step_t: float | None = None
        self._calib_until: float | None = None
        self._calib_pending_s: float | None = params.calibration_s

    def apply(self, u: TriangleUpdate) -> None:
        off = self.offsets[(u.board, u.triangle)]
        sl = slice(off, off + TAXELS_PER_TRIANGLE)
        self.raw[sl] = np.frombuffer(u.values, dtype=np.uint8)
        if not self.seen[off]:
            self.compensator.seed(self.raw, sl)
        self.seen[sl] = True
        self.last_seen[sl] = u.t
        self.connected[sl] = u.error == ERROR_OK
        if u.out_of_range is None:
            self.in_range[sl] = True
        else:
            self.in_range[sl] = [not (u.out_of_range >> k) & 1 for k in range(TAXELS_PER_TRIANGLE)]
        self.updates += 1
        self.last_t = u.t
        self.tick(u.t)

    def calibrate(self, duration_s: float) -> None:
        """Start a baseline calibration of ``duration_s`` of bus time (non-blocking)."""
        self._calib_pending_s = duration_s

    @property
    def calibrating(self) -> bool:
        return self._calib_until is not None or self._calib_pending_s is not None

    def tick(self, t: float) -> None:
        """Run the compensation steps due by bus time ``t`` (s)."""
        period = self.params.period_s
        if self._next_step_t is None:
            self._next_step_t = t
        steps = 0
        while self._next_step_t <= t and steps < MAX_COMPENSATION_CATCH_UP:
            self._step(self._next_step_t)
            self._next_step_t += period
            steps += 1
        if self._next_step_t <= t:  # long silence: skip the backlog
            self._next_step_t = t + period

    def _step(self, t: float) -> None:
        comp = self.compensator
        if self._calib_pending_s is not None:
            self._calib_until = t + self._calib_pending_s
            self._calib_pending_s = None
            comp.start_calibration()
        if self._calib_until is not None:
            comp.add_calibration_sample(self.raw, self.seen)
            if t >= self._calib_until:
                comp.finish_calibration()
                self._calib_until = None
            baseline = comp.baseline.copy()
            p = comp.step(self.raw)
            if not comp.calibrated:
                comp.baseline = baseline  # provisional baseline: measure, do not adapt
            self.pressure = p
            return
        self.pressure = comp.step(self.raw)

    @property
    def valid(self) -> np.ndarray:
        """Seen, connected, in range, not a thermal pad, and updated within
        ``triangle_timeout_s`` of bus time before the newest update (a board that went
        silent while the others stream is not believed)."""
        ok = self.seen & self.connected & self.in_range & ~self.masked
        if self.last_t is not None:
            ok &= self.last_seen >= self.last_t - self.triangle_timeout_s
        return ok


class RoboskinCan(Device[SkinFrame]):
    """A ROBOSKIN patch (several MTB boards on one CAN bus) as a TactileSkin."""

    protocol: ClassVar[str] = "skin"
    config_class: ClassVar[type] = RoboskinCanConfig

    def __init__(self, config: RoboskinCanConfig | None = None, **kw: Any) -> None:
        super().__init__(config, **kw)
        cfg: RoboskinCanConfig = self.config
        legacy = (CLASS_PERIODIC_ANALOGSENSOR,) if cfg.legacy_class3 else ()
        self._classes = (CLASS_PERIODIC_SKIN, *legacy)
        self._patch = PatchState(cfg.boards, cfg.compensation, cfg.triangle_timeout_s)
        self.decoder = self._new_decoder()
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._io_error: DeviceIOError | None = None
        self._state_lock = threading.Lock()
        self._t_host_ns = 0
        self.protocol_errors = 0

    def _new_decoder(self) -> SkinDecoder:
        cfg: RoboskinCanConfig = self.config
        return SkinDecoder(
            {b.address: b.triangles for b in cfg.boards},
            classes=self._classes,
            max_pair_gap=pair_gap_s(cfg),
        )

    # -- public ------------------------------------------------------------------------------
    @property
    def taxel_ids(self) -> np.ndarray:
        return self._patch.taxel_ids.copy()

    @property
    def bus(self) -> can.BusABC | None:
        """The python-can bus while open (for logging or sending extra frames)."""
        return self._bus

    @property
    def calibrating(self) -> bool:
        return self._patch.calibrating

    @property
    def drift(self) -> np.ndarray:
        """skinManager's compensation so far, ``baseline - initial_baseline`` (N,), bytes."""
        with self._state_lock:
            return self._patch.compensator.compensation.copy()

    def calibrate_baseline(self, duration_s: float = 1.0, *, wait: bool = True) -> None:
        """Re-measure every taxel's baseline over the next ``duration_s`` of bus time (nobody
        may touch the skin meanwhile).

        The calibration runs in the reader thread. With ``wait`` this returns when it is done
        (sleeping on the device clock; DeviceTimeoutError if the bus stays silent for
        ``duration_s + 2`` s of wall time), else at once (see ``calibrating``).
        """
        self._require_open("calibrate_baseline")
        if not 0 < duration_s <= 600:
            raise ValueError(f"calibration duration must be in (0, 600] s, got {duration_s}")
        with self._state_lock:
            self._patch.calibrate(duration_s)
        if not wait:
            return
        deadline = time.monotonic() + duration_s + 2.0
        while self._patch.calibrating:
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(f"{self.name}: baseline calibration did not finish")
            if self._io_error is not None:
                raise self._io_error
            self.clock.sleep_until(self.clock.now_ns() + 10_000_000)
            time.sleep(0.001)

    def reconfigure(self) -> None:
        """Send the board configuration and TX start again (MTB4 mis-initialised triangles)."""
        self._configure_boards()

    # -- lifecycle hooks ---------------------------------------------------------------------
    def _configure_boards(self) -> None:
        """canBusSkin's sequence: board configs, triangle configs, a short settle, TX start."""
        cfg: RoboskinCanConfig = self.config
        self._send_all(startup_commands(cfg.boards) * cfg.config_repeats)
        time.sleep(cfg.config_settle_s)
        self._send_all(start_commands(cfg.boards))

    def _send_all(self, cmds: list[Command]) -> None:
        bus = self._bus
        if bus is None:
            raise DeviceIOError(f"{self.name}: bus not open")
        try:
            for aid, data in cmds:
                bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            raise DeviceIOError(f"{self.name}: sending configuration failed: {exc}") from exc

    def _connect(self) -> None:
        cfg: RoboskinCanConfig = self.config
        try:
            # only skin classes reach Python (in the adapter or kernel where it filters)
            filters = [{"can_id": c << 8, "can_mask": 0x700, "extended": False}
                       for c in self._classes]
            self._bus = can.Bus(interface=cfg.interface, channel=cfg.channel,
                                bitrate=cfg.bitrate, can_filters=filters)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DeviceIOError(
                f"{self.name}: cannot open CAN {cfg.interface}:{cfg.channel}: {exc}"
            ) from exc
        self._io_error = None
        self.decoder = self._new_decoder()
        if cfg.configure:
            try:
                self._configure_boards()
            except DeviceIOError:
                self._bus.shutdown()
                self._bus = None
                raise
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._rx_loop, name=f"{self.name}-can-rx", daemon=True
        )
        self._thread.start()

    def _disconnect(self, send_stop: bool) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            if send_stop and self.config.configure and self._io_error is None:
                with contextlib.suppress(DeviceIOError):
                    self._send_all(stop_commands(self.config.boards))
            self._bus.shutdown()
            self._bus = None

    def _on_open(self) -> None:
        cfg: RoboskinCanConfig = self.config
        self._patch = PatchState(cfg.boards, cfg.compensation, cfg.triangle_timeout_s)
        self._connect()

    def _on_close(self) -> None:
        self._disconnect(send_stop=True)

    def _on_recover(self) -> None:
        self._disconnect(send_stop=False)
        self._connect()

    # -- reader thread -----------------------------------------------------------------------
    def _rx_loop(self) -> None:
        bus = self._bus
        assert bus is not None
        timeout = self.config.rx_poll_s
        decoder = self.decoder
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout)
            except (can.CanError, OSError, ValueError) as exc:
                self._io_error = DeviceIOError(f"{self.name}: CAN bus failed: {exc}")
                return
            if msg is None:
                continue
            now = self.clock.now_ns()
            try:
                update = decoder.feed_message(msg)
            except ProtocolError:
                self.protocol_errors += 1
                continue
            if update is not None:
                with self._state_lock:
                    self._patch.apply(update)
                    self._t_host_ns = now

    def _read(self) -> SkinFrame:
        if self._io_error is not None:
            raise self._io_error
        with self._state_lock:
            p = self._patch
            if p.updates == 0:
                return SKIN.waiting(self)
            valid = p.valid
            pressure = np.where(valid, p.pressure, 0.0)
            return SkinFrame(
                Stamp(p.updates - 1, self._t_host_ns, p.last_t),
                p.raw.copy(), pressure, p.taxel_ids.copy(), valid,
            )
