"""Simulated upper-arm 6-axis FT sensor (backend ``sim.ft``, kind ``"ft"``).

The raw wrench (sensor frame ``r_arm_ft``, :mod:`tpc_hw.kinds.force_torque`), quasi-static,
from :class:`tpc_hw.robot.ft_load.FtLoadModel`::

    raw = W_gravity(q) + W_contacts(q) + mount_offset + drift(t) + noise

* ``q``: the attached arm's ground truth (:meth:`SimForceTorque.attach` ``arm=``: a SimArm's
  ``true_q``, or any callable returning (7,) rad), else the configured ``q`` (a still arm).
  The posture is taken when a read catches up, so every sample of one catch-up shares it.
* contacts, each a force on the arm at a point (all add):

  - the teacher's touches on the forearm skin (``attach(skin=...)``: a SimSkin's active
    ``presses``): force ``force_n`` pushing into the skin (along minus the outward normal of
    the forearm cylinder at the press centre, ``r_forearm`` frame) at the press centre;
  - scripted pushes, :meth:`SimForceTorque.push` (point and force in any URDF frame, duration);
  - the hand meeting an object: a sphere (``object_xyz_m`` in ``root_link``, radius
    ``object_radius_m``, 0 = none; :meth:`SimForceTorque.set_object`) pushes the palm
    (``r_hand_dh_frame`` origin) out along the sphere's normal with ``stiffness * depth``.

* ``mount_offset``: drawn once from the seed (std ``offset_std_force_n`` / ``_torque_nm``): the
  strain of mounting that the offset calibration removes; ``drift``: a random walk
  (``drift_force_n_sqrt_s`` / ``drift_torque_nm_sqrt_s``, per sample period); ``noise``: white.

Readings are ``raw - offset``; the offset starts at zero and :meth:`calibrate_offset` measures it
(mean raw wrench over a duration, on the device clock). Fault knobs as every sim
(:class:`~tpc_hw.sim_backends.base.FaultConfig`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.interfaces import State
from tpc_hw.kinds.force_torque import FT_FRAMES, OffsetWrench, WrenchFrame
from tpc_hw.samples import Stamp
from tpc_hw.sim_backends.arm import DEFAULT_Q0

from .base import FaultConfig, SimDevice


@dataclass(frozen=True)
class SimForceTorqueConfig:
    side: Literal["right", "left"] = "right"
    rate_hz: float = ranged(100.0, 1.0, 2000.0, "samples per second (analog:o period 10 ms)")
    q: tuple[float, ...] = DEFAULT_Q0
    """Arm posture (rad, 7) used when no arm is attached."""
    noise_force_n: float = ranged(0.05, 0.0, 50.0, "white noise std of each force axis (N)")
    noise_torque_nm: float = ranged(0.002, 0.0, 5.0, "white noise std of each torque axis")
    offset_std_force_n: float = ranged(2.0, 0.0, 200.0, "std of the mounting offset (N)")
    offset_std_torque_nm: float = ranged(0.1, 0.0, 20.0, "std of the mounting offset (N.m)")
    drift_force_n_sqrt_s: float = ranged(0.01, 0.0, 10.0, "offset random walk (N/sqrt(s))")
    drift_torque_nm_sqrt_s: float = ranged(5e-4, 0.0, 1.0, "offset random walk (N.m/sqrt(s))")
    object_xyz_m: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata={"range": (-5.0, 5.0), "doc": "sphere centre (m)"})
    object_radius_m: float = ranged(0.0, 0.0, 1.0, "sphere radius (m); 0: no object")
    object_stiffness_n_m: float = ranged(2000.0, 1.0, 1e6, "contact stiffness (N/m)")
    faults: FaultConfig = FaultConfig()

    def __post_init__(self) -> None:
        q = np.asarray(self.q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be 7 finite joint angles (rad), got {self.q!r}")


@dataclass(frozen=True)
class Push:
    """A force ``force_xyz`` (N, axes of ``frame``) at ``point_xyz`` (m, ``frame``)."""

    frame: str
    point_xyz: np.ndarray
    force_xyz: np.ndarray
    t0_ns: int
    t1_ns: int


class SimForceTorque(OffsetWrench, SimDevice[WrenchFrame]):
    """A simulated iCub upper-arm FT sensor implementing :class:`ForceTorque`."""

    protocol = "ft"
    config_class = SimForceTorqueConfig

    def __init__(self, config: SimForceTorqueConfig | None = None, *, arm: Any = None,
                 skin: Any = None, **kw: Any) -> None:
        super().__init__(config, **kw)
        c: SimForceTorqueConfig = self.config
        from tpc_hw.robot.ft_load import FtLoadModel

        self.model = FtLoadModel(c.side)
        self._frame = FT_FRAMES[c.side]
        px = "r_" if c.side == "right" else "l_"
        self._forearm, self._palm = f"{px}forearm", f"{px}hand_dh_frame"
        init = np.random.default_rng([self.seed, 0xF7])
        self.mount_offset = np.concatenate([init.normal(0, c.offset_std_force_n, 3),
                                            init.normal(0, c.offset_std_torque_nm, 3)])
        """Ground truth: the mounting offset (N, N·m)."""
        self._offset = np.zeros(6)
        self._drift = np.zeros(6)
        self._drift_ns = 0
        self._drift_rng = np.random.default_rng([self.seed, 0xD7])
        self.pushes: list[Push] = []
        self.object_xyz = np.asarray(c.object_xyz_m, dtype=float)
        self.object_radius_m = float(c.object_radius_m)
        self._q_source: Callable[[], np.ndarray] | None = None
        self._skin: Any = None
        self.attach(arm=arm, skin=skin)

    # -- the simulated world -------------------------------------------------------------------
    def attach(self, *, arm: Any = None, skin: Any = None) -> None:
        """Link the sensor to the arm it sits on (a SimArm, whose ``true_q`` gives the posture,
        or a callable returning q (7,) rad) and to the forearm skin the teacher touches (a
        SimSkin: its active ``presses`` push on the arm). ``None`` leaves a link unchanged."""
        if arm is not None:
            self._q_source = arm if callable(arm) else (lambda: arm.true_q)
        if skin is not None:
            self._skin = skin

    def push(self, point_xyz: Sequence[float], force_xyz: Sequence[float], duration_s: float,
             frame: str = "") -> Push:
        """A force (N, axes of ``frame``) at a point (m, ``frame``; default the forearm link
        ``r_forearm``) on the arm, starting now, for ``duration_s``."""
        p = np.asarray(point_xyz, dtype=float).reshape(3)
        f = np.asarray(force_xyz, dtype=float).reshape(3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(f)) and 0 <= duration_s < 1e6):
            raise ValueError("push needs a finite point, force and a duration in [0, 1e6) s")
        frame = frame or self._forearm
        if not self.model.model.existFrame(frame):
            raise ValueError(f"no frame {frame!r} in the arm model")
        with self._lock:
            if self.state in (State.INACTIVE, State.ACTIVE):
                self.sync()
            t0 = self.clock.now_ns()
            push = Push(frame, p, f, t0, t0 + round(duration_s * 1e9))
            self.pushes.append(push)
            return push

    def release_all(self) -> None:
        """End every scripted push now."""
        with self._lock:
            if self.state in (State.INACTIVE, State.ACTIVE):
                self.sync()
            self.pushes.clear()

    def set_object(self, center_xyz: Sequence[float], radius_m: float) -> None:
        """Place the sphere the hand can meet (m, ``root_link``); radius 0 removes it."""
        c = np.asarray(center_xyz, dtype=float).reshape(3)
        if not (np.all(np.isfinite(c)) and 0 <= radius_m <= 1):
            raise ValueError("object needs a finite centre and a radius in [0, 1] m")
        with self._lock:
            if self.state in (State.INACTIVE, State.ACTIVE):
                self.sync()
            self.object_xyz, self.object_radius_m = c, float(radius_m)

    def q_now(self) -> np.ndarray:
        """The arm posture used for the samples (rad, (7,))."""
        if self._q_source is not None:
            return np.asarray(self._q_source(), dtype=float).reshape(7)
        return np.asarray(self.config.q, dtype=float)

    def contact_wrench(self, q: np.ndarray, t_ns: int) -> np.ndarray:
        """Noise-free wrench (6,) of every contact active at ``t_ns`` (sensor frame)."""
        points: list[np.ndarray] = []
        forces: list[np.ndarray] = []
        p_fa, R_fa = self.model.frame_placement(q, self._forearm)
        for press in getattr(self._skin, "presses", ()) if self._skin is not None else ():
            if not (press.t0_ns <= t_ns < press.t1_ns) or press.force_n <= 0:
                continue
            c = np.asarray(press.center_at(t_ns), dtype=float)
            rho = float(np.hypot(c[1], c[2]))
            radius = float(getattr(self._skin.config, "radius_m", rho))
            normal = np.array([0.0, c[1] / rho, c[2] / rho]) if rho > 1e-9 else np.zeros(3)
            surface = np.array([c[0], *(normal[1:] * radius)])
            points.append(p_fa + R_fa @ surface)
            forces.append(R_fa @ (-press.force_n * normal))
        for push in self.pushes:
            if push.t0_ns <= t_ns < push.t1_ns:
                p, R = self.model.frame_placement(q, push.frame)
                points.append(p + R @ push.point_xyz)
                forces.append(R @ push.force_xyz)
        if self.object_radius_m > 0:
            palm, _ = self.model.frame_placement(q, self._palm)
            d = palm - self.object_xyz
            dist = float(np.linalg.norm(d))
            depth = self.object_radius_m - dist
            if depth > 0 and dist > 1e-9:
                points.append(palm)
                forces.append(self.config.object_stiffness_n_m * depth * d / dist)
        if not points:
            return np.zeros(6)
        return self.model.point_wrench(q, np.array(points), np.array(forces))

    # -- offset calibration --------------------------------------------------------------------
    def calibrate_offset(self, duration_s: float = 1.0) -> np.ndarray:
        """Mean raw wrench over ``duration_s`` becomes the offset (arm still, untouched).

        Steps the device clock through the window (instant with a SimClock,
        :meth:`SimDevice._record_window`); DeviceTimeoutError (old offset kept) if no sample
        came."""
        samples = self._record_window("calibrate_offset", duration_s)
        with self._lock:
            new = np.mean(samples, axis=0)
            delta, self._offset = new - self._offset, new
            last = self._latest
            if last is not None:  # the newest sample, re-based on the new offset
                self._latest = WrenchFrame(last.stamp, last.force - delta[:3],
                                           last.torque - delta[3:], last.frame)
            self._in_flight = type(self._in_flight)(
                WrenchFrame(s.stamp, s.force - delta[:3], s.torque - delta[3:], s.frame)
                for s in self._in_flight)
            return new.copy()

    # -- SimDevice -----------------------------------------------------------------------------
    def _on_sim_open(self, t_ns: int) -> None:
        self._drift = np.zeros(6)
        self._drift_ns = t_ns
        self._drift_rng = np.random.default_rng([self.seed, 0xD7])

    def _advance(self, t_ns: int) -> None:
        c: SimForceTorqueConfig = self.config
        period = self.period_ns
        n = (t_ns - self._drift_ns) // period
        if n > 0:
            std = np.repeat([c.drift_force_n_sqrt_s, c.drift_torque_nm_sqrt_s], 3)
            # the sum of n independent steps is one normal step of sqrt(n) times the std
            self._drift += self._drift_rng.normal(0.0, 1.0, 6) * std * np.sqrt(n * period * 1e-9)
            self._drift_ns += int(n) * period

    def _capture(self, stamp: Stamp) -> WrenchFrame:
        c: SimForceTorqueConfig = self.config
        t = self._sim_ns
        q = self.q_now()
        self.pushes = [p for p in self.pushes if p.t1_ns > t]
        noise = self.rng.normal(0.0, 1.0, 6) * np.repeat([c.noise_force_n, c.noise_torque_nm], 3)
        raw = (self.model.gravity_wrench(q) + self.contact_wrench(q, t) + self.mount_offset
               + self._drift + noise)
        if self._cal_samples is not None:
            self._cal_samples.append(raw)
        w = raw - self._offset
        return WrenchFrame(stamp, w[:3].copy(), w[3:].copy(), self._frame)
