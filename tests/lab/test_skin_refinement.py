"""(e) refinement by skin: every seed on a lab of its own, and the touchpads' teaching rules.

One run of (e) on two seeds and one on the second seed alone (about 15 s of simulation):
a seed's result must not depend on what the seeds before it did (before, one lab ran all
seeds, so seed 1's demonstrations continued seed 0's device noise and its result moved with
the last bits of seed 0's EM), and an execution the teacher is not content with is not taught
with, nor a refined policy kept that no longer ends on the grasp.
"""

from __future__ import annotations

import dataclasses

import pytest

from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.sim_backends.lab.skin_refinement import skin_refinement

pytestmark = pytest.mark.slow

ROWS = ("4d", "4d + skin refinement", "touches")


def _run(seeds: tuple[int, ...]) -> ex.Record:
    lab = Lab.open()
    try:
        return skin_refinement(lab, dataclasses.replace(ex.FULL, seeds=seeds), lambda m: None)
    finally:
        lab.close()


@pytest.fixture(scope="module")
def runs() -> tuple[ex.Record, ex.Record]:
    return _run((0, 1)), _run((1,))


def test_a_seeds_skin_refinement_does_not_depend_on_the_seeds_before_it(
        runs: tuple[ex.Record, ex.Record]) -> None:
    both, alone = runs
    for row in ROWS:
        assert both.rows[row][1] == alone.rows[row][0], row
    n = ex.FULL.refine_executions
    assert both.rows["end error cm"][n:] == alone.rows["end error cm"]


def test_every_corrected_execution_is_accounted_for_by_the_teaching_rules(
        runs: tuple[ex.Record, ex.Record]) -> None:
    both, _ = runs
    lg = both.log
    assert lg.refined + lg.uncorrected + lg.discarded + lg.rejected == 2 * ex.FULL.refine_executions
    assert lg.refined >= 1  # the skin does teach
    # each kept refinement passed the validation: the final mean grasps whenever the 4d's did,
    # so the skin never takes a seed's policy far below its 4 demonstrations
    for before, after in zip(both.rows["4d"], both.rows["4d + skin refinement"], strict=True):
        assert after >= before - 0.25
