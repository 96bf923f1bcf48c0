"""Benchmark of the real-time TPC loop: the whole cycle at 1 kHz and 100 Hz, monotonic clock.

One cycle = read the sim arm, GMR(tau) + delta_lambda, FK/Jacobian, touchpad read + matrix M (with
scripted swipes so corrections really happen), DLS IK, ruckig, safety, command. Printed per run:
compute per cycle p50/p99/max, wake-up jitter p99, missed deadlines, the mean and p99 of each stage.

Baselines measured in the same run: an empty loop on the same clock (only the absolute-deadline
sleep, i.e. what the OS and the clock give) for the jitter, and the same execution on the simulated
clock (wall time vs simulated time). Targets on the 2-core machine: p99 compute <= 250 us and
missed deadlines <= 0.1 % at 1 kHz, none at 100 Hz.

Usage: ``./run bench loop [--seconds 10] [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock, SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.workflow import ScheduledSwipes, SwipeSpec
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import DEFAULT_Q0, SimArm, SimArmConfig
from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig

TARGET_P99_US = 250.0
TARGET_MISS_1K = 0.001


def make_policy(model: ArmModel, duration_s: float) -> tpc.Policy:
    """A policy from 4 synthetic reaching demonstrations (joint-space paths through FK)."""
    rng = np.random.default_rng(0)
    q0 = np.array(DEFAULT_Q0)
    demos = []
    for _ in range(4):
        q1 = q0 + np.radians([-25, 5, 10, 30, 10, 5, 5]) + np.radians(rng.normal(0, 3, 7))
        taus = np.linspace(0.0, duration_s, 200)
        s = np.clip(taus / (0.8 * duration_s), 0, 1)
        s = s**3 * (10 - 15 * s + 6 * s * s)
        rows = [
            np.concatenate([[t], model.fk(q0 + (q1 - q0) * si)])
            for t, si in zip(taus, s, strict=True)
        ]
        demos.append(np.array(rows))
    ds = Dataset.from_demonstrations(demos, n_points=100)
    return tpc.derive(ds, k_range=range(1, 7))


def run_loop(
    clock: Clock, policy: tpc.Policy, model: ArmModel, rate_hz: float, precompute: bool = False
) -> dict:
    arm = SimArm(SimArmConfig(), clock=clock, name="right_arm")
    pads = SimTouchpads(
        SimTouchpadsConfig(rate_hz=min(1000.0, rate_hz)), clock=clock, name="touchpads"
    )
    arm.open()
    pads.open()
    swipes = [
        SwipeSpec(0, 0.0, -200.0, 0.2 * policy.duration_s, 0.1 * policy.duration_s),
        SwipeSpec(2, 0.0, 200.0, 0.2 * policy.duration_s, 0.1 * policy.duration_s),
        SwipeSpec(1, 150.0, 0.0, 0.6 * policy.duration_s, 0.05 * policy.duration_s),
        SwipeSpec(3, -150.0, 0.0, 0.6 * policy.duration_s, 0.05 * policy.duration_s),
    ]
    loop = TpcLoop(
        arm,
        policy,
        model=model,
        ik=IkController(model),
        sources=[ScheduledSwipes(pads, swipes), TouchpadCorrection(pads, model)],
        clock=clock,
        config=LoopConfig(rate_hz=rate_hz, max_age_s=0.05, precompute_gmr=precompute),
    )
    res = loop.run()
    arm.close()
    pads.close()
    out = res.stats.summary()
    out["completed"] = res.completed
    out["aborted"] = res.aborted
    out["corrected_steps"] = int(res.corrected.sum())
    out["holds"] = len(res.holds)
    return out


def empty_loop(rate_hz: float, seconds: float) -> dict:
    """Jitter baseline: the same absolute-deadline schedule with no work."""
    clock = MonotonicClock()
    period = round(1e9 / rate_hz)
    n = int(seconds * rate_hz)
    jit = np.zeros(n, dtype=np.int64)
    missed = 0
    t0 = clock.now_ns()
    k = 0
    for i in range(n):
        tick = t0 + k * period
        clock.sleep_until(tick)
        jit[i] = clock.now_ns() - tick
        k += 1
        now = clock.now_ns()
        if now > t0 + k * period:
            missed += 1
            k = -(-(now - t0) // period)
    return {
        "jitter_p99_us": float(np.percentile(jit, 99)) * 1e-3,
        "missed_deadlines": missed,
        "cycles": n,
    }


def show(name: str, s: dict) -> None:
    print(f"\n== {name}")
    print(
        f"  cycles {s['cycles']}, missed deadlines {s['missed_deadlines']} "
        f"({100 * s['missed_ratio']:.3f} %), completed {s['completed']}, "
        f"corrected steps {s['corrected_steps']}, holds {s['holds']}"
    )
    print(
        f"  compute p50 {s['compute_p50_us']:.0f} us  p99 {s['compute_p99_us']:.0f} us  max "
        f"{s['compute_max_us']:.0f} us   jitter p99 {s['jitter_p99_us']:.0f} us   "
        f"wall {s['wall_s']:.2f} s"
    )
    print(
        f"  CPU time per cycle (thread_time, no preemption) p50 {s['cpu_p50_us']:.0f} us  "
        f"p99 {s['cpu_p99_us']:.0f} us"
    )
    stages = [k[6:-8] for k in s if k.startswith("stage_") and k.endswith("_mean_us")]
    print("  stage (us)   " + " ".join(f"{st:>8}" for st in stages))
    print("  mean         " + " ".join(f"{s[f'stage_{st}_mean_us']:8.1f}" for st in stages))
    print("  p99          " + " ".join(f"{s[f'stage_{st}_p99_us']:8.1f}" for st in stages))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="execution length per run (s)")
    ap.add_argument("--quick", action="store_true", help="2 s runs")
    args = ap.parse_args()
    seconds = 2.0 if args.quick else args.seconds
    model = ArmModel("right")
    policy = make_policy(model, seconds)
    load1, load5, _ = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load1:.2f} (1 min) {load5:.2f} (5 min)")

    short = make_policy(model, 3.0)
    t = time.perf_counter()
    run_loop(SimClock(), short, model, 100.0)
    print(f"sim clock, 100 Hz, 3 s execution: {time.perf_counter() - t:.2f} s wall")

    base_1k = empty_loop(1000.0, min(seconds, 3.0))
    print(
        f"baseline empty loop 1 kHz: jitter p99 {base_1k['jitter_p99_us']:.0f} us, "
        f"missed {base_1k['missed_deadlines']} of {base_1k['cycles']}"
    )

    t = time.perf_counter()
    sim = run_loop(SimClock(), policy, model, 1000.0)
    sim_wall = time.perf_counter() - t
    show(f"sim clock, 1 kHz, {seconds:g} s simulated", sim)
    print(f"  real-time factor {seconds / sim_wall:.2f}x (simulated s per wall s)")

    mono = run_loop(MonotonicClock(), policy, model, 1000.0)
    show(f"monotonic clock, 1 kHz, {seconds:g} s", mono)
    mono100 = run_loop(MonotonicClock(), policy, model, 100.0)
    show(f"monotonic clock, 100 Hz, {seconds:g} s", mono100)
    pre = run_loop(MonotonicClock(), policy, model, 1000.0, precompute=True)
    show(f"monotonic clock, 1 kHz, {seconds:g} s, GMR precomputed over the tau grid", pre)
    spin = run_loop(MonotonicClock(spin_ns=10**9), policy, model, 1000.0)
    show(f"monotonic clock, 1 kHz, {seconds:g} s, busy-wait (never sleeps: caches stay warm)", spin)

    print("\n== summary vs targets (ratio = measured / target)")
    print(
        f"  1 kHz p99 compute {mono['compute_p99_us']:.0f} us / {TARGET_P99_US:.0f} us = "
        f"{mono['compute_p99_us'] / TARGET_P99_US:.2f}"
    )
    print(
        f"  1 kHz missed {100 * mono['missed_ratio']:.3f} % / {100 * TARGET_MISS_1K:.1f} % = "
        f"{mono['missed_ratio'] / TARGET_MISS_1K:.2f}"
    )
    print(f"  100 Hz missed {mono100['missed_deadlines']} (target 0)")
    print(
        f"  1 kHz p99 CPU time {mono['cpu_p99_us']:.0f} us / {TARGET_P99_US:.0f} us = "
        f"{mono['cpu_p99_us'] / TARGET_P99_US:.2f} (the code's cost without preemption)"
    )
    print(
        f"  1 kHz p99 compute with GMR precomputed {pre['compute_p99_us']:.0f} us / "
        f"{TARGET_P99_US:.0f} us = {pre['compute_p99_us'] / TARGET_P99_US:.2f}; "
        f"missed {100 * pre['missed_ratio']:.3f} %"
    )
    print(
        f"  1 kHz busy-wait: p99 compute {spin['compute_p99_us']:.0f} us / {TARGET_P99_US:.0f} us "
        f"= {spin['compute_p99_us'] / TARGET_P99_US:.2f}; missed {100 * spin['missed_ratio']:.3f} %"
    )
    print(
        f"  sim clock (same work, no sleeping) CPU p50 {sim['cpu_p50_us']:.0f} us vs monotonic "
        f"{mono['cpu_p50_us']:.0f} us = {mono['cpu_p50_us'] / max(sim['cpu_p50_us'], 1e-3):.2f}x"
    )
    print(
        f"  1 kHz jitter p99 {mono['jitter_p99_us']:.0f} us vs empty-loop baseline "
        f"{base_1k['jitter_p99_us']:.0f} us = "
        f"{mono['jitter_p99_us'] / max(base_1k['jitter_p99_us'], 1e-3):.2f}x"
    )
    print(
        f"  1 kHz p50 compute {mono['compute_p50_us']:.0f} us = "
        f"{mono['compute_p50_us'] / 1000.0:.2f} of the period"
    )


if __name__ == "__main__":
    main()
