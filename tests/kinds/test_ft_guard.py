"""FtGuard: hold on an unexpected wrench, with the reason; allow an expected contact."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.control.ft_guard import FtGuard, FtGuardConfig
from tpc_hw.kinds.force_torque import wrench_frame
from tpc_hw.samples import Stamp, Status

GUARD = FtGuard(FtGuardConfig(force_n=8.0, torque_nm=1.0, contact_force_n=40.0,
                              contact_torque_nm=5.0))


def _w(*w: float, status: Status = Status.OK):  # noqa: ANN202
    return wrench_frame(Stamp(1, 0, None, status), np.array(w, dtype=float), "r_arm_ft")


def test_a_small_wrench_passes() -> None:
    v = GUARD.check(_w(3, 4, 0, 0.1, 0, 0), expected_contact=False)
    assert not v.hold and v.force_n == pytest.approx(5.0)


def test_a_force_above_the_threshold_outside_contact_holds_with_its_reason() -> None:
    v = GUARD.check(_w(6, 8, 0, 0, 0, 0), expected_contact=False)
    assert v.hold and v.cause == "unexpected"
    assert "force 10.0 N > 8 N outside expected contact" in v.reason and "r_arm_ft" in v.reason


def test_a_torque_above_the_threshold_holds() -> None:
    v = GUARD.check(_w(0, 0, 0, 0, 1.2, 0), expected_contact=False)
    assert v.hold and "torque 1.20 N.m > 1 N.m" in v.reason


def test_the_same_force_during_expected_contact_passes_up_to_the_contact_limit() -> None:
    assert not GUARD.check(_w(6, 8, 0, 0, 0, 0), expected_contact=True).hold
    v = GUARD.check(_w(0, 0, 41, 0, 0, 0), expected_contact=True)
    assert v.hold and v.cause == "excessive" and "during expected contact" in v.reason


def test_the_expected_load_is_subtracted_first() -> None:
    gravity = np.array([0, 0, -19.0, 0, 1.5, 0])
    assert not GUARD.check(_w(0, 0, -19.5, 0, 1.4, 0), False, expected=gravity).hold
    assert GUARD.check(_w(0, 0, -19.5, 0, 1.4, 0), False).hold


@pytest.mark.parametrize("sample", [_w(0, 0, np.nan, 0, 0, 0),
                                    _w(0, 0, 0, 0, 0, 0, status=Status.WAITING_FOR_FIRST_READ),
                                    _w(0, 0, 0, 0, 0, 0, status=Status.PARTIAL)])
def test_a_missing_reading_holds(sample) -> None:  # noqa: ANN001
    v = GUARD.check(sample, expected_contact=True)
    assert v.hold and v.cause == "missing"


def test_contact_limits_below_the_free_limits_are_refused() -> None:
    with pytest.raises(ValueError):
        FtGuardConfig(force_n=10.0, contact_force_n=5.0)
