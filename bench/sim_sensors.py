"""Benchmark of the simulated sensors and the teleoperation chain, per sample.

Run: ``.venv/bin/python bench/sim_sensors.py [--n N]``. Prints the median and 95th percentile
time per call in microseconds and ratios against baselines measured in the same run:

* one sample of each sim device (clock advanced by one period, then ``read()``) vs the device's
  own sample period (the real-time factor: how much faster than real time it simulates);
* the IMU's segment orientations through the numpy fast path
  (``HumanArm.world_matrices``) vs scipy ``Rotation`` objects (``world_orientations``);
* the teleoperation step (IMU frame -> human angles -> iCub joint targets) vs a 1 kHz period,
  and with the heading drift observer vs without;
* the compiled kernels (the IMU's sample, the teleoperation step) vs the numpy code they
  replace (the same bits, ``tpc_hw.teleop.arm_kernel``).

Timing only; nothing here asserts.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from tpc_hw.clock import SimClock
from tpc_hw.sim_backends.imu import SimImu
from tpc_hw.sim_backends.skin import SimSkin
from tpc_hw.sim_backends.touchpads import SimTouchpads
from tpc_hw.teleop import human_arm
from tpc_hw.teleop.drift import HeadingDriftObserver
from tpc_hw.teleop.human_arm import HumanArm, NPoseCalibration
from tpc_hw.teleop.retarget import Retargeting


def measure(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """(median, p95) in microseconds of ``n`` calls after a warm-up."""
    for _ in range(min(50, n)):
        fn()
    t = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        t[i] = (time.perf_counter_ns() - t0) * 1e-3
    return float(np.median(t)), float(np.percentile(t, 95))


def row(name: str, med: float, p95: float, note: str = "") -> None:
    print(f"{name:<44} {med:>9.1f} {p95:>9.1f}  {note}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    n = ap.parse_args().n
    print(f"{'per call':<44} {'median us':>9} {'p95 us':>9}")

    for cls, script in (
        (SimTouchpads, lambda d: d.swipe(0, 100.0, 50.0, 1e6)),
        (SimSkin, lambda d: d.press((-0.04, 0.0, 0.04), 3.0, 0.01, 1e6, (0.001, 0.0, 0.0))),
        (SimImu, lambda d: d.set_trajectory(lambda t: np.full(7, 0.3 * np.sin(t)))),
    ):
        clock = SimClock()
        dev = cls(clock=clock, seed=0)
        dev.open()
        script(dev)
        period_ns = dev.period_ns

        def sample(dev=dev, clock=clock, period_ns=period_ns) -> object:
            clock.advance(period_ns)
            return dev.read()

        med, p95 = measure(sample, n)
        row(f"{cls.__name__} sample ({dev.config.rate_hz:g} Hz)", med, p95,
            f"real-time factor x{period_ns * 1e-3 / med:.0f}")
        if cls is SimImu:
            dev.use_kernel = False
            med_np, p95_np = measure(sample, n)
            dev.use_kernel = True
            row("  same, numpy path (baseline)", med_np, p95_np,
                f"the kernel x{med_np / med:.1f} faster")

    arm = HumanArm("right")
    a = np.deg2rad([40, 20, 10, 60, 30, 10, 5])
    fast = measure(lambda: arm.world_matrices(a, 0.3), n)
    slow = measure(lambda: arm.world_orientations(a, 0.3), n)
    row("segment orientations, numpy matrices", *fast, f"x{slow[0] / fast[0]:.1f} faster")
    row("segment orientations, scipy Rotation (baseline)", *slow)

    clock = SimClock()
    imu = SimImu(clock=clock, seed=0)
    imu.open()
    cal = NPoseCalibration.from_npose(imu.read().quat)
    imu.set_angles(a)
    clock.advance_s(0.05)
    frame = imu.read()
    rt = Retargeting("right")
    med, p95 = measure(lambda: rt(cal.angles(frame.quat)), n)
    row("teleop step: quats -> angles -> iCub q", med, p95,
        f"{med / 1000.0 * 100:.1f} % of a 1 kHz period")
    saved, human_arm._ARM_KERNEL = human_arm._ARM_KERNEL, None  # the numpy paths
    try:
        med_np, p95_np = measure(lambda: rt(cal.angles(frame.quat)), n)
    finally:
        human_arm._ARM_KERNEL = saved
    row("  same, numpy paths (baseline)", med_np, p95_np,
        f"the kernels x{med_np / med:.1f} faster")
    obs = HeadingDriftObserver(cal)
    med_o, p95_o = measure(lambda: rt(obs.angles(frame.quat)), n)
    row("  same with the heading drift observer", med_o, p95_o,
        f"x{med_o / med:.1f} the plain step")


if __name__ == "__main__":
    main()
