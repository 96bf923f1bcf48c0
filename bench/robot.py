"""Benchmark of the robot stack per control cycle: FK, Jacobian, IK step, simulated arm.

Run: ``./run bench robot`` (or ``.venv/bin/python bench/robot.py [--n N]``). Prints the median
and 95th percentile time per call in microseconds, and ratios against baselines measured in the
same run on the same machine:

* hand pose and hand Jacobian on the reduced 7-joint model vs the same on the full 32-joint iCub
  model (hand pose after updating every frame, Jacobian columns of the arm selected): what you
  get without ``buildReducedModel``;
* the IK step with LAPACK ``dgesvd`` vs the same step with ``numpy.linalg.svd`` (numpy
  reference code);
* the IK step and the safety limits with the compiled numba kernels (``tpc_hw.robot.kernels``,
  ``tpc_hw.control.safety_kernel``) vs their numpy/Python reference code: the measured gain
  that justifies the numba dependency;
* one 1 kHz cycle (arm read + FK/Jacobian + IK step + velocity command) vs the 100 us budget
  of the robot parts and vs the 1000 us period.

Timing only; nothing here asserts.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from tpc_hw.clock import SimClock
from tpc_hw.control.safety import SafetyConfig, SafetySupervisor
from tpc_hw.robot import ik as ik_module
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import DEFAULT_ROBOT, ArmModel, pose_from_placement, urdf_path
from tpc_hw.sim_backends.arm import SimArm

BUDGET_US = 100.0
PERIOD_US = 1000.0


def measure(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """(median, p95) in microseconds of ``n`` calls after a warm-up."""
    for _ in range(min(200, n)):
        fn()
    t = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    t *= 1e-3
    return float(np.median(t)), float(np.percentile(t, 95))


def row(name: str, fig: tuple[float, float], note: str = "") -> None:
    print(f"  {name:<44s} median {fig[0]:8.2f} us   p95 {fig[1]:8.2f} us   {note}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="calls per figure")
    n = ap.parse_args().n

    arm = ArmModel("right")
    ik = IkController(arm)
    rng = np.random.default_rng(0)
    q = np.deg2rad([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])
    target = arm.fk(q + rng.normal(0.0, 0.1, 7))
    print(f"robot bench: {DEFAULT_ROBOT}, right arm, {n} calls per figure")

    full = pin.buildModelFromUrdf(urdf_path())
    full_data = full.createData()
    q_full = pin.neutral(full)

    hand = full.getFrameId(arm.ee_frame)
    cols = [full.idx_vs[full.getJointId(j)] for j in arm.joint_names]
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def fk_full_pose() -> np.ndarray:
        pin.framesForwardKinematics(full, full_data, q_full)
        M = full_data.oMf[hand]
        return pose_from_placement(M.translation, M.rotation)

    def jac_full() -> np.ndarray:
        return pin.computeFrameJacobian(full, full_data, q_full, hand, lwa)[:, cols]

    fk_full = measure(fk_full_pose, n)
    jac_full_fig = measure(jac_full, n)
    fk = measure(lambda: arm.fk(q), n)
    jac = measure(lambda: arm.jacobian(q), n)
    fkj = measure(lambda: arm.fk_jacobian(q), n)

    # baseline: the same IK step with numpy's SVD driver instead of LAPACK dgesvd
    def numpy_svd(a: np.ndarray, compute_uv: int = 1, full_matrices: int = 0) -> tuple:
        u, s, vt = np.linalg.svd(a, full_matrices=bool(full_matrices))
        return u, s, vt, 0

    lapack_svd = ik_module._gesvd
    # interleave the variants in blocks so that load changes hit all alike
    a, b, c = [], [], []
    ik.use_kernel = False
    for _ in range(10):
        ik_module._gesvd = numpy_svd
        try:
            a.append(measure(lambda: ik.velocity(q, target, 0.001), max(1, n // 10)))
        finally:
            ik_module._gesvd = lapack_svd
        b.append(measure(lambda: ik.velocity(q, target, 0.001), max(1, n // 10)))
        ik.use_kernel = True
        c.append(measure(lambda: ik.velocity(q, target, 0.001), max(1, n // 10)))
        ik.use_kernel = False
    ik.use_kernel = True
    step_np = (float(np.median([x[0] for x in a])), float(np.median([x[1] for x in a])))
    step = (float(np.median([x[0] for x in b])), float(np.median([x[1] for x in b])))
    step_k = (float(np.median([x[0] for x in c])), float(np.median([x[1] for x in c])))

    sup = SafetySupervisor(arm.limits, 0.001, SafetyConfig())
    _, _, J = arm.fk_jacobian(q)
    dq_want = np.full(7, 0.2)
    dq_prev = np.full(7, 0.19)
    acc_prev = np.zeros(7)
    sa, sb = [], []
    for _ in range(10):
        sup.use_kernel = False
        sa.append(measure(lambda: sup.limit(q, dq_want, dq_prev, acc_prev, jacobian_v=J[:3]),
                          max(1, n // 10)))
        sup.use_kernel = True
        sb.append(measure(lambda: sup.limit(q, dq_want, dq_prev, acc_prev, jacobian_v=J[:3]),
                          max(1, n // 10)))
    lim_ref = (float(np.median([x[0] for x in sa])), float(np.median([x[1] for x in sa])))
    lim_k = (float(np.median([x[0] for x in sb])), float(np.median([x[1] for x in sb])))

    clock = SimClock()
    dev = SimArm(None, clock=clock, seed=0)
    dev.open()
    dev.activate()
    zero = np.zeros(7)

    def sim_cycle() -> None:
        clock.advance(1_000_000)
        dev.read()
        dev.send_velocity(zero)

    sim = measure(sim_cycle, n)

    def full_cycle() -> None:
        clock.advance(1_000_000)
        s = dev.read()
        dq = ik.velocity(s.q, target, 0.001)
        dev.send_velocity(dq)

    cycle = measure(full_cycle, n)
    dev.close()

    print("kinematics")
    row("hand pose, full 32-joint model, all frames", fk_full, "(baseline)")
    row("hand pose fk(), reduced 7-joint model", fk, f"x{fk_full[0] / fk[0]:.2f} faster")
    row("hand jacobian, full model, arm columns", jac_full_fig, "(baseline)")
    row("hand jacobian(), reduced model (6x7)", jac, f"x{jac_full_fig[0] / jac[0]:.2f} faster")
    row("fk + jacobian, one pass", fkj)
    print("ik")
    row("velocity() with numpy.linalg.svd", step_np, "(baseline)")
    row("velocity() with LAPACK dgesvd", step, f"x{step_np[0] / step[0]:.2f} faster")
    row("velocity() with the numba kernel", step_k,
        f"x{step[0] / step_k[0]:.2f} faster than dgesvd numpy, -{step[0] - step_k[0]:.0f} us")
    print("safety")
    row("limit(), Python reference", lim_ref, "(baseline)")
    row("limit(), numba kernel", lim_k,
        f"x{lim_ref[0] / lim_k[0]:.2f} faster, -{lim_ref[0] - lim_k[0]:.0f} us")
    print("sim arm")
    row("advance 1 ms + read + send_velocity", sim)
    print("1 kHz cycle: read + IK step (fk, jacobian inside) + command")
    row("cycle", cycle, f"{cycle[0] / BUDGET_US:.2f} of the {BUDGET_US:.0f} us budget, "
        f"{cycle[0] / PERIOD_US:.3f} of the period")


if __name__ == "__main__":
    main()
