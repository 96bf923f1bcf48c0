"""Compile the loop's numba kernels once, ahead of time (``python -m tpc_hw.control.warmup``),
and those of the policy's EM and of the simulated arm, which the demo runs.

numba caches compiled code beside the sources (``cache=True``) and recompiles when a source file
is newer than its cache, so the first process of a fresh checkout pays the compilation (about
10 s here, more on a busy machine) when it builds an IK controller, a safety supervisor or the
touchpad mapping. ``./run test`` calls this before the suite, so that no test's subprocess
(a daemon or a CLI run with its own timeout) pays it instead. Later processes load the cache.
"""

from __future__ import annotations

import time


def warm() -> float:
    """Compile or load every kernel of the real-time loop; the seconds it took."""
    t0 = time.monotonic()
    from tpc_hw.control.cycle_kernel import warm as warm_cycle
    from tpc_hw.control.mapping import warm_kernel
    from tpc_hw.control.predict_kernel import warm as warm_predict
    from tpc_hw.control.safety import SafetySupervisor
    from tpc_hw.policy.em_kernel import warm as warm_em
    from tpc_hw.robot.ik import IkController
    from tpc_hw.robot.kinematics import ArmModel
    from tpc_hw.sim_backends.arm_kernel import warm as warm_sim_arm
    from tpc_hw.sim_backends.imu_kernel import warm as warm_imu
    from tpc_hw.teleop.arm_kernel import warm as warm_teleop

    model = ArmModel("right")
    IkController(model)  # warms the IK and pose-error kernels
    SafetySupervisor(model.limits, 0.01)  # warms the limit kernel
    warm_kernel()  # the touch mapping M's kernel
    warm_predict()  # the predict stage's kernels
    warm_cycle()  # the fused per-arm calls (kinematics + prediction, IK step + clip)
    warm_em()  # EM's kernels (policy derivation)
    warm_sim_arm()  # the simulated arm's physics and measurement
    warm_teleop()  # IMU -> human angles -> iCub joints
    warm_imu()  # the simulated IMU's sample
    return time.monotonic() - t0


if __name__ == "__main__":
    print(f"tpc-hw: loop kernels ready in {warm():.1f} s")
