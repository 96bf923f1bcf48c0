"""Benchmark of the real-time TPC loop: 100 Hz, 500 Hz and 1 kHz, with and without RT settings.

One cycle = read the sim arm, GMR(tau) (precomputed tau grid) + delta_lambda, FK/Jacobian (one
pinocchio pass), touchpad read + matrix M (scripted swipes so corrections really happen), DLS
IK, ruckig, safety, command. The sim arm's physics runs on its own thread (as a real robot's
boards would), so its cost is not the loop's: it is printed apart (CPU per physics step).

Printed per run: compute per cycle p50/p99/max (wall, perf_counter), CPU time per cycle p99
(thread_time: the code's own cost, without preemption; the figure to trust on a shared machine),
wake-up jitter p99, missed deadlines, freezes, and the p99 of each stage. Each rate runs with
the default scheduling and with the real-time settings (SCHED_FIFO, affinity to the last CPU,
mlockall; whether each was granted is printed), and against an empty loop on the same clock
with the same settings (only the absolute-deadline sleep: what the OS and the clock give).
Baseline in the same run: the same work on the simulated clock (never sleeps; there the sim
arm's physics stays lazy inside ``read``: no thread on a simulated clock).
A last run per arm count repeats 1 kHz with the real-time settings and each stage's CPU time
(``MultiArmLoop.stage_cpu_time``; ~1 us more per stage, hence a run of its own): on a shared
machine the stage's CPU time, not its wall time, is its cost.
Run time: per arm count one simulated-clock run, per rate two runs of ``--seconds`` plus two
empty loops of at most 2 s, and the profile run; ~75 s for the defaults (3 s, 1 and 2 arms, three
rates), ~30 s with ``--quick``; printed at the end.
Targets (issue 15) at 1 kHz with one arm: p99 compute <= 250 us, missed deadlines <= 0.1 %;
two arms: p99 <= 450 us. ``--arms 2``: one :class:`MultiArmLoop` drives the right arm (root-frame
policy) and the left arm (policy in the right hand's frame, placed every cycle on its measured
pose, as experiment (d)), each with its own touchpads and scripted swipes; ``--arms 1,2`` (the
default) runs both and prints them side by side.

Usage: ``./run bench loop [--seconds 3] [--quick] [--arms 1,2] [--rates 100,500,1000]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock, SimClock
from tpc_hw.control.loop import ArmTask, MultiArmLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.scheduler import RealtimeReport, apply_realtime, restore_scheduling
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.workflow import ScheduledSwipes, SwipeSpec
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset
from tpc_hw.policy.frames import dataset_relative_to
from tpc_hw.robot.demos import reaching_demos
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import DEFAULT_Q0, SimArm, SimArmConfig
from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig

TARGET_P99_US = {1: 250.0, 2: 450.0}
TARGET_MISS_1K = 0.001


def make_policy(model: ArmModel, duration_s: float) -> tpc.Policy:
    """A policy from 4 synthetic reaching demonstrations (joint-space paths through FK)."""
    return tpc.derive(make_dataset(model, duration_s), k_range=range(1, 7))


def make_relative_policy(left: ArmModel, right: ArmModel, duration_s: float) -> tpc.Policy:
    """A left-hand policy in the right hand's frame (002 Sec 3.5), from paired demos."""
    d_left = make_dataset(left, duration_s, seed=1, arm="left")
    d_rel = dataset_relative_to(d_left, make_dataset(right, duration_s))
    return tpc.derive(d_rel, k_range=range(1, 7))


def make_dataset(model: ArmModel, duration_s: float, seed: int = 0, arm: str = "right"
                 ) -> Dataset:
    demos = reaching_demos(model, DEFAULT_Q0, duration_s, n_demos=4, n_samples=200,
                           noise_deg=3.0, end_frac=0.8, seed=seed)
    return Dataset.from_demonstrations(demos, n_points=100, arm=arm)


class Realtime:
    """Real-time settings for the loop thread, around one run (restored after)."""

    def __init__(self, on: bool) -> None:
        self.on = on
        self.report: RealtimeReport | None = None
        self._aff: set[int] = set()

    def __enter__(self) -> Realtime:
        if self.on:
            self._aff = os.sched_getaffinity(0)
            self.report = apply_realtime(priority=80, cpus={max(self._aff)}, lock_memory=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.on:
            restore_scheduling()
            os.sched_setaffinity(0, self._aff)


def run_loop(
    clock: Clock, policies: dict[str, tuple[ArmModel, tpc.Policy]], rate_hz: float, *,
    rt: bool = False, stage_cpu: bool = False,
) -> dict:
    """One execution of every arm in ``policies`` (side -> (model, policy)) in one loop;
    ``stage_cpu``: also time each stage's CPU (profiling pass)."""
    arms, pads, tasks = [], [], []
    for side, (model, policy) in policies.items():
        arm = SimArm(SimArmConfig(side=side, physics_thread=True), clock=clock,
                     name=f"{side}_arm")
        pad = SimTouchpads(
            SimTouchpadsConfig(rate_hz=min(1000.0, rate_hz), sample_thread=True), clock=clock,
            name=f"{side}_pads",
        )
        arm.open()  # before the RT settings: the physics thread keeps the default scheduling
        pad.open()
        d = policy.duration_s
        swipes = [
            SwipeSpec(0, 0.0, -200.0, 0.2 * d, 0.1 * d),
            SwipeSpec(2, 0.0, 200.0, 0.2 * d, 0.1 * d),
            SwipeSpec(1, 150.0, 0.0, 0.6 * d, 0.05 * d),
            SwipeSpec(3, -150.0, 0.0, 0.6 * d, 0.05 * d),
        ]
        rel = "right_arm" if side == "left" and "right" in policies else None
        tasks.append(ArmTask(
            arm, policy, model, IkController(model),
            sources=[ScheduledSwipes(pad, swipes), TouchpadCorrection(pad, model)],
            relative_to=rel,
        ))
        arms.append(arm)
        pads.append(pad)
    loop = MultiArmLoop(tasks, clock=clock, config=LoopConfig(rate_hz=rate_hz, max_age_s=0.05))
    loop.stage_cpu_time = stage_cpu
    if rt:
        # the robot's boards and the pads are their own hardware: give their threads the other
        # CPU and a real-time priority just below the loop's, so they are never starved by it
        cpus = os.sched_getaffinity(0)
        threads = [getattr(d, "_physics", None) for d in arms]
        threads += [getattr(d, "_sampler", None) for d in pads]
        for th in threads:
            if th is None or th.native_id is None:
                continue
            with contextlib.suppress(OSError):
                os.sched_setscheduler(th.native_id, os.SCHED_FIFO, os.sched_param(79))
            with contextlib.suppress(OSError):
                os.sched_setaffinity(th.native_id, (cpus - {max(cpus)}) or cpus)
    with Realtime(rt) as r:
        res = loop.run()
    for dev in (*arms, *pads):
        dev.close()
    out = res.stats.summary()
    out["arms"] = len(arms)
    out["completed"] = res.completed
    out["aborted"] = res.aborted
    out["corrected_steps"] = {n: int(x.corrected.sum()) for n, x in res.arms.items()}
    out["holds"] = sum(len(x.holds) for x in res.arms.values()) // max(len(arms), 1)
    steps = sum(a.physics_steps for a in arms)
    out["physics_steps"] = steps
    out["physics_cpu_us"] = sum(a.physics_cpu_ns for a in arms) / max(steps, 1) * 1e-3
    reports = sum(p.sampler_steps for p in pads)
    out["pads_steps"] = reports
    out["pads_cpu_us"] = sum(p.sampler_cpu_ns for p in pads) / max(reports, 1) * 1e-3
    out["rt"] = str(r.report) if r.report else "default scheduling"
    return out


def empty_loop(rate_hz: float, seconds: float, rt: bool = False) -> dict:
    """Jitter baseline: the same absolute-deadline schedule with no work."""
    clock = MonotonicClock()
    period = round(1e9 / rate_hz)
    n = int(seconds * rate_hz)
    jit = np.zeros(n, dtype=np.int64)
    missed = 0
    with Realtime(rt):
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


def show(name: str, s: dict, base: dict | None = None) -> None:
    print(f"\n== {name}")
    print(f"  {s['rt']}")
    print(
        f"  cycles {s['cycles']}, missed deadlines {s['missed_deadlines']} "
        f"({100 * s['missed_ratio']:.3f} %), freezes {s['freezes']}, completed {s['completed']}, "
        f"corrected steps {s['corrected_steps']}, holds {s['holds']}"
    )
    print(
        f"  compute p50 {s['compute_p50_us']:.0f} us  p99 {s['compute_p99_us']:.0f} us  max "
        f"{s['compute_max_us']:.0f} us   CPU p50 {s['cpu_p50_us']:.0f} us  p99 "
        f"{s['cpu_p99_us']:.0f} us   jitter p99 {s['jitter_p99_us']:.0f} us"
    )
    if base is not None:
        print(
            f"  empty loop, same clock and settings: jitter p99 {base['jitter_p99_us']:.0f} us, "
            f"missed {base['missed_deadlines']} of {base['cycles']}"
        )
    if s["physics_steps"]:
        print(
            f"  sim arm physics threads (not counted above): {s['physics_steps']} steps, "
            f"CPU {s['physics_cpu_us']:.0f} us per step"
        )
    if s["pads_steps"]:
        print(
            f"  sim touchpads sampling threads (not counted above): {s['pads_steps']} reports, "
            f"CPU {s['pads_cpu_us']:.0f} us per report"
        )
    stages = [k[6:-8] for k in s
              if k.startswith("stage_") and k.endswith("_mean_us") and "_cpu_" not in k]
    print("  stage (us)   " + " ".join(f"{st:>8}" for st in stages))
    print("  mean         " + " ".join(f"{s[f'stage_{st}_mean_us']:8.1f}" for st in stages))
    print("  p99          " + " ".join(f"{s[f'stage_{st}_p99_us']:8.1f}" for st in stages))
    if f"stage_{stages[0]}_cpu_p99_us" in s:
        print("  CPU mean     " + " ".join(f"{s[f'stage_{st}_cpu_mean_us']:8.1f}" for st in stages))
        print("  CPU p99      " + " ".join(f"{s[f'stage_{st}_cpu_p99_us']:8.1f}" for st in stages))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="execution length per run (s)")
    ap.add_argument("--quick", action="store_true", help="1 s runs")
    ap.add_argument("--arms", default="1,2", help="arms driven by one loop: 1, 2 or 1,2")
    ap.add_argument("--rates", default="100,500,1000", help="control rates (Hz), comma-separated")
    args = ap.parse_args()
    seconds = 1.0 if args.quick else args.seconds
    rates = [float(r) for r in args.rates.split(",")]
    counts = sorted({int(a) for a in str(args.arms).split(",")})
    if not set(counts) <= {1, 2}:
        ap.error(f"--arms: 1 and/or 2 (the iCub has two arms), got {args.arms}")
    right, left = ArmModel("right"), ArmModel("left")
    p_right = make_policy(right, seconds)
    setups: dict[int, dict[str, tuple[ArmModel, tpc.Policy]]] = {1: {"right": (right, p_right)}}
    if 2 in counts:
        setups[2] = {"right": (right, p_right),
                     "left": (left, make_relative_policy(left, right, seconds))}
    load1, load5, _ = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load1:.2f} (1 min) {load5:.2f} (5 min)")

    t_bench = time.perf_counter()
    sims: dict[int, dict] = {}
    profiles: dict[int, dict] = {}
    results: dict[tuple[int, float, bool], dict] = {}
    for n in counts:
        t = time.perf_counter()
        sim = sims[n] = run_loop(SimClock(), setups[n], 1000.0)
        sim_wall = time.perf_counter() - t
        show(f"sim clock, 1 kHz, {n} arm(s), {seconds:g} s simulated (same work, never sleeps)",
             sim)
        print(f"  real-time factor {seconds / sim_wall:.2f}x (simulated s per wall s)")
        for rate in rates:
            for rt in (False, True):
                base = empty_loop(rate, min(seconds, 2.0), rt)
                s = run_loop(MonotonicClock(), setups[n], rate, rt=rt)
                results[(n, rate, rt)] = s
                label = "real-time settings" if rt else "default scheduling"
                show(f"monotonic clock, {rate:g} Hz, {seconds:g} s, {n} arm(s), {label}", s, base)
        # where the cycle's CPU goes: the same 1 kHz real-time run with each stage's CPU time
        # (thread_time_ns per stage: ~1 us per stage and cycle more, so a run of its own)
        prof = profiles[n] = run_loop(MonotonicClock(), setups[n], 1000.0, rt=True,
                                      stage_cpu=True)
        show(f"profile: monotonic clock, 1 kHz, {seconds:g} s, {n} arm(s), real-time settings, "
             "CPU time per stage", prof)

    print("\n== summary (ratio = measured / target)")
    print("  arms   rate   RT   compute p50/p99/max us   CPU p99 us   jitter p99 us   missed %")
    for (n, rate, rt), s in results.items():
        print(
            f"  {n:4d} {rate:6g}  {'yes' if rt else ' no'}   {s['compute_p50_us']:6.0f} "
            f"{s['compute_p99_us']:6.0f} {s['compute_max_us']:7.0f}   {s['cpu_p99_us']:9.0f}   "
            f"{s['jitter_p99_us']:12.0f}   {100 * s['missed_ratio']:7.3f}"
        )
    for n in counts:
        target = TARGET_P99_US[n]
        for rt in (False, True):
            s = results.get((n, 1000.0, rt))
            if s is None:
                continue
            tag = "RT" if rt else "default"
            print(
                f"  {n} arm(s), 1 kHz {tag}: p99 compute {s['compute_p99_us']:.0f} / {target:.0f}"
                f" us = {s['compute_p99_us'] / target:.2f}; p99 CPU {s['cpu_p99_us']:.0f} / "
                f"{target:.0f} us = {s['cpu_p99_us'] / target:.2f}; missed "
                f"{100 * s['missed_ratio']:.3f} % / {100 * TARGET_MISS_1K:.1f} % = "
                f"{s['missed_ratio'] / TARGET_MISS_1K:.2f}"
            )
        sim = sims[n]
        print(
            f"  {n} arm(s), sim clock CPU p50 {sim['cpu_p50_us']:.0f} us, p99 "
            f"{sim['cpu_p99_us']:.0f} us (the loop's work plus the sim arms' physics, lazy inside "
            "read on this clock)"
        )
        prof = profiles[n]
        stages = [k[6:-11] for k in prof if k.startswith("stage_") and k.endswith("_cpu_p99_us")]
        print(f"  {n} arm(s), 1 kHz RT, CPU p99 per stage (us): " + ", ".join(
            f"{st} {prof[f'stage_{st}_cpu_p99_us']:.0f}" for st in stages))
    print(f"\nbench wall time {time.perf_counter() - t_bench:.0f} s")


if __name__ == "__main__":
    main()
