"""ruckig smoothing: limits hold, no jump from the measured state, targets are reached."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.control.smoothing import JointSmoother, SmoothingError

from .fakes import limits

DT = 0.01


def run(sm: JointSmoother, targets, mode="velocity"):
    qs, dqs, ddqs = [sm.q.copy()], [sm.dq.copy()], [sm.ddq.copy()]
    for t in targets:
        q, dq, ddq = sm.step_velocity(t) if mode == "velocity" else sm.step_position(t)
        qs.append(q.copy())
        dqs.append(dq.copy())
        ddqs.append(ddq.copy())
    return np.array(qs), np.array(dqs), np.array(ddqs)


def test_velocity_steps_respect_velocity_acceleration_and_jerk_limits():
    lim = limits(v=1.0, a=5.0, j=100.0)
    sm = JointSmoother(lim, DT)
    sm.reset(np.zeros(7))
    rng = np.random.default_rng(0)
    targets = [rng.uniform(-3, 3, 7) for _ in range(20) for _ in range(10)]  # held steps
    _, dq, ddq = run(sm, targets)
    assert np.all(np.abs(dq) <= 1.0 + 1e-9)
    assert np.all(np.abs(ddq) <= 5.0 + 1e-9)
    jerk = np.diff(ddq, axis=0) / DT
    assert np.all(np.abs(jerk) <= 100.0 * (1 + 1e-6))


def test_starts_from_the_measured_state_without_a_jump():
    sm = JointSmoother(limits(v=1.0, a=5.0, j=100.0), DT)
    q0 = np.linspace(-0.5, 0.5, 7)
    dq0 = np.full(7, 0.4)
    sm.reset(q0, dq0)
    q1, dq1, _ = sm.step_velocity(np.zeros(7))  # asked to stop
    assert np.all(np.abs(dq1 - dq0) <= 5.0 * DT + 1e-9)  # no velocity jump
    assert np.allclose(q1, q0 + dq0 * DT, atol=1e-3)  # keeps moving from where it was


def test_velocity_target_is_reached_and_clipped_to_the_limit():
    sm = JointSmoother(limits(v=1.0, a=5.0, j=100.0), DT)
    sm.reset(np.zeros(7))
    target = np.array([0.5, -0.5, 0.2, 3.0, -3.0, 0.0, 0.1])
    _, dq, _ = run(sm, [target] * 200)
    assert np.allclose(dq[-1], np.clip(target, -1, 1), atol=1e-9)


def test_position_target_is_reached_and_limits_clip_it():
    sm = JointSmoother(limits(v=1.0, a=5.0, j=100.0, q=1.0), DT)
    sm.reset(np.zeros(7))
    target = np.array([0.3, -0.2, 0.9, 1.5, -2.0, 0.0, 0.05])
    q, dq, _ = run(sm, [target] * 400, mode="position")
    assert np.allclose(q[-1], np.clip(target, -1, 1), atol=1e-6)
    assert np.allclose(dq[-1], 0, atol=1e-6)


def test_scale_reduces_the_limits():
    sm = JointSmoother(limits(v=1.0, a=5.0, j=100.0), DT, scale=0.5)
    sm.reset(np.zeros(7))
    _, dq, _ = run(sm, [np.full(7, 5.0)] * 300)
    assert np.max(np.abs(dq)) == pytest.approx(0.5)


def test_misuse_is_a_clear_error():
    sm = JointSmoother(limits(), DT)
    with pytest.raises(SmoothingError, match="reset"):
        sm.step_velocity(np.zeros(7))
    sm.reset(np.zeros(7))
    with pytest.raises(SmoothingError, match="non-finite"):
        sm.step_velocity(np.full(7, np.nan))
    with pytest.raises(SmoothingError):
        sm.reset(np.full(7, np.inf))
    with pytest.raises(ValueError):
        JointSmoother(limits(), 0.0)


def test_velocity_step_is_step_velocity_without_the_unread_state() -> None:
    """The loop's ``velocity_step`` gives the same trajectory as ``step_velocity``; ``q`` and
    ``ddq`` read afterwards are the same state."""
    a, b = (JointSmoother(limits(), 0.001) for _ in range(2))
    q0 = np.linspace(-0.5, 0.5, 7)
    for sm in (a, b):
        sm.reset(q0, np.zeros(7))
    rng = np.random.default_rng(2)
    target = np.zeros(7)
    for i in range(300):
        if i % 50 == 0:
            target = rng.normal(0.0, 0.5, 7)
        q, dq, ddq = a.step_velocity(target)
        dq_b = b.velocity_step(target)
        assert np.array_equal(dq_b, dq)
        if i % 7 == 0:
            assert np.array_equal(b.q, q) and np.array_equal(b.ddq, ddq)
    assert np.abs(a.q - q0).max() > 1e-3  # it moved


def test_velocity_target_is_each_joint_clipped_and_a_single_nan_refused() -> None:
    """What ruckig gets as the target is ``min(max(v, -v_max), v_max)`` per joint (the
    compiled clip), for a vector, a strided view and one value for every joint; a target with
    one NaN or inf is refused and changes nothing."""
    sm = JointSmoother(limits(), 0.001, scale=0.5)
    sm.reset(np.zeros(7))
    vmax = np.asarray(limits().dq_max, float) * 0.5
    rng = np.random.default_rng(4)
    wide = rng.normal(0.0, 2.0, 14)
    for v in (rng.normal(0.0, 1.0, 7) * vmax * 2, wide[::2], 0.3, -1e9):
        sm.velocity_step(v)
        want = [min(max(x, -m), m) for x, m in zip(np.broadcast_to(v, (7,)).tolist(),
                                                      vmax.tolist(), strict=True)]
        assert sm._inp.target_velocity == want
    before = list(sm._inp.target_velocity)
    for bad in (np.nan, np.inf):
        v = np.zeros(7)
        v[3] = bad
        with pytest.raises(SmoothingError, match="non-finite"):
            sm.velocity_step(v)
        assert sm._inp.target_velocity == before
