"""The steady-state cycle keeps nothing: 1000 cycles of a two-arm loop leave memory as it was.

Measured with tracemalloc between cycle 300 and cycle 1300 of one execution (1 kHz on the
simulated clock; the right arm's policy in the root frame with a correction source polled every
cycle, the left arm's in the right hand's frame), so the per-run buffers (timing arrays, the GMR
table of the tau grid, the recorded execution) are allocated before the window and nothing the
cycle creates may outlive it: a list that grows per cycle, a cache keyed by time, a reference
cycle kept while the GC is off would all show up here.
"""

from __future__ import annotations

import tracemalloc

import numpy as np

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import ArmTask, MultiArmLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.sources import CallbackCorrection
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig

from .test_predict_kernel import random_policy

WINDOW = (300, 1300)
MAX_GROWTH_B = 8 * 1024  # tracemalloc's own bookkeeping and one-off caches: ~1 KiB measured


def test_a_thousand_steady_cycles_keep_no_memory() -> None:
    clock = SimClock()
    rng = np.random.default_rng(4)
    in_use: dict[int, int] = {}
    cycles = [0]

    def probe(t_ns: int, q: np.ndarray, pose: np.ndarray) -> None:
        cycles[0] += 1
        if cycles[0] in WINDOW:
            in_use[cycles[0]] = tracemalloc.get_traced_memory()[0]
        return None

    tasks = []
    for side in ("right", "left"):
        model = ArmModel(side)
        arm = SimArm(SimArmConfig(side=side), clock=clock, name=f"{side}_arm")
        arm.open()
        centre = model.fk(np.asarray(SimArmConfig(side=side).q0, dtype=float))
        if side == "left":
            centre[:3] -= tasks[0].model.fk(np.asarray(SimArmConfig().q0, dtype=float))[:3]
        tasks.append(ArmTask(arm, random_policy(rng, 3, centre, 2.0), model, IkController(model),
                             sources=[CallbackCorrection(probe)] if side == "right" else [],
                             relative_to="right_arm" if side == "left" else None))
    loop = MultiArmLoop(tasks, clock=clock, config=LoopConfig(rate_hz=1000.0))
    tracemalloc.start()
    try:
        res = loop.run()
    finally:
        tracemalloc.stop()
    assert res.completed and cycles[0] > WINDOW[1]
    assert np.abs(res["right_arm"].poses[-1] - res["right_arm"].poses[0]).max() > 1e-3  # moved
    growth = in_use[WINDOW[1]] - in_use[WINDOW[0]]
    assert growth < MAX_GROWTH_B, f"{growth} B kept by {WINDOW[1] - WINDOW[0]} cycles"
