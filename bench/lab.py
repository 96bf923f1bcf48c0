"""Benchmark of the demo's simulated motions: one teleoperated demonstration and one corrected
execution on the lab rig, at the lab's rates vs the default rig's (baseline, same run).

Run: ``./run bench lab [--repeat N]``. Prints the CPU time (s, this process) per motion at the
lab's rates (loops, IMUs, touchpads at ``LAB_LOOP_RATE_HZ``, arms at ``LAB_ARM_RATE_HZ``) and at
the default rig's (100 Hz loops, 200 Hz lab arms: the lab before its rates were lowered), and
their ratio. The demo's CPU time is about (demonstrations + executions) x these figures plus
policy derivation. Timing only; nothing here asserts.
"""

from __future__ import annotations

import argparse
import time

from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset, Source
from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab import session
from tpc_hw.sim_backends.lab.teacher import SimTeacher
from tpc_hw.sim_backends.lab.world import TASKS


def motions(loop_hz: float, arm_hz: float, repeat: int) -> tuple[float, float]:
    """CPU s per demonstration and per corrected execution at these rates."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3, help="corrected executions per setting")
    args = ap.parse_args()
    lab = motions(session.LAB_LOOP_RATE_HZ, session.LAB_ARM_RATE_HZ, args.repeat)
    base = motions(100.0, 200.0, args.repeat)
    print(f"{'motion':<24}{'lab rates (s CPU)':>20}{'100 Hz baseline':>18}{'ratio':>8}")
    rows = (("demonstration", lab[0], base[0]), ("corrected execution", lab[1], base[1]))
    for name, a, b in rows:
        print(f"{name:<24}{a:>20.2f}{b:>18.2f}{a / b:>8.2f}")
    print(f"(lab: loops {session.LAB_LOOP_RATE_HZ:g} Hz, arms {session.LAB_ARM_RATE_HZ:g} Hz)")


if __name__ == "__main__":
    main()
