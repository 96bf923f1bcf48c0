"""Simulated ROBOSKIN forearm patch (backend ``sim.skin``): 30 triangles x 12 taxels.

Layout (:attr:`SimSkin.layout`, (360, 3) m, forearm frame): the iCub ``r_forearm`` link frame
(icub-models: origin near the elbow on the forearm axis, -x from the elbow toward the wrist,
+y lateral, +z up when the elbow is bent 90 deg with the palm down). The triangles (side
``triangle_side_m``) tile a cylinder of radius ``radius_m`` round the x axis between
``x_start_m`` and 2 sides further toward the wrist: 10 strips round the circumference x 3
triangles along the axis. Inside a triangle the 12 taxels sit on a barycentric lattice;
taxel 3 is at the centre and taxels 6 and 10 are the thermal pads (reference
``roboskin_can.md`` §2, §7), which barely respond to touch and are flagged not valid unless
``thermal_pads_valid``. :attr:`SimSkin.taxel_ids` rows are (board CAN address, triangle index
on the board, taxel 0..11): 16 triangles on the first board, 14 on the second.

Capacitive response to a contact (:meth:`SimSkin.press`: centre, force, radius, duration,
sliding velocity): the centre is projected on the skin; the contact pressure
``p = F / (pi R^2)`` reaches each taxel through a soft disc profile (logistic edge of width
``edge_m``), and the taxel's response saturates, ``gain_i * max_response * (1 - exp(-p /
p_sat))`` (counts), monotone in force. Contacts add their pressures.

Wire convention (§2 "Meaning of the byte values"): ``raw`` uint8, ``noload_i - response -
drift + noise``, clipped to 0..255, so 255 side = no touch and lower = more pressure; at rest a
taxel reads about ``noload`` (240). Drift: a slow common thermal wave, a per-taxel rate and
random walk (positive drift lowers raw, like a touch). Dead taxels are stuck at 0 or 255.

Compensated ``pressure`` (§5, iCub skinManager, re-implemented because it is a few lines and
the YARP module cannot be imported): ``x = 255 - raw``; a calibration gives per taxel the
baseline (mean x) and the touch threshold (95th percentile - mean, >= 1); each sample
``d = min(255, x - baseline)``, touched when ``d > thr + add_threshold``, and the baseline
follows the drift, ``baseline += gain * 0.02 * d / thr`` (gain ``compensation_gain`` untouched,
``contact_compensation_gain`` while touched). ``pressure = d`` where touched, else 0 (with
``zero_below_threshold``; skinManager's own default output is ``max(0, d)``), 0 on invalid
taxels. A taxel is invalid if it is stuck (the board's out-of-range diagnostic) or its
calibrated baseline is within ``min_baseline`` of 0 or 255.

The start-up calibration of skinManager happens before ``open()`` returns (from simulated
untouched samples at the open time, no clock time passes); :meth:`SimSkin.calibrate_baseline`
re-calibrates on the device clock (it sleeps on the clock: instant with a SimClock).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.errors import ConfigError
from tpc_hw.samples import SkinFrame, Stamp

from .base import FaultConfig, SimDevice

N_TRIANGLES = 30
TAXELS_PER_TRIANGLE = 12
N_TAXELS = N_TRIANGLES * TAXELS_PER_TRIANGLE
THERMAL_TAXELS = (6, 10)
CENTRE_TAXEL = 3
STRIPS_AROUND = 10
TRIANGLES_ALONG = 3
STARTUP_CAL_SAMPLES = 40
MIN_TOUCH_THR = 1.0


@dataclass(frozen=True)
class SimSkinConfig:
    rate_hz: float = ranged(20.0, 1.0, 1000.0, "board period 50 ms (Hz)")
    boards: tuple[int, int] = field(
        default=(8, 9), metadata={"range": (1, 14), "doc": "CAN addresses of the two MTBs"}
    )
    radius_m: float = ranged(0.04, 0.01, 0.2, "forearm cylinder radius (m)")
    x_start_m: float = ranged(-0.015, -0.5, 0.5, "elbow-side edge of the patch on x (m)")
    noload: int = ranged(240, 0, 255, "raw value at rest (MTB noLoad)")
    noload_spread: float = ranged(2.0, 0.0, 50.0, "std of the per-taxel rest level (counts)")
    noise_counts: float = ranged(0.6, 0.0, 50.0, "white noise std (counts)")
    max_response: float = ranged(200.0, 1.0, 255.0, "saturated response (counts)")
    p_sat_pa: float = ranged(20e3, 1.0, 1e7, "pressure scale of the saturation (Pa)")
    gain_spread: float = ranged(0.15, 0.0, 0.9, "std of the per-taxel gain (relative)")
    edge_m: float = ranged(0.0015, 1e-5, 0.05, "softness of the contact edge (m)")
    drift_rate_counts_s: float = ranged(0.005, 0.0, 10.0, "std of the per-taxel drift rate")
    drift_walk_counts_sqrt_s: float = ranged(0.02, 0.0, 10.0, "per-taxel drift random walk")
    thermal_amplitude_counts: float = ranged(1.0, 0.0, 100.0, "common thermal drift amplitude")
    thermal_period_s: float = ranged(600.0, 1.0, 1e6, "common thermal drift period (s)")
    n_dead_taxels: int = ranged(3, 0, N_TAXELS, "taxels stuck at 0 or 255")
    thermal_pads_valid: bool = False
    add_threshold: float = ranged(2.0, 0.0, 255.0, "skinManager addThreshold (counts)")
    compensation_gain: float = ranged(0.2, 0.0, 10.0, "skinManager compensationGain")
    contact_compensation_gain: float = ranged(0.0, 0.0, 10.0, "contactCompensationGain")
    min_baseline: float = ranged(3.0, 0.0, 127.0, "skinManager minBaseline (counts)")
    smooth_filter: bool = False
    smooth_factor: float = ranged(0.5, 0.0, 0.99, "skinManager smoothFactor")
    binarization: bool = False
    zero_below_threshold: bool = True
    faults: FaultConfig = FaultConfig()


@dataclass(frozen=True)
class Press:
    """One contact: centre (m, forearm frame) at ``t0_ns`` moving at ``velocity_m_s``."""

    center_xyz: np.ndarray
    force_n: float
    radius_m: float
    t0_ns: int
    t1_ns: int
    velocity_m_s: np.ndarray

    def center_at(self, t_ns: int) -> np.ndarray:
        """Centre at ``t_ns``. A finger slides *on* the skin: the velocity's component along
        the forearm axis moves the centre along x, its component round the axis (tangent to
        the cylinder at the start) turns it about x at ``v_t / rho`` rad/s, so a slide round
        the arm keeps its arc speed (a straight tangent line re-projected on the cylinder
        would slow down and stop short: atan(6 cm / 4 cm) is 56 deg, not 86)."""
        dt = (t_ns - self.t0_ns) * 1e-9
        c, v = self.center_xyz, self.velocity_m_s
        rho = float(np.hypot(c[1], c[2]))
        if rho < 1e-9:
            return c + v * dt
        e_phi = np.array([0.0, -c[2], c[1]]) / rho
        phi = float(np.arctan2(c[2], c[1])) + float(v @ e_phi) / rho * dt
        return np.array([c[0] + v[0] * dt, rho * np.cos(phi), rho * np.sin(phi)])


def _triangle_lattice() -> np.ndarray:
    """Barycentric coordinates (12, 3) of the taxels in a triangle (taxel 3 at the centre)."""
    pts = [np.array([i, j, 3 - i - j]) / 3.0 for i in range(4) for j in range(4 - i)]
    centre = np.full(3, 1 / 3)
    ring = sorted((p for p in pts if not np.allclose(p, centre)),
                  key=lambda p: np.arctan2(p[1] - p[2], p[0] - 0.5 * (p[1] + p[2])))
    ring = [centre + 0.8 * (p - centre) for p in ring]  # keep the pads off the edges
    thermal = [centre + 0.35 * (np.eye(3)[k] - centre) for k in (1, 2)]
    order = [ring[0], ring[1], ring[2], centre, ring[3], ring[4], thermal[0], ring[5], ring[6],
             ring[7], thermal[1], ring[8]]
    return np.array(order)


def forearm_layout(radius_m: float = 0.04, x_start_m: float = -0.015,
                   boards: Sequence[int] = (8, 9)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(positions (360, 3) m, outward normals (360, 3), taxel_ids (360, 3) int32)``."""
    h = 2 * np.pi * radius_m / STRIPS_AROUND  # strip height round the circumference
    a = 2 * h / np.sqrt(3)  # triangle side
    bary = _triangle_lattice()
    pos, ids = [], []
    tri = 0
    for j in range(STRIPS_AROUND):
        for k in range(TRIANGLES_ALONG):
            u0 = k * a / 2  # along the axis, from the elbow-side edge
            up = (j + k) % 2 == 0
            s_base, s_apex = (j * h, (j + 1) * h) if up else ((j + 1) * h, j * h)
            verts = np.array([[u0, s_base], [u0 + a, s_base], [u0 + a / 2, s_apex]])
            us = bary @ verts
            phi = us[:, 1] / radius_m
            x = x_start_m - us[:, 0]
            pos.append(np.column_stack([x, radius_m * np.cos(phi), radius_m * np.sin(phi)]))
            board = boards[0] if tri < 16 else boards[1]
            ids.append([(board, tri if tri < 16 else tri - 16, t) for t in range(12)])
            tri += 1
    p = np.concatenate(pos)
    normals = p.copy()
    normals[:, 0] = 0.0
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return p, normals, np.array(ids, dtype=np.int32).reshape(N_TAXELS, 3)


class SimSkin(SimDevice[SkinFrame]):
    """A simulated 360-taxel forearm skin with skinManager-style drift compensation."""

    protocol = "skin"
    config_class = SimSkinConfig

    def __init__(self, config: SimSkinConfig | None = None, **kw: object) -> None:
        super().__init__(config, **kw)  # type: ignore[arg-type]
        c: SimSkinConfig = self.config
        if len(set(c.boards)) != 2:
            raise ConfigError(f"expected two different board addresses, got {c.boards}")
        self._layout, self.normals, self._ids = forearm_layout(c.radius_m, c.x_start_m, c.boards)
        init = np.random.default_rng([self.seed, 0x5C1])
        self.thermal = np.isin(self._ids[:, 2], THERMAL_TAXELS)
        self.taxel_gain = np.clip(1 + init.normal(0, c.gain_spread, N_TAXELS), 0.1, None)
        self.taxel_gain[self.thermal] *= 0.2
        self.rest = c.noload + init.normal(0, c.noload_spread, N_TAXELS)
        self.drift_rate = init.normal(0, c.drift_rate_counts_s, N_TAXELS)
        self.thermal_phase = init.uniform(0, 2 * np.pi)
        dead = init.choice(N_TAXELS, size=c.n_dead_taxels, replace=False)
        self.dead = np.zeros(N_TAXELS, dtype=bool)
        self.dead[dead] = True
        """Ground truth: stuck taxels."""
        self.dead_value = np.where(init.random(N_TAXELS) < 0.5, 0, 255).astype(np.uint8)
        self.presses: list[Press] = []
        self._walk = np.zeros(N_TAXELS)
        self._walk_ns = 0
        self._walk_rng = np.random.default_rng([self.seed, 0xD21F7])
        self.baseline = np.zeros(N_TAXELS)
        self.initial_baseline = np.zeros(N_TAXELS)
        self.threshold = np.ones(N_TAXELS)
        self._d_old = np.zeros(N_TAXELS)
        self._cal_ok = np.ones(N_TAXELS, dtype=bool)

    # -- geometry and ids ----------------------------------------------------------------------
    @property
    def layout(self) -> np.ndarray:
        """Taxel positions (360, 3), m, forearm frame (``r_forearm``)."""
        return self._layout.copy()

    @property
    def taxel_ids(self) -> np.ndarray:
        """(360, 3) int32 rows of (board CAN address, triangle on the board, taxel 0..11)."""
        return self._ids.copy()

    @property
    def valid(self) -> np.ndarray:
        """Taxels whose pressure is meaningful (not stuck, calibrated, not a thermal pad)."""
        v = ~self.dead & self._cal_ok
        if not self.config.thermal_pads_valid:
            v &= ~self.thermal
        return v

    @property
    def compensation(self) -> np.ndarray:
        """Baseline change since the last calibration (counts; skinManager's monitor output)."""
        return self.baseline - self.initial_baseline

    # -- scripting -----------------------------------------------------------------------------
    def press(self, center_xyz: Sequence[float], force_n: float, radius_m: float,
              duration_s: float, velocity_m_s: Sequence[float] = (0.0, 0.0, 0.0)) -> Press:
        """A contact starting now: centre (m, forearm frame; projected on the skin), force (N),
        contact radius (m), duration (s), sliding velocity (m/s, forearm frame)."""
        c = np.asarray(center_xyz, dtype=float).reshape(3)
        v = np.asarray(velocity_m_s, dtype=float).reshape(3)
        vals = (float(force_n), float(radius_m), float(duration_s))
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(v)) and np.all(np.isfinite(vals))):
            raise ValueError("press needs finite centre, velocity, force, radius and duration")
        if force_n < 0 or radius_m <= 0 or duration_s < 0:
            raise ValueError(f"press needs force >= 0, radius > 0, duration >= 0, got {vals}")
        with self._lock:
            if self.state.value in ("inactive", "active"):
                self.sync()
            t0 = self.clock.now_ns()
            p = Press(c, vals[0], vals[1], t0, t0 + round(vals[2] * 1e9), v)
            self.presses.append(p)
            return p

    def release_all(self) -> None:
        """Lift every contact now."""
        with self._lock:
            if self.state.value in ("inactive", "active"):
                self.sync()
            self.presses.clear()

    def calibrate_baseline(self, duration_s: float = 1.0) -> None:
        """Re-measure baseline and thresholds over ``duration_s`` of samples (do not touch).

        Blocks on the device clock (sleep_until; a SimClock advances at once); other threads
        may read meanwhile. Raises LifecycleError in ERROR, DeviceTimeoutError if no sample
        arrives (frozen device); the previous calibration is then kept."""
        samples = self._record_window("calibrate_baseline", duration_s)
        with self._lock:
            self._finish_calibration(np.array(samples))

    # -- physics -------------------------------------------------------------------------------
    def _on_sim_open(self, t_ns: int) -> None:
        self._walk = np.zeros(N_TAXELS)
        self._walk_ns = t_ns
        self._walk_rng = np.random.default_rng([self.seed, 0xD21F7])
        # skinManager's start-up calibration, done before the device is handed out
        untouched = [self._raw(t_ns, touch=False) for _ in range(STARTUP_CAL_SAMPLES)]
        self._finish_calibration(np.array(untouched))

    def _advance(self, t_ns: int) -> None:
        c: SimSkinConfig = self.config
        period = self.period_ns
        n = (t_ns - self._walk_ns) // period
        if n > 0 and c.drift_walk_counts_sqrt_s > 0:
            std = c.drift_walk_counts_sqrt_s * np.sqrt(period * 1e-9)
            chunks, left = divmod(int(n), 256)
            for _ in range(chunks):
                self._walk += self._walk_rng.normal(0, std, (256, N_TAXELS)).sum(axis=0)
            if left:
                self._walk += self._walk_rng.normal(0, std, (left, N_TAXELS)).sum(axis=0)
        self._walk_ns += max(0, n) * period

    def drift(self, t_ns: int | None = None) -> np.ndarray:
        """Drift (counts, positive lowers raw) of each taxel at ``t_ns`` (default: now)."""
        c: SimSkinConfig = self.config
        t = ((self._sim_ns if t_ns is None else t_ns) - self._t_open_ns) * 1e-9
        wave = c.thermal_amplitude_counts * np.sin(2 * np.pi * t / c.thermal_period_s
                                                   + self.thermal_phase)
        return wave * self.taxel_gain + self.drift_rate * t + self._walk

    def response(self, t_ns: int) -> np.ndarray:
        """Noise-free touch response (counts, >= 0) of every taxel at ``t_ns``."""
        c: SimSkinConfig = self.config
        pressure = np.zeros(N_TAXELS)
        for p in self.presses:
            if not (p.t0_ns <= t_ns < p.t1_ns) or p.force_n <= 0:
                continue
            centre = p.center_at(t_ns)
            rho = np.hypot(centre[1], centre[2])
            if rho > 1e-9:
                centre = np.array([centre[0], *(centre[1:] * c.radius_m / rho)])
            dist = np.linalg.norm(self._layout - centre, axis=1)
            profile = 1.0 / (1.0 + np.exp(np.clip((dist - p.radius_m) / c.edge_m, -50, 50)))
            pressure += p.force_n / (np.pi * p.radius_m**2) * profile
        return self.taxel_gain * c.max_response * (1.0 - np.exp(-pressure / c.p_sat_pa))

    def _raw(self, t_ns: int, touch: bool = True) -> np.ndarray:
        c: SimSkinConfig = self.config
        x = self.drift(t_ns) + self.rng.normal(0, c.noise_counts, N_TAXELS)
        if touch:
            x = x + self.response(t_ns)
        raw = np.clip(np.rint(self.rest - x), 0, 255).astype(np.uint8)
        raw[self.dead] = self.dead_value[self.dead]
        return raw

    # -- skinManager compensation --------------------------------------------------------------
    def _finish_calibration(self, raws: np.ndarray) -> None:
        """skinManager ``calibrationFinish``: baseline = mean, threshold = p95 - mean (>= 1)."""
        c: SimSkinConfig = self.config
        x = 255.0 - raws.astype(float)
        n = x.shape[0]
        self.baseline = x.mean(axis=0)
        hist = np.stack([np.bincount(col.astype(int), minlength=256) for col in x.T])
        cdf = np.cumsum(hist, axis=1)
        p95 = np.argmax(cdf > 0.95 * n, axis=1).astype(float)
        self.threshold = np.maximum(p95 - self.baseline, MIN_TOUCH_THR)
        self.initial_baseline = self.baseline.copy()
        self._d_old = np.zeros(N_TAXELS)
        self._cal_ok = (self.baseline >= c.min_baseline) & (self.baseline <= 255 - c.min_baseline)

    def _compensate(self, raw: np.ndarray) -> np.ndarray:
        c: SimSkinConfig = self.config
        x = 255.0 - raw.astype(float)
        d = np.minimum(255.0, x - self.baseline)
        limit = self.threshold + c.add_threshold
        touch = d > limit
        if c.smooth_filter:
            df = (1 - c.smooth_factor) * d + c.smooth_factor * self._d_old
            self._d_old = df
        else:
            df = d
        touch_f = df > limit
        if c.binarization:
            out = np.where(touch_f, 100.0, 0.0)
        elif c.zero_below_threshold:
            out = np.where(touch_f, df, 0.0)
        else:
            out = np.maximum(0.0, df)
        gain = np.where(touch, c.contact_compensation_gain, c.compensation_gain) * 0.02
        self.baseline = self.baseline + gain * d / self.threshold
        out[~self.valid] = 0.0
        return out

    # -- SimDevice -----------------------------------------------------------------------------
    def _capture(self, stamp: Stamp) -> SkinFrame:
        t = self._sim_ns
        raw = self._raw(t)
        self.presses = [p for p in self.presses if p.t1_ns > t]
        if self._cal_samples is not None:
            self._cal_samples.append(raw)
        pressure = self._compensate(raw)
        return SkinFrame(stamp, raw, pressure, self._ids.copy(), self.valid)
