"""The arm's command check (``tpc_hw.kinds.arm.check_command``, run on every command the
loop sends) refuses exactly what the numpy formula of its limits refuses, naming the first
offending joint: its plain-float form (a cheaper command stage) changes no verdict."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.errors import LimitViolationError
from tpc_hw.kinds.arm import DQ_TOLERANCE, check_command
from tpc_hw.robot.limits import icub_arm_limits

LIMITS = icub_arm_limits("right")


def _numpy_verdict(command: str, v: np.ndarray) -> tuple[int, str] | None:
    """The first offending joint and why, by the numpy formula (None: accepted)."""
    finite = np.isfinite(v)
    if not finite.all():
        return int(np.argmin(finite)), "is not finite"
    if command == "velocity":
        bad = np.abs(v) > LIMITS.dq_max * (1 + DQ_TOLERANCE)
        what = "beyond dq_max"
    else:
        bad = (v < LIMITS.q_min) | (v > LIMITS.q_max)
        what = "outside [q_min, q_max]"
    return (int(np.argmax(bad)), what) if bad.any() else None


_value = st.one_of(
    st.floats(-1.2, 1.2),  # mostly inside, sometimes beyond (in units of the limit)
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 1.0 + DQ_TOLERANCE / 2, 1.0 + 4 * DQ_TOLERANCE,
                     np.nan, np.inf, -np.inf]),
)


@settings(max_examples=400, deadline=None)
@given(command=st.sampled_from(["velocity", "position"]),
       scale=st.lists(_value, min_size=7, max_size=7))
def test_check_command_verdict_is_the_numpy_formulas(command: str, scale: list[float]) -> None:
    s = np.array(scale)
    if command == "velocity":
        v = s * LIMITS.dq_max
    else:  # around the range: 0 and +-1 land on q_min / q_max exactly
        mid = 0.5 * (LIMITS.q_min + LIMITS.q_max)
        half = 0.5 * (LIMITS.q_max - LIMITS.q_min)
        v = np.where(np.abs(s) == 1.0, np.where(s > 0, LIMITS.q_max, LIMITS.q_min),
                     mid + s * half)
    want = _numpy_verdict(command, v)
    if want is None:
        got = check_command("arm", command, v, LIMITS)
        assert np.array_equal(got, v)
        return
    j, what = want
    pattern = rf"joint {LIMITS.names[j]} value .* {re.escape(what)}"
    with pytest.raises(LimitViolationError, match=pattern):
        check_command("arm", command, v, LIMITS)
