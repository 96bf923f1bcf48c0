"""The loop's IK call (``IkController.velocity_into``, constants packed in one vector) gives
exactly ``velocity_at``'s step, and the public parameters are the packed ones (a change after
construction reaches the compiled step)."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


def _case(model: ArmModel, rng: np.random.Generator, i: int) -> tuple[np.ndarray, ...]:
    lim = model.limits
    q = rng.uniform(lim.q_min, lim.q_max)
    target = model.fk(np.clip(q + rng.normal(0.0, (0.02, 0.2, 1.0)[i % 3], 7), lim.q_min,
                              lim.q_max))
    p, R, J = (np.ascontiguousarray(a, dtype=float) for a in model.fk_jacobian(q))
    return q, p, R, J, np.ascontiguousarray(target)


@pytest.mark.parametrize("coupled", [True, False])
def test_velocity_into_is_velocity_at(model: ArmModel, coupled: bool) -> None:
    ik = IkController(model, coupled=coupled)
    rng = np.random.default_rng(3 + coupled)
    buffered = 0
    for i in range(300):
        q, p, R, J, target = _case(model, rng, i)
        dt = (0.001, 0.01, 0.1)[i % 3]
        want = ik.velocity_at(q, p, R, J, target, dt)
        want_state = (ik.last_error.copy(), ik.last_clamped.copy(), ik.last_coupled.copy())
        out = np.full(7, np.nan)
        got = ik.velocity_into(q, p, R, J, target, dt, out)
        assert np.array_equal(got, want), i
        assert np.array_equal(ik.last_error, want_state[0])
        assert np.array_equal(ik.last_clamped, want_state[1])
        assert np.array_equal(ik.last_coupled, want_state[2])
        if got is out:
            buffered += 1
    # both the compiled step (into the buffer) and the fall-back (a limit hit) ran
    assert 50 < buffered < 300


def test_parameters_changed_after_construction_reach_the_compiled_step(model: ArmModel) -> None:
    rng = np.random.default_rng(8)
    q, p, R, J, target = _case(model, rng, 0)
    ik = IkController(model)
    ik.gain, ik.v_max, ik.null_gain = 2.0, 0.01, 0.0
    ik.q_hi = ik.q_hi + 0.0  # assigned as a new array: still the packed one
    fresh = IkController(model, gain=2.0, v_max=0.01, null_gain=0.0)
    out = np.empty(7)
    got = ik.velocity_into(q, p, R, J, target, 0.01, out)
    assert np.array_equal(got, fresh.velocity_at(q, p, R, J, target, 0.01))
    assert (ik.gain, ik.v_max, ik.null_gain) == (2.0, 0.01, 0.0)
    ik.coupled = False
    assert ik.coupled is False
    assert np.array_equal(ik.velocity_into(q, p, R, J, target, 0.01, out),
                          IkController(model, gain=2.0, v_max=0.01, null_gain=0.0,
                                       coupled=False).velocity_at(q, p, R, J, target, 0.01))
