"""Benchmark of the demo's simulated motions: one teleoperated demonstration and one corrected
execution on the lab rig, at the lab's rates vs the default rig's (baseline, same run); and the
timeline of one whole ``demo`` run (``--demo``).

Run: ``./run bench lab [--repeat N]``. Prints the CPU time (s, this process) per motion at the
lab's rates (loops, IMUs, touchpads at ``LAB_LOOP_RATE_HZ``, arms at ``LAB_ARM_RATE_HZ``) and at
the default rig's (100 Hz loops, 200 Hz lab arms: the lab before its rates were lowered), and
their ratio. The demo's CPU time is about (demonstrations + executions) x these figures plus
policy derivation.

``./run bench lab --demo [--full] [--out DIR]``: runs the demo (quick unless ``--full``) and
prints its critical path: this process's import of the demo (CPU s), each unit's worker, start
and end (wall s from the demo's start), CPU s and its worker's CPU before it (a worker's first
unit: the interpreter's start and imports), each worker's idle time at the end, and the report's
phases (wall and this process's CPU), with the load average beside. Timing only; nothing here
asserts.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path


def motions(loop_hz: float, arm_hz: float, repeat: int) -> tuple[float, float]:
    """CPU s per demonstration and per corrected execution at these rates."""
    from tpc_hw.policy import tpc
    from tpc_hw.policy.dataset import Dataset, Source
    from tpc_hw.sim_backends.lab import experiments as ex
    from tpc_hw.sim_backends.lab import session
    from tpc_hw.sim_backends.lab.teacher import SimTeacher
    from tpc_hw.sim_backends.lab.world import TASKS

    saved = session.LAB_LOOP_RATE_HZ, session.LAB_ARM_RATE_HZ
    session.LAB_LOOP_RATE_HZ, session.LAB_ARM_RATE_HZ = loop_hz, arm_hz
    try:
        lab = session.Lab.open()
        try:
            ball, teacher = TASKS["ball"], SimTeacher(0)
            t0 = time.process_time()
            demos = [lab.demonstrate(teacher, ball, i) for i in range(4)]
            t_demo = (time.process_time() - t0) / 4
            data = Dataset.from_demonstrations(demos, source=Source("t0", "teleoperation", "b"))
            policy = tpc.derive(data, ex.K_RANGE, seed=0)
            t0 = time.process_time()
            for _ in range(repeat):
                lab.execute(policy, ball, data, teacher=teacher, mode="refine")
            t_exec = (time.process_time() - t0) / repeat
        finally:
            lab.close()
    finally:
        session.LAB_LOOP_RATE_HZ, session.LAB_ARM_RATE_HZ = saved
    return t_demo, t_exec


def demo_timeline(quick: bool, out: Path) -> None:
    """Run the demo once and print its timeline (see the module docstring)."""
    load0 = os.getloadavg()
    cpu0, t0 = time.process_time(), time.perf_counter()
    from tpc_hw.sim_backends.lab import demo

    imp_cpu, imp_wall = time.process_time() - cpu0, time.perf_counter() - t0
    recs = demo.run(out, quick=quick, stream=open(os.devnull, "w"))  # noqa: SIM115
    load1 = os.getloadavg()
    tl = recs["timeline"]
    print(f"demo --{'quick' if quick else 'full'}: load average {load0[0]:.2f} before, "
          f"{load1[0]:.2f} after (1 min)")
    print(f"import of the demo in this process: {imp_cpu:.2f} s CPU, {imp_wall:.2f} s wall")
    pids = sorted({t.pid for _, t in tl["units"]}, key=lambda p: min(
        t.start for _, t in tl["units"] if t.pid == p))
    t_ref = tl["t0_wall"]
    jobs = [(u.label, t) for u, t in tl["units"]]
    jobs += [(f"figure {name} ({kind})", t) for (name, kind), t in tl.get("figures", {}).items()]
    pids = sorted({t.pid for _, t in jobs}, key=lambda p: min(t.start for _, t in jobs
                                                              if t.pid == p))
    who = {p: ("this process" if p == os.getpid() else f"worker {k}") for k, p in enumerate(pids)}
    print(f"{'unit / figure':<44}{'process':>14}{'start':>8}{'end':>8}{'CPU':>8}{'CPU before':>12}")
    for label, t in sorted(jobs, key=lambda j: j[1].start):
        print(f"{label:<44}{who[t.pid]:>14}{t.start - t_ref:>8.1f}{t.end - t_ref:>8.1f}"
              f"{t.cpu_s:>8.2f}{t.cpu_before_s:>12.2f}")
    last = max(t.end for _, t in jobs) - t_ref
    for p in pids:
        mine = [t for _, t in jobs if t.pid == p]
        busy = sum(t.end - t.start for t in mine)
        idle = last - (max(t.end for t in mine) - t_ref)
        print(f"{who[p]}: {len(mine)} jobs, {sum(t.cpu_s for t in mine):.1f} s CPU in them, "
              f"busy {busy:.1f} s wall, idle at the end {idle:.1f} s")
    print(f"units CPU in all: {sum(t.cpu_s for _, t in tl['units']):.1f} s; figures "
          f"{sum(t.cpu_s for _, t in jobs) - sum(t.cpu_s for _, t in tl['units']):.1f} s")
    prev_w, prev_c = 0.0, tl["cpu0"]
    print(f"{'phase (this process)':<32}{'ends at (s)':>12}{'wall s':>8}{'CPU s':>8}")
    for name, w, c in tl["phases"]:
        print(f"{name:<32}{w:>12.1f}{w - prev_w:>8.1f}{c - prev_c:>8.2f}")
        prev_w, prev_c = w, c
    print(f"demo wall {recs['times']['wall_s']} s; with this process's import "
          f"{recs['times']['wall_s'] + imp_wall:.1f} s (interpreter start not included)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3, help="corrected executions per setting")
    ap.add_argument("--demo", action="store_true", help="time one demo run instead")
    ap.add_argument("--full", action="store_true", help="with --demo: the full variant")
    ap.add_argument("--out", default=None, help="with --demo: report folder (default: a temp)")
    args = ap.parse_args()
    if args.demo:
        with tempfile.TemporaryDirectory() as tmp:
            demo_timeline(not args.full, Path(args.out or tmp))
        return
    from tpc_hw.sim_backends.lab import session

    lab = motions(session.LAB_LOOP_RATE_HZ, session.LAB_ARM_RATE_HZ, args.repeat)
    base = motions(100.0, 200.0, args.repeat)
    print(f"{'motion':<24}{'lab rates (s CPU)':>20}{'100 Hz baseline':>18}{'ratio':>8}")
    rows = (("demonstration", lab[0], base[0]), ("corrected execution", lab[1], base[1]))
    for name, a, b in rows:
        print(f"{name:<24}{a:>20.2f}{b:>18.2f}{a / b:>8.2f}")
    print(f"(lab: loops {session.LAB_LOOP_RATE_HZ:g} Hz, arms {session.LAB_ARM_RATE_HZ:g} Hz)")


if __name__ == "__main__":
    main()
