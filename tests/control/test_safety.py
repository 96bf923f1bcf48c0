"""Safety supervisor: limits, contact speed cap, correction clamp, hold and e-stop."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tpc_hw.control.safety import SafetyConfig, SafetySupervisor
from tpc_hw.errors import DeviceIOError

from .fakes import A, limits

DT = 0.01
Z = np.zeros(7)


def sup(**cfg) -> SafetySupervisor:
    return SafetySupervisor(limits(v=1.0, a=10.0, j=1e4, q=2.0), DT, SafetyConfig(**cfg))


def test_velocity_limit_clips_each_joint():
    s = sup()
    prev = np.full(7, 0.95)
    cmd = s.limit(Z, np.full(7, 1.5), prev, Z)
    assert np.all(np.abs(cmd.dq) <= 1.0)
    assert "velocity" in cmd.limited


def test_acceleration_limits_speed_up_but_never_braking():
    s = sup()
    up = s.limit(Z, np.full(7, 0.8), Z, Z)
    assert np.allclose(up.dq, 10.0 * DT)  # a_max * dt
    assert "acceleration" in up.limited
    down = s.limit(Z, Z, np.full(7, 0.8), Z)
    assert np.allclose(down.dq, 0)  # stopping is always allowed
    assert not down.limited


def test_position_limit_stops_motion_outward_but_allows_inward():
    s = sup(position_margin_rad=0.0)
    q = np.full(7, 2.0)  # at q_max
    prev = np.full(7, 0.5)
    out = s.limit(q, np.full(7, 0.5), prev, Z)
    assert np.allclose(out.dq, 0) and "position" in out.limited
    inward = s.limit(q, np.full(7, -0.05), Z, Z)
    assert np.allclose(inward.dq, -0.05)
    near = s.limit(np.full(7, 1.99), np.full(7, 0.5), prev, Z)
    assert np.all(near.dq <= np.sqrt(2 * 10.0 * 0.01) + 1e-12)


def test_hand_speed_is_capped_while_touched():
    s = SafetySupervisor(limits(v=10.0, a=1e4, j=1e6), DT, SafetyConfig())
    dq = np.linalg.pinv(A) @ np.array([1.5, 0.0, 0.0])  # 1.5 m/s of the hand
    speed = np.linalg.norm(A @ dq)
    assert speed > 0.25
    touched = s.limit(Z, dq, dq, Z, touching=True, jacobian_v=A)
    assert np.linalg.norm(A @ touched.dq) == pytest.approx(0.25)
    assert "contact_speed" in touched.limited
    # direction kept
    assert np.allclose(touched.dq / np.linalg.norm(touched.dq), dq / np.linalg.norm(dq))
    free = s.limit(Z, dq, dq, Z, touching=False, jacobian_v=A)
    assert np.linalg.norm(A @ free.dq) == pytest.approx(1.0)  # max_hand_speed_m_s
    assert "hand_speed" in free.limited


def test_correction_clamp_bounds_position_and_orientation_parts():
    s = sup(max_correction_m=0.01, max_correction_quat=0.02)
    eps, clamped = s.clamp_correction(np.array([0.03, 0.04, 0, 0.1, 0, 0, 0]))
    assert clamped
    assert np.linalg.norm(eps[:3]) == pytest.approx(0.01)
    assert np.linalg.norm(eps[3:]) == pytest.approx(0.02)
    assert np.allclose(eps[:3] / 0.01, [0.6, 0.8, 0])
    small = np.array([0.001, 0, 0, 0.001, 0, 0, 0])
    same, c2 = s.clamp_correction(small)
    assert not c2 and np.array_equal(same, small)
    bad, c3 = s.clamp_correction(np.full(7, np.nan))
    assert c3 and np.array_equal(bad, np.zeros(7))


def test_hold_gives_zero_velocity_and_keeps_the_reason():
    s = sup()
    s.hold("touchpads: newest sample is 0.3 s old", t_ns=5)
    cmd = s.limit(Z, np.full(7, 0.5), Z, Z)
    assert np.array_equal(cmd.dq, Z) and cmd.limited == ("hold",)
    assert "touchpads" in s.holds[-1].reason
    assert s.release(t_ns=9)
    assert s.holds[-1].released_ns == 9
    assert not s.holding
    assert s.limit(Z, np.full(7, 0.05), Z, Z).dq[0] == pytest.approx(0.05)


def test_estop_from_another_thread_stops_the_arm_and_blocks_motion():
    stops = []
    s = SafetySupervisor(limits(), DT, stop=lambda: stops.append(1))
    t = threading.Thread(target=s.estop, args=("operator button",))
    t.start()
    t.join(5)
    assert stops == [1] and s.estopped and s.estop_reason == "operator button"
    assert np.array_equal(s.limit(Z, np.full(7, 0.5), Z, Z).dq, Z)
    s.clear_estop()
    assert not s.estopped


def test_estop_survives_a_failing_stop_callable():
    def broken():
        raise DeviceIOError("arm vanished")

    s = SafetySupervisor(limits(), DT, stop=broken)
    s.estop("button")
    assert s.estopped


def test_a_hold_stops_the_arm_and_counts_from_its_first_cycle():
    stops = []
    s = SafetySupervisor(limits(), DT, SafetyConfig(), stop=lambda: stops.append(1))
    assert s.held_s(0) == 0.0
    s.hold("imu: stale", t_ns=1_000_000_000)
    s.hold("arm: stale", t_ns=1_500_000_000)  # another reason: still the same hold
    assert len(stops) == 2  # every hold cycle commands zero velocity
    assert s.held_s(2_000_000_000) == pytest.approx(1.0)
    s.release(t_ns=2_000_000_000)
    assert s.held_s(3_000_000_000) == 0.0
