"""Simulated Ergonomic Touchpads (backend ``sim.touchpads``): T0..T3 round the wrist, T4 on
the back of the hand (seed 001 §III-C).

Each pad reports, at ``rate_hz``, its relative finger motion ``(du, dv)`` in pixels (pad
coordinates) and a contact flag, like a relative pointing device. Motion comes from swipes:

* scripted: :meth:`SimTouchpads.swipe` ``(pad, du_px_s, dv_px_s, duration_s)`` starts a swipe
  now on the device clock; several may overlap (on one pad their velocities add);
  :meth:`SimTouchpads.touch` is a swipe without motion (a finger resting on a pad);
* generated: with ``auto_swipe_rate_hz > 0`` swipes start at random (Poisson, on a fixed grid
  of sample periods) on random pads in random directions.

A report covering ``(t - period, t]`` carries the exact integral of the swipe velocities over
that window, plus white jitter ``noise_px`` while the finger is down; with ``integer_counts``
the pad reports whole pixels and carries the sub-pixel remainder (like a mouse sensor).
:class:`~tpc_hw.samples.TouchFrame` ``du``/``dv`` are summed over every report since the
previous ``read()`` (reports still in flight under ``faults.latency_s`` wait for a later
read); a read with no new report returns zero motion with the old stamp. Motion of dropped
reports (``faults.drop_prob``) is lost, as with lost USB packets.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.samples import PAD_NAMES, Stamp, Status, TouchFrame

from .base import FaultConfig, RealTimeSync, SimDevice, rt_stat

N_PADS = len(PAD_NAMES)


@dataclass(frozen=True)
class SimTouchpadsConfig:
    rate_hz: float = ranged(100.0, 1.0, 2000.0, "report rate (Hz)")
    noise_px: float = ranged(0.3, 0.0, 50.0, "jitter std per report while touched (px)")
    integer_counts: bool = True
    contact_dropout_prob: float = ranged(0.0, 0.0, 1.0, "P(a touched pad reports no contact)")
    auto_swipe_rate_hz: float = ranged(0.0, 0.0, 100.0, "generated swipes per s (0: scripted only)")
    auto_swipe_speed_px_s: float = ranged(200.0, 0.0, 1e5, "speed of generated swipes (px/s)")
    auto_swipe_duration_s: float = ranged(0.3, 0.001, 60.0, "duration of generated swipes (s)")
    sample_thread: bool = field(
        default=False,
        metadata={"doc": "reports made on the device's own thread at rate_hz (monotonic clock)"},
    )
    faults: FaultConfig = FaultConfig()


@dataclass(frozen=True)
class Swipe:
    """A finger moving on ``pad`` at ``(du_px_s, dv_px_s)`` during ``[t0_ns, t1_ns)``."""

    pad: int
    du_px_s: float
    dv_px_s: float
    t0_ns: int
    t1_ns: int


class SimTouchpads(SimDevice[TouchFrame]):
    """Five simulated touchpads with scripted or generated swipes."""

    protocol = "touchpads"
    config_class = SimTouchpadsConfig

    def __init__(self, config: SimTouchpadsConfig | None = None, **kw: object) -> None:
        super().__init__(config, **kw)  # type: ignore[arg-type]
        self.swipes: list[Swipe] = []
        self._pending: deque[tuple[int, np.ndarray]] = deque()
        """Per-report motion (2, 5) px with the time it becomes visible (ns), not yet read (idle
        reports, no finger and no remainder, have none to add and are not queued)."""
        self._rem = np.zeros((2, N_PADS))
        self._gen_ns = 0
        self._gen_rng = np.random.default_rng([self.seed, 0x5419E])
        self._sampler_rt = RealTimeSync(self, "sampler", "touchpads")

    # -- scripting -----------------------------------------------------------------------------
    def swipe(self, pad: int, du_px_s: float, dv_px_s: float, duration_s: float) -> Swipe:
        """Start a swipe on ``pad`` (0..4) now: px/s in pad coordinates, for ``duration_s``."""
        if not (isinstance(pad, (int, np.integer)) and 0 <= int(pad) < N_PADS):
            raise ValueError(f"pad must be an int in 0..{N_PADS - 1}, got {pad!r}")
        vals = (float(du_px_s), float(dv_px_s), float(duration_s))
        if not all(np.isfinite(vals)) or duration_s < 0:
            raise ValueError(f"swipe needs finite velocities and duration >= 0, got {vals}")
        with self._lock:
            if self.state.value in ("inactive", "active"):
                self.sync()  # reports due so far do not see the new finger
            t0 = self.clock.now_ns()
            s = Swipe(int(pad), vals[0], vals[1], t0, t0 + round(duration_s * 1e9))
            self.swipes.append(s)
            return s

    def touch(self, pad: int, duration_s: float) -> Swipe:
        """A finger resting on ``pad`` for ``duration_s`` (contact, no motion)."""
        return self.swipe(pad, 0.0, 0.0, duration_s)

    def clear(self) -> None:
        """Lift every finger now."""
        with self._lock:
            if self.state.value in ("inactive", "active"):
                self.sync()
            self.swipes.clear()

    # -- sampling thread -------------------------------------------------------------------------
    _sampler = rt_stat("thread", "The sampling thread (monotonic clock), None when not running.")
    sampler_cpu_ns = rt_stat("cpu_ns", "CPU time spent by the sampling thread (ns); 0 without one.")
    sampler_steps = rt_stat("steps", "Report syncs the sampling thread ran.")

    # -- SimDevice -----------------------------------------------------------------------------
    def _on_sim_open(self, t_ns: int) -> None:
        self._pending.clear()
        self._rem[:] = 0.0
        self._gen_ns = t_ns
        self._gen_rng = np.random.default_rng([self.seed, 0x5419E])
        self._sampler_rt.stop()
        self._sampler_rt.start(self.config.sample_thread)

    def _on_close(self) -> None:
        self._sampler_rt.stop()

    def _advance(self, t_ns: int) -> None:
        c: SimTouchpadsConfig = self.config
        if c.auto_swipe_rate_hz <= 0:
            return
        period = self.period_ns
        p = min(1.0, c.auto_swipe_rate_hz * period * 1e-9)
        n = (t_ns - self._gen_ns) // period
        if n > 100_000:  # a long jump: only the last 100k periods can start swipes
            self._gen_ns += (n - 100_000) * period
            n = 100_000
        for k in range(1, n + 1):
            if self._gen_rng.random() < p:
                t0 = self._gen_ns + k * period
                phi = self._gen_rng.uniform(0.0, 2 * np.pi)
                v = c.auto_swipe_speed_px_s
                pad = int(self._gen_rng.integers(N_PADS))
                dur = round(c.auto_swipe_duration_s * 1e9)
                self.swipes.append(Swipe(pad, v * np.cos(phi), v * np.sin(phi), t0, t0 + dur))
        self._gen_ns += max(0, n) * period

    def _capture(self, stamp: Stamp) -> TouchFrame:
        c: SimTouchpadsConfig = self.config
        t1 = self._sim_ns
        t0 = t1 - self.period_ns
        if not self._finger_down(t0, t1) and not self._rem.any():
            return self._capture_idle(stamp)
        motion = np.zeros((2, N_PADS))
        contact = np.zeros(N_PADS, dtype=bool)
        for s in self.swipes:
            overlap_s = (min(t1, s.t1_ns) - max(t0, s.t0_ns)) * 1e-9
            if overlap_s > 0 or s.t0_ns <= t1 < s.t1_ns:
                contact[s.pad] = True
                motion[0, s.pad] += s.du_px_s * max(overlap_s, 0.0)
                motion[1, s.pad] += s.dv_px_s * max(overlap_s, 0.0)
        self.swipes = [s for s in self.swipes if s.t1_ns > t1]
        if c.noise_px > 0:
            motion += self.rng.normal(0.0, c.noise_px, (2, N_PADS)) * contact
        if c.contact_dropout_prob > 0:
            contact &= self.rng.random(N_PADS) >= c.contact_dropout_prob
        if c.integer_counts:
            total = motion + self._rem
            counts = np.trunc(total)
            self._rem = total - counts
            self._rem[:, ~contact] = 0.0  # lifting the finger loses the sub-pixel remainder
            motion = counts
        self._pending.append((stamp.t_host_ns, motion))
        # du/dv of the stored frame are this report's; read() sums the reports it delivers
        return TouchFrame(stamp, motion[0].copy(), motion[1].copy(), contact, PAD_NAMES)

    def _finger_down(self, t0: int, t1: int) -> bool:
        """Whether any swipe touches a pad during the report window ``(t0, t1]``."""
        for s in self.swipes:
            if min(t1, s.t1_ns) > max(t0, s.t0_ns) or s.t0_ns <= t1 < s.t1_ns:
                return True
        return False

    def _capture_idle(self, stamp: Stamp) -> TouchFrame:
        """:meth:`_capture` when no finger is down and no sub-pixel remainder is carried: zero
        motion, no contact; the random draws of the general path are still made, so the noise
        stream (and every later report) is the same as if that path had run."""
        c: SimTouchpadsConfig = self.config
        if self.swipes:
            t1 = self._sim_ns
            self.swipes = [s for s in self.swipes if s.t1_ns > t1]
        if c.noise_px > 0:
            self.rng.normal(0.0, c.noise_px, (2, N_PADS))
        if c.contact_dropout_prob > 0:
            self.rng.random(N_PADS)
        # no motion to queue for read(): adding zeros leaves its sum unchanged (its total starts
        # at +0.0 and never becomes -0.0)
        return TouchFrame(stamp, np.zeros(N_PADS), np.zeros(N_PADS),
                          np.zeros(N_PADS, dtype=bool), PAD_NAMES)

    def _read(self) -> TouchFrame:
        frame = super()._read()
        if frame.stamp.status is not Status.OK:
            return frame
        now = self.clock.now_ns()
        total = np.zeros((2, N_PADS))
        # every report visible by now and not read yet (with latency, later ones wait)
        while self._pending and self._pending[0][0] <= now:
            total += self._pending.popleft()[1]
        return TouchFrame(frame.stamp, total[0], total[1], frame.contact, frame.pads)
