"""The sped-up simulated arm produces exactly the bits of the plain formulas.

:class:`~tpc_hw.sim_backends.arm.SimArm` caches the step's decay factors per substep length,
runs its substeps in a compiled kernel (:mod:`tpc_hw.sim_backends.arm_kernel`) and rounds the
encoder with ``ndarray.round``; the lab demo's findings are sensitive to the
last bit, so the measured and true joint streams of a scripted run (velocity commands that
drive joints into their limits, a position stream, a watchdog trip, a long jump of the clock)
must equal, with ``np.array_equal``, those of the plain formulas kept here as a reference.
"""

from __future__ import annotations

import math

import numpy as np

from tpc_hw.clock import SimClock
from tpc_hw.samples import JointState, Stamp
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig


class _RefArm(SimArm):
    """The physics step and the measurement written out plainly (no cached factors)."""

    def _integrate(self, dt: float, n: int = 1) -> None:
        for _ in range(n):
            ref = self._position_ref_velocity() if self._q_ref is not None else self._dq_ref
            decay = math.exp(-dt / self._tau)
            diff = self._dq - ref
            q = self._q + ref * dt + diff * (self._tau * (1.0 - decay))
            lim = self._limits
            hit = (q < lim.q_min) | (q > lim.q_max)
            self._q = np.clip(q, lim.q_min, lim.q_max) if hit.any() else q
            self._dq = np.where(hit, 0.0, ref + diff * decay)

    def _capture(self, stamp: Stamp) -> JointState:
        n, step = self._next_noise(), self.config.encoder_resolution_rad
        noisy = self._q + self.config.noise_rad * n[:7]
        measured = np.round(noisy * (1.0 / step)) * step if step > 0 else noisy
        return JointState(stamp, measured, self._dq + self.config.noise_dq_rad_s * n[7:],
                          self._names)


def _arm_stream(cls: type[SimArm], seed: int, cfg: SimArmConfig, n: int) -> dict[str, np.ndarray]:
    clock = SimClock()
    arm = cls(cfg, clock=clock, seed=seed)
    arm.open()
    arm.activate()
    lim = arm.limits
    out: dict[str, list] = {"q": [], "dq": [], "true_q": [], "seq": [], "trips": []}
    for i in range(n):
        if i % 7 == 0 and i < n - 400:  # the last 400 steps without commands: watchdog
            arm.send_velocity(0.8 * lim.dq_max * np.sign(np.sin(0.004 * i + np.arange(7))))
        if n // 3 <= i < n // 3 + 200 and i % 5 == 0:
            target = np.clip(np.asarray(arm.true_q) + 0.3, lim.q_min, lim.q_max)
            arm.send_position(target)
        step = 0.7 if i == n // 2 else cfg.max_substep_s * (1 + (i % 5 == 0) + 0.37 * (i % 3))
        clock.advance_s(step)
        js = arm.read()
        out["q"].append(js.q)
        out["dq"].append(js.dq)
        out["true_q"].append(arm.true_q)
        out["seq"].append(js.stamp.seq)
        out["trips"].append(arm.watchdog_trips)
    arm.close()
    return {k: np.asarray(v) for k, v in out.items()}


def test_sim_arm_streams_are_bit_identical_to_the_reference() -> None:
    for seed, cfg in ((0, SimArmConfig()),
                      (4, SimArmConfig(side="left", rate_hz=500.0, tau_s=0.05,
                                       encoder_resolution_rad=0.0, max_substep_s=0.0005))):
        fast = _arm_stream(SimArm, seed, cfg, 3000)
        ref = _arm_stream(_RefArm, seed, cfg, 3000)
        for key in ref:
            assert np.array_equal(fast[key], ref[key]), (seed, key)
        lim = SimArm(cfg).limits
        true_q = fast["true_q"]
        # the script reaches the limits and trips the watchdog: the paths this test guards
        assert np.any(np.isclose(true_q, lim.q_max) | np.isclose(true_q, lim.q_min))
        assert fast["trips"][-1] >= 1
