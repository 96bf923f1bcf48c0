"""What the lab view shows, taken from a running session without changing how it runs.

:class:`LiveState` is the thread-safe picture the view draws: measured joints per arm, the
commanded velocity, the newest touchpad, skin and IMU frames, and per control loop its policy
path, tau, delta, corrections, holds and timing. It is fed by:

- **device observers** (:class:`ObservedDevice`): each opened device of a
  :class:`~tpc_hw.control.rig_session.RigSession` is replaced in ``session.devices`` by a proxy
  that forwards every call unchanged and keeps a copy of what the loops read and command. The
  view itself reads a device only when nobody else has read it for :data:`IDLE_S` (a touchpad
  read consumes the motion since the previous one, so the view never competes with a loop);
- **loop observers** (:meth:`LiveState.watch_loop`): a TPC loop (one arm or a MultiArmLoop)
  is observed through its ``on_event`` hook: per arm the commanded pose, the accumulated delta
  and each clamped ``delta_eps`` (drawn at the pose where it happened). Pause and e-stop call
  the loop's own ``pause``/``resume``/``estop``.

Loop health: compute p50/p99 (last 400 cycles) and missed deadlines are the loop's own
(its ``scheduler``); the rate is measured here from the intervals between the loop's arm reads
on the loop clock; tau is the one of the loop's last prediction.

A teleoperation loop (:class:`~tpc_hw.control.teleop.TeleopLoop`) is paused, resumed and
e-stopped through its own methods too (hold, then restart from the measured state).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

IDLE_S = 0.3
"""The view reads a device itself only after nobody has read it for this long (s, wall)."""

PAUSE_REASON = "operator pause (view)"
ESTOP_REASON = "e-stop (view)"
_WINDOW = 400  # cycles kept for the timing figures


@dataclass
class ArmTrace:
    """What one arm of a TPC loop did (root frame, m, wxyz; tau s)."""

    side: str
    duration_s: float = 0.0
    mean_path: np.ndarray | None = None  # (N, 3) GMR mean positions
    cov_path: np.ndarray | None = None  # (N, 3, 3) GMR position covariances
    taus: np.ndarray | None = None  # (N,) s
    commanded: np.ndarray | None = None  # (7,) target pose of the last executed cycle
    delta: np.ndarray = field(default_factory=lambda: np.zeros(7))
    corrections: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """(pose where it happened (3,), delta_eps position part (3,)) per correction."""
    region: tuple[Any, Any, Any, str] | None = None
    """The grasp region (goal, tol_xyz, axes, label) of the task, if known."""
    _pending: list[np.ndarray] = field(default_factory=list)


@dataclass
class LoopWatch:
    """One control loop as the view sees it (times s; compute us). ``arms``: arm device name
    -> :class:`ArmTrace` (a TPC loop; every arm of a MultiArmLoop). ``loop`` is None for a
    recorded loop (:mod:`tpc_hw.view.timeline`), whose figures come from ``recorded``."""

    loop: Any
    kind: str  # "tpc" or "teleop"
    side: str
    arm_name: str
    rate_hz: float
    duration_s: float = 0.0
    arms: dict[str, ArmTrace] = field(default_factory=dict)
    cycles: int = 0
    tau_s: float = 0.0
    compute_us: deque[float] = field(default_factory=lambda: deque(maxlen=_WINDOW))
    interval_s: deque[float] = field(default_factory=lambda: deque(maxlen=_WINDOW))
    late_cycles: int = 0
    paused: bool = False
    ended: bool = False
    recorded: dict[str, Any] = field(default_factory=dict)
    """A recorded loop's health: ``rate_hz``, ``compute_p50_us``, ``compute_p99_us``,
    ``late_cycles``, ``hold_reason`` (None: not holding), ``holds`` (reasons)."""
    _last_read_clock_ns: int | None = None
    _read_pc_ns: int | None = None

    def _first(self) -> ArmTrace:
        return self.arms.get(self.arm_name) or ArmTrace(self.side)

    @property
    def mean_path(self) -> np.ndarray | None:
        return self._first().mean_path

    @property
    def delta(self) -> np.ndarray:
        return self._first().delta

    @property
    def corrections(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return self._first().corrections

    @property
    def commanded(self) -> np.ndarray | None:
        return self._first().commanded

    @property
    def safety(self) -> Any:
        lanes = getattr(self.loop, "lanes", None)
        return lanes[0].safety if lanes else getattr(self.loop, "safety", None)

    def on_event(self, state: LiveState, event: str, t_ns: int, arm: str,
                 fields: dict[str, Any]) -> None:
        """A loop event (``loop.on_event``, or replayed from a recording)."""
        with state.lock:
            tr = self.arms.get(arm)
            if event == "correction" and tr is not None:
                tr._pending.append(np.asarray(fields["delta_eps"], dtype=float)[:3].copy())
            elif event == "prediction" and tr is not None:
                target = np.asarray(fields["target"], dtype=float)
                tr.commanded = target.copy()
                for e in tr._pending:  # the target carries this cycle's corrections
                    if np.linalg.norm(e) > 0:
                        tr.corrections.append((target[:3] - e, e))
                tr._pending.clear()
                if arm == self.arm_name:
                    self.cycles += 1
                    self.tau_s = float(fields["tau"])
            elif event == "delta" and tr is not None:
                d = np.asarray(fields["delta"], dtype=float)
                if d.shape == (7,):
                    tr.delta = d.copy()
            state.version += 1

    def health(self) -> dict[str, Any]:
        """rate (Hz, measured), compute p50/p99 (us, the loop's own scheduler when it has one),
        late cycles, hold state and history."""
        iv = np.asarray(self.interval_s, dtype=float)
        cu = np.asarray(self.compute_us, dtype=float) * 1e3
        late = self.late_cycles
        sched = getattr(self.loop, "scheduler", None)
        if sched is not None:
            c = int(sched.cycles)
            cu = np.asarray(sched.compute_ns[max(0, c - _WINDOW) : c], dtype=float)
            late = int(sched.missed)
        s = self.safety
        rec = self.recorded
        if self.loop is None:
            holds = list(rec.get("holds", []))
            hold_reason = rec.get("hold_reason")
        else:
            holds = [f"{h.reason}" for h in list(getattr(s, "holds", []) or [])]
            hold_reason = getattr(s, "hold_reason", None)
        out = {
            "rate_hz": float(1.0 / np.median(iv)) if iv.size else float("nan"),
            "target_rate_hz": self.rate_hz,
            "compute_p50_us": float(np.percentile(cu, 50)) * 1e-3 if cu.size else float("nan"),
            "compute_p99_us": float(np.percentile(cu, 99)) * 1e-3 if cu.size else float("nan"),
            "late_cycles": late,
            "cycles": self.cycles,
            "holding": hold_reason is not None or bool(getattr(s, "estopped", False)),
            "hold_reason": hold_reason,
            "holds": holds,
            "estopped": bool(getattr(s, "estopped", False)),
            "paused": self.paused,
            "ended": self.ended,
        }
        out.update({k: rec[k] for k in ("rate_hz", "compute_p50_us", "compute_p99_us",
                                         "late_cycles") if k in rec})
        return out


class LiveState:
    """The newest of everything the view draws; every method is safe from any thread."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.joints: dict[str, np.ndarray] = {}  # arm device name -> q (7,) rad
        self.commanded_dq: dict[str, np.ndarray] = {}  # arm device name -> dq (7,) rad/s
        self.arm_sides: dict[str, str] = {}  # arm device name -> "right" / "left"
        self.touch: Any = None  # newest TouchFrame
        self.touch_motion = np.zeros((5, 2))  # du, dv px accumulated, decaying
        self.skin: Any = None  # newest SkinFrame
        self.skin_layout: np.ndarray | None = None  # (N, 3) m forearm frame, if the device has it
        self.imu: dict[str, Any] = {}  # imu device name -> newest ImuFrame
        self.loops: list[LoopWatch] = []
        self.version = 0  # bumped on every change

    # -- device observations -------------------------------------------------------------------
    def on_sample(self, dev: ObservedDevice, sample: Any) -> None:
        proto = dev.protocol
        with self.lock:
            self.version += 1
            if proto == "arm":
                q = np.asarray(getattr(sample, "q", ()), dtype=float)
                if q.shape == (7,) and np.isfinite(q).all():
                    self.joints[dev.name] = q.copy()
            elif proto == "touchpads":
                self.touch = sample
                du = np.nan_to_num(np.asarray(sample.du, dtype=float))
                dv = np.nan_to_num(np.asarray(sample.dv, dtype=float))
                if du.shape == (5,) and dv.shape == (5,):
                    self.touch_motion += np.column_stack([du, dv])
            elif proto == "skin":
                self.skin = sample
            elif proto == "imu":
                self.imu[dev.name] = sample

    def on_command(self, dev: ObservedDevice, dq: np.ndarray) -> None:
        with self.lock:
            self.commanded_dq[dev.name] = np.asarray(dq, dtype=float).copy()
            for w in self.loops:
                if w.arm_name == dev.name and w._read_pc_ns is not None and not w.ended:
                    w.compute_us.append((time.perf_counter_ns() - w._read_pc_ns) * 1e-3)
                    w._read_pc_ns = None

    def on_arm_read(self, dev: ObservedDevice) -> None:
        """A loop is reading the arm: one cycle starts (timing on the loop clock)."""
        with self.lock:
            for w in self.loops:
                if w.arm_name != dev.name or w.ended:
                    continue
                w._read_pc_ns = time.perf_counter_ns()
                if w.kind == "teleop":  # the TPC loop's cycles are counted by its probe
                    w.cycles += 1
                now = w.loop.clock.now_ns()
                if w._last_read_clock_ns is not None:
                    dt = (now - w._last_read_clock_ns) * 1e-9
                    w.interval_s.append(dt)
                    if dt > 1.5 / w.rate_hz:
                        w.late_cycles += 1
                w._last_read_clock_ns = now

    def decay_touch(self, factor: float) -> None:
        with self.lock:
            self.touch_motion *= factor

    # -- loops ---------------------------------------------------------------------------------
    def watch_loop(self, loop: Any) -> LoopWatch:
        """Observe ``loop`` (a TpcLoop, MultiArmLoop or TeleopLoop, before its ``run``): a TPC
        loop through its ``on_event`` hook (its own prediction, delta and corrections per arm);
        returns its watch."""
        lanes = list(getattr(loop, "lanes", ()))
        arms = [lane.arm for lane in lanes] or [loop.arm]
        w = LoopWatch(
            loop=loop,
            kind="tpc" if lanes else "teleop",
            side=_side_of(arms[0]),
            arm_name=str(getattr(arms[0], "name", "arm")),
            rate_hz=float(loop.config.rate_hz),
        )
        for lane in lanes:
            tr = ArmTrace(_side_of(lane.arm), float(lane.policy.duration_s))
            if lane.task.relative_to is None:  # a relative policy moves with the other hand
                n = max(2, min(120, int(tr.duration_s * 20) + 1))
                taus = np.linspace(0.0, tr.duration_s, n)
                mus, sig = lane.policy.predict_batch(taus)
                tr.taus = taus
                tr.mean_path = np.asarray(mus, dtype=float)[:, :3].copy()
                tr.cov_path = np.asarray(sig, dtype=float)[:, :3, :3].copy()
            w.arms[str(lane.name)] = tr
            w.duration_s = max(w.duration_s, tr.duration_s)
        if lanes:
            loop.on_event.append(lambda *ev: w.on_event(self, *ev))
        self.add_watch(w)
        return w

    def add_watch(self, w: LoopWatch) -> None:
        """Make ``w`` the current loop (the one before it has ended)."""
        with self.lock:
            for old in self.loops:
                old.ended = True
            self.loops.append(w)
            self.arm_sides.setdefault(w.arm_name, w.side)
            for name, tr in w.arms.items():
                self.arm_sides.setdefault(name, tr.side)
            self.version += 1

    def current(self) -> LoopWatch | None:
        with self.lock:
            return self.loops[-1] if self.loops else None

    def end_loop(self, w: LoopWatch) -> None:
        with self.lock:
            w.ended = True
            self.version += 1

    # -- operator actions ----------------------------------------------------------------------
    def pause(self) -> bool:
        """Pause the current loop (its own ``pause``: it holds every arm it drives)."""
        w = self.current()
        if w is None or w.ended:
            return False
        w.loop.pause(PAUSE_REASON)
        w.paused = True
        return True

    def resume(self) -> bool:
        """Resume it (its own ``resume``: motion restarts from the measured state)."""
        w = self.current()
        if w is None or not w.paused:
            return False
        w.loop.resume()
        w.paused = False
        return True

    def estop(self) -> bool:
        """E-stop the current loop (its own ``estop``); every observed arm is stopped too."""
        w = self.current()
        if w is not None and not w.ended:
            w.loop.estop(ESTOP_REASON)
            return True
        return False


def _side_of(arm: Any) -> str:
    side = getattr(getattr(arm, "config", None), "side", None)
    if side in ("right", "left"):
        return str(side)
    name = str(getattr(arm, "name", ""))
    return "left" if name.startswith("left") or name.startswith("l_") else "right"


class ObservedDevice:
    """A device proxy: every attribute and call goes to the device; reads and commands are
    also given to :class:`LiveState`."""

    def __init__(self, dev: Any, state: LiveState) -> None:
        self._dev = dev
        self._state = state
        self.protocol = str(getattr(dev, "protocol", ""))
        self.name = str(getattr(dev, "name", self.protocol))
        self.last_read_wall = 0.0
        self._read_lock = threading.Lock()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._dev, name)

    def __repr__(self) -> str:
        return f"ObservedDevice({self._dev!r})"

    def _seen(self, sample: Any) -> Any:
        self.last_read_wall = time.monotonic()
        self._state.on_sample(self, sample)
        return sample

    def read(self) -> Any:
        return self._seen(self._dev.read())

    def read_latest(self, max_age_s: float) -> Any:
        if self.protocol == "arm":
            self._state.on_arm_read(self)
        return self._seen(self._dev.read_latest(max_age_s))

    def send_velocity(self, dq: np.ndarray) -> None:
        self._dev.send_velocity(dq)
        self._state.on_command(self, dq)

    def poll(self) -> None:
        """Read the device for the view if nobody else has read it for :data:`IDLE_S`."""
        if time.monotonic() - self.last_read_wall < IDLE_S:
            return
        if getattr(getattr(self._dev, "state", None), "value", "") not in ("inactive", "active"):
            return
        with self._read_lock:
            sample = self._dev.read()
        stamp = getattr(sample, "stamp", None)
        if stamp is not None and getattr(stamp, "ok", False):
            self.last_read_wall = 0.0  # still idle: the view keeps reading
            self._state.on_sample(self, sample)

    # context-manager and lifecycle calls go straight through
    def __enter__(self) -> ObservedDevice:
        self._dev.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._dev.__exit__(*exc)


def observe_session(session: Any, state: LiveState) -> list[ObservedDevice]:
    """Replace every device of ``session.devices`` by its :class:`ObservedDevice` (idempotent)."""
    out: list[ObservedDevice] = []
    for name, dev in list(session.devices.items()):
        if not isinstance(dev, ObservedDevice):
            dev = ObservedDevice(dev, state)
            session.devices[name] = dev
            if dev.protocol == "arm":
                with state.lock:
                    state.arm_sides[dev.name] = _side_of(dev)
            if dev.protocol == "skin":
                layout = getattr(dev._dev, "layout", None)
                if isinstance(layout, np.ndarray) and layout.ndim == 2:
                    state.skin_layout = layout
        out.append(dev)
    return out
