"""The lab's parts that decide a finding, tested without running the demo: the statistics over
seeds, the simulated teacher's bounded, phase-aware corrections, the refinement's validation."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.lab.experiments import validated
from tpc_hw.sim_backends.lab.stats import Finding, summarize
from tpc_hw.sim_backends.lab.teacher import SimTeacher, TeacherStyle, TouchCorrector
from tpc_hw.sim_backends.lab.world import TASKS


def test_summary_of_equal_values_is_a_point_and_sd_uses_ddof_1() -> None:
    s = summarize([0.5, 0.5, 0.5])
    assert (s.mean, s.sd, s.lo, s.hi, s.n) == (0.5, 0.0, 0.5, 0.5, 3)
    s = summarize([0.0, 1.0])
    assert s.sd == pytest.approx(np.std([0.0, 1.0], ddof=1))


def test_bootstrap_interval_brackets_the_mean_and_is_reproducible() -> None:
    vals = [0.62, 0.81, 0.9, 0.95, 1.0]
    a, b = summarize(vals), summarize(vals)
    assert a == b
    assert min(vals) <= a.lo < a.mean < a.hi <= max(vals)
    assert "±" in a.cell(100.0) and "[" in a.cell(100.0)


def test_a_finding_holds_only_when_its_whole_interval_is_on_its_side() -> None:
    up = Finding("k", "c", "s", ">", 0.0, (0.1, 0.2, 0.15))
    mixed = Finding("k", "c", "s", ">", 0.0, (0.3, -0.2, 0.1))
    one_seed = Finding("k", "c", "s", ">", 0.0, (0.5,))
    assert up.holds and not mixed.holds and not one_seed.holds
    assert up.line().startswith("holds:") and mixed.line().startswith("does not hold:")
    assert Finding("k", "c", "s", ">=", 0.0, (0.0, 0.0, 0.0)).holds
    assert not Finding("k", "c", "s", "<", 1.0, (0.9, 1.1, 0.95)).holds


class _Pads:
    def __init__(self) -> None:
        self.swipes: list[tuple] = []

    def swipe(self, pad: int, du: float, dv: float, duration_s: float) -> None:
        self.swipes.append((pad, du, dv, duration_s))


class _Mapping(TouchpadCorrection):
    """M with a switch for 'the pads feel a finger' (the loop pauses while they do)."""

    def __init__(self, model: ArmModel) -> None:
        super().__init__(_Pads(), model)  # type: ignore[arg-type]
        self.finger = False

    @property
    def touching(self) -> bool:
        return self.finger


def _corrector(style: TeacherStyle) -> tuple[TouchCorrector, _Mapping, _Pads, np.ndarray]:
    model = ArmModel("right")
    task = TASKS["ball"]
    q = np.asarray(task.grasp_q) + 0.15  # well off the grasp
    mapping = _Mapping(model)
    pads = _Pads()
    c = TouchCorrector(SimTeacher(0, style=style), task.goal, pads, model, 4.0, mapping)
    return c, mapping, pads, q


def test_the_teacher_swipes_a_bounded_number_of_times_when_the_arm_does_not_follow() -> None:
    c, _, pads, q = _corrector(TeacherStyle(max_swipes=5))
    for k in range(3000):  # 30 s at 100 Hz, the arm stuck off the grasp
        c.step(k * 10_000_000, q)
    assert c.swipes == 5
    assert 0 < len(pads.swipes) <= 5 * 5


def test_the_teachers_phase_leaves_out_the_time_the_robot_waited_for_its_touch() -> None:
    c, mapping, _, q = _corrector(TeacherStyle())
    for k in range(201):  # 2 s, the last 1.5 s touching (the execution paused)
        mapping.finger = k > 50
        c.step(k * 10_000_000, q)
    assert c.waited_s == pytest.approx(1.5, abs=0.011)
    assert c.phase(2.0) == pytest.approx(0.5, abs=0.011)


class _Policy:
    duration_s = 1.0

    def __init__(self, end: np.ndarray) -> None:
        self.end = end

    def predict(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        return self.end, np.eye(7)


def test_a_refined_policy_that_no_longer_ends_on_the_grasp_is_rejected() -> None:
    task = TASKS["tray_right"]
    good = _Policy(task.goal)
    off = task.goal.copy()
    off[:3] += task.region.axes[1] * 0.023  # 2.3 cm across the tray: outside its 1.5 cm
    bad = _Policy(off)
    assert not validated(task, good, bad)
    assert validated(task, good, good)
    assert validated(task, bad, bad)  # no worse than before: kept


def test_each_sensitivity_variant_switches_one_assumption_and_runs_every_seed() -> None:
    from tpc_hw.sim_backends.lab import demo
    from tpc_hw.sim_backends.lab import experiments as ex

    base = ex.QUICK
    scales = {n: demo.variant_scale(base, c) for n, c in demo.SENSITIVITY.items()}
    assert scales["defaults"] == base
    changed = {
        n: [f for f in ("fatigue", "touch_bias", "noise_pos_m", "noise_rot_deg")
            if getattr(s.style, f) != getattr(base.style, f)] + (
            ["covariance"] if s.covariance != base.covariance else [])
        for n, s in scales.items()
    }
    assert sorted(map(len, changed.values())) == [0, 1, 1, 1, 2, 2]  # noise: position + angle
    assert scales["GMR covariance in 002's form (sum beta^2 S_k)"].covariance == "paper"
    units = demo.plan(ex.FULL, full=True, sensitivity=base)
    for name in demo.SENSITIVITY:
        kind = "sens" if name in demo.SHARED_DEMOS else "main"
        seeds = {u.seed for u in units if u.kind == kind and (kind == "sens" or u.variant == name)}
        assert seeds == set(base.seeds), name
    # the assumptions that change the first four demonstrations get demonstrations of their own
    own = {u.variant for u in units if u.kind == "main" and u.variant}
    assert own == {n for n, s in scales.items() if s.style.noise_pos_m != base.style.noise_pos_m}
    assert {u.seed for u in units if u.variant == "" and u.kind == "main"} == set(ex.FULL.seeds)


class _DemoLab:
    """A lab whose 'demonstration' is the pose the teacher aims at (no simulation)."""

    def demonstrate(self, teacher: SimTeacher, task, index: int) -> np.ndarray:
        return teacher.demo_aim(task, index)


def test_a_forked_demonstration_set_shares_what_was_made_and_continues_paired() -> None:
    from tpc_hw.sim_backends.lab.experiments import Demonstrations

    ball = TASKS["ball"]
    base = Demonstrations(_DemoLab(), SimTeacher(3))  # type: ignore[arg-type]
    first = base.get(ball, 4)
    same = base.fork(TeacherStyle())
    tired_off = base.fork(TeacherStyle(fatigue=1.0))
    full = base.get(ball, 8)
    assert all(a is b for a, b in zip(same.get(ball, 8)[:4], first, strict=True))
    # the same style from the same random state: the same demonstrations 5-8
    np.testing.assert_array_equal(np.array(same.get(ball, 8)), np.array(full))
    # fatigue off: demonstrations 5-8 come closer to the teacher's biased aim, 1-4 unchanged
    off = tired_off.get(ball, 8)
    assert all(a is b for a, b in zip(off[:4], first, strict=True))
    spread = np.std(np.array(off[4:])[:, :3], axis=0).sum()
    spread_tired = np.std(np.array(full[4:])[:, :3], axis=0).sum()
    assert spread < spread_tired

