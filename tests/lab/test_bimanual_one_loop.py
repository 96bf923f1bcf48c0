"""Experiment (d) runs both arms in one TPC loop (issue 15 Build 1): the teacher corrects
either arm during the same execution and the left hand follows the right hand's measured pose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tpc_hw.policy.frames import pose_from_frame
from tpc_hw.sim_backends.lab import bimanual
from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.sim_backends.lab.world import DROP_CYLINDER


@pytest.fixture(scope="module")
def reuse_run():
    lab = Lab.open()
    try:
        scale = dataclasses.replace(ex.QUICK, seeds=(0,))
        teacher = scale.teacher(0)
        _, _, p_right, p_ball = bimanual.demonstrated(lab, teacher, scale, 0)
        run = bimanual.both_arms(
            lab, teacher, p_right, p_ball, "reuse", basket_move_m=bimanual.BASKET_MOVE_M
        )
        q_right = lab.arm("right").read().q
        fk_right = lab.models["right"].fk(q_right)
    finally:
        lab.close()
    return run, fk_right


def test_both_arms_run_in_one_loop_and_the_teacher_corrects_both(reuse_run):
    run, _ = reuse_run
    assert run.right.stats is run.left.stats  # one schedule
    assert np.array_equal(run.right.taus, run.left.taus)
    assert run.swipes["right"] >= 1 and run.swipes["left"] >= 1
    assert run.right.corrected.any() and run.left.corrected.any()


def test_the_cylinder_follows_the_basket_the_teacher_moved(reuse_run):
    run, fk_right = reuse_run
    moved = np.linalg.norm(run.right.poses[-1, :3] - run.planned_right_end[:3])
    assert moved > 0.02  # the basket is not where its policy put it
    # the left policy's frame is the right hand's measured pose, not its plan
    assert np.allclose(run.left.frame_poses[-1, :3], fk_right[:3], atol=2e-3)
    aim = pose_from_frame(DROP_CYLINDER.goal, run.left.frame_poses[-1])
    assert np.linalg.norm(run.left.poses[-1, :3] - aim[:3]) < DROP_CYLINDER.region.tol_xyz[0]


def test_the_report_has_the_one_loop_table():
    rec = ex.Record()
    rec.rows = {
        "basket (right, root frame)": [1.0],
        bimanual.ONE_LOOP + "swipes on the right arm per execution": [1.0, 2.0],
    }
    tables = bimanual.bimanual_tables(rec)
    assert [t.name for t in tables] == ["bimanual_basket", "bimanual_one_loop"]
    assert "swipes on the right arm per execution" in tables[1].markdown()
