"""The compiled kernels give the numpy/Python reference's results on random inputs.

IK (:mod:`tpc_hw.robot.kernels`): ``IkController.velocity_at`` with the kernel against the
same controller with ``use_kernel = False`` (the reference code), over random joint states in
the limits and random targets near and far (so the kernel's own path, the clamped/coupled
fall-back and the velocity scaling are all exercised). Safety
(:mod:`tpc_hw.control.safety_kernel`): ``SafetySupervisor.limit`` against its Python reference,
with commands that trip every limit. Tolerances are relative 1e-12 (the SVD drivers and the
summation order differ by rounding only), far below anything the arm could feel, and far above
rounding, so the verdict does not depend on the CPU's vector units.
"""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.control.safety import SafetyConfig, SafetySupervisor
from tpc_hw.robot import kernels
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel, pose_error

RTOL = 1e-12


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


def _close(a: np.ndarray, b: np.ndarray, scale: float) -> bool:
    return bool(np.all(np.abs(a - b) <= RTOL * max(scale, 1e-3)))


@pytest.mark.parametrize("coupled", [True, False])
def test_ik_kernel_matches_reference_on_random_states(model: ArmModel, coupled: bool) -> None:
    ik = IkController(model, coupled=coupled)
    lim = model.limits
    rng = np.random.default_rng(15 + coupled)
    paths = {"kernel": 0, "reference": 0}
    for i in range(400):
        q = rng.uniform(lim.q_min, lim.q_max)
        step = (0.02, 0.2, 1.0)[i % 3]
        target = model.fk(np.clip(q + rng.normal(0.0, step, 7), lim.q_min, lim.q_max))
        if i % 5 == 0:
            target[3:] = -target[3:]  # the other quaternion hemisphere: same rotation
        dt = (0.001, 0.002, 0.01, 0.1)[i % 4]
        p, R, J = model.fk_jacobian(q)
        ik.use_kernel = False
        ref = ik.velocity_at(q, p, R, J, target, dt)
        ref_e, ref_cl, ref_co = ik.last_error.copy(), ik.last_clamped.copy(), ik.last_coupled
        ik.use_kernel = True
        e = np.empty(6)
        dq = np.empty(7)
        st = kernels.ik_velocity_kernel(
            q, p, R, J, target, dt, ik.gain, ik.v_max, ik.w_max, ik._w, ik._mid, ik._inv_half,
            ik.null_gain, ik.q_lo, ik.q_hi, ik.sigma_eps, ik.damping_max, ik.coupled,
            kernels_c(), ik._c_lb, ik._c_ub, ik._inv_dq_max, dq, e,
        )
        got = ik.velocity_at(q, p, R, J, target, dt)
        scale = float(np.max(np.abs(ref)))
        assert _close(got, ref, scale), (i, got, ref)
        assert _close(ik.last_error, ref_e, float(np.max(np.abs(ref_e))))
        assert np.array_equal(ik.last_clamped, ref_cl)
        assert np.array_equal(ik.last_coupled, ref_co)
        if st == kernels.OK:
            paths["kernel"] += 1
            assert _close(dq, ref, scale)
            assert not ref_cl.any()  # the kernel only finishes when no limit is hit
        else:
            paths["reference"] += 1
    # both paths really ran (otherwise the comparison says nothing about one of them)
    assert paths["kernel"] > 50 and paths["reference"] > 20, paths


def kernels_c() -> np.ndarray:
    from tpc_hw.robot.limits import COUPLED_C

    return COUPLED_C


def test_pose_error_kernel_matches_pinocchio_log3(model: ArmModel) -> None:
    rng = np.random.default_rng(3)
    lim = model.limits
    for i in range(300):
        q = rng.uniform(lim.q_min, lim.q_max)
        p, R, _ = model.fk_jacobian(q)
        # rotation errors from 1e-9 rad up to ~pi - 0.02 (the kernel hands the rest back)
        angle = (1e-9, 1e-5, 1e-2, 0.5, 2.0, np.pi - 0.02)[i % 6]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        half = 0.5 * angle
        dqt = np.array([np.cos(half), *(np.sin(half) * axis)])
        cur = model.fk(q)[3:]
        w0, x0, y0, z0 = dqt
        w1, x1, y1, z1 = cur
        qt = np.array([
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
            w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
        ])
        target = np.concatenate([p + rng.normal(0, 0.1, 3), qt * (1.0 + i % 3)])
        ref = pose_error(target, p, R)
        e = np.empty(6)
        assert kernels.pose_error_kernel(target, p, R, e) == kernels.OK
        assert np.all(np.abs(e - ref) <= RTOL * np.maximum(np.abs(ref), 1e-3)), (angle, e, ref)


def test_pose_error_kernel_refuses_a_zero_quaternion_and_hands_back_near_pi() -> None:
    e = np.empty(6)
    R = np.eye(3)
    assert kernels.pose_error_kernel(np.zeros(7), np.zeros(3), R, e) == kernels.BAD_INPUT
    nan = np.array([0, 0, 0, np.nan, 0, 0, 0.0])
    assert kernels.pose_error_kernel(nan, np.zeros(3), R, e) == kernels.BAD_INPUT
    flip = np.array([0, 0, 0, 0.0, 1.0, 0, 0])  # pi about x
    assert kernels.pose_error_kernel(flip, np.zeros(3), R, e) == kernels.NEEDS_REFERENCE


def test_ik_velocity_at_still_rejects_a_zero_quaternion(model: ArmModel) -> None:
    ik = IkController(model)
    q = np.clip(np.zeros(7), model.limits.q_min, model.limits.q_max)
    p, R, J = model.fk_jacobian(q)
    with pytest.raises(ValueError):
        ik.velocity_at(q, p, R, J, np.zeros(7), 0.001)


def test_safety_kernel_matches_reference_on_random_commands(model: ArmModel) -> None:
    lim = model.limits
    rng = np.random.default_rng(7)
    seen: set[str] = set()
    for dt in (0.001, 0.01):
        a = SafetySupervisor(lim, dt, SafetyConfig())
        b = SafetySupervisor(lim, dt, SafetyConfig())
        b.use_kernel = False
        for i in range(400):
            q = rng.uniform(lim.q_min - 0.02, lim.q_max + 0.02)  # also beyond the margin
            vmax = np.asarray(lim.dq_max)
            dq = rng.uniform(-1.5, 1.5, 7) * vmax
            prev = rng.uniform(-1.0, 1.0, 7) * vmax
            if i % 4 == 0:
                prev = dq + rng.normal(0, 1e-3, 7)  # small changes: no acceleration limit
            ddq_prev = rng.uniform(-1.0, 1.0, 7) * np.asarray(lim.ddq_max)
            touching = bool(i % 2)
            _, _, J = model.fk_jacobian(np.clip(q, lim.q_min, lim.q_max))
            jv = J[:3] if i % 3 else None
            ca = a.limit(q, dq, prev, ddq_prev, touching=touching, jacobian_v=jv)
            cb = b.limit(q, dq, prev, ddq_prev, touching=touching, jacobian_v=jv)
            scale = float(np.max(np.abs(cb.dq)))
            assert _close(ca.dq, cb.dq, scale), (i, ca.dq, cb.dq)
            assert _close(ca.ddq, cb.ddq, float(np.max(np.abs(cb.ddq))))
            assert ca.limited == cb.limited
            seen.update(cb.limited)
        assert a.counts == b.counts
    assert {"acceleration", "jerk", "velocity", "position", "hand_speed",
            "contact_speed"} <= seen, seen


def test_touch_mapping_kernel_matches_reference_on_random_slides(model: ArmModel) -> None:
    from tpc_hw.control.mapping import TouchpadCorrection, TouchpadMappingConfig

    lim = model.limits
    rng = np.random.default_rng(21)
    for hand_gain in ("k_w", "k_v"):
        m = TouchpadCorrection(object(), model, TouchpadMappingConfig(hand_gain=hand_gain))  # type: ignore[arg-type]
        for i in range(300):
            q = rng.uniform(lim.q_min, lim.q_max)
            du = np.round(rng.normal(0, 5, 5)) * (rng.random(5) < 0.5)
            dv = np.round(rng.normal(0, 5, 5)) * (rng.random(5) < 0.5)
            if i % 10 == 0:
                du[:4] = 0.0
                dv[:4] = 0.0  # only the hand pad: the DLS is skipped
            _, R_w, J = model.touch_kinematics(q)
            m.use_kernel = False
            ref = m.joint_increment(q, du, dv, (R_w, J))
            ref_self = m.joint_increment(q, du, dv)  # the model's own calls
            m.use_kernel = True
            got = m.joint_increment(q, du, dv, (R_w, J))
            got_self = m.joint_increment(q, du, dv)
            scale = float(np.max(np.abs(ref)))
            assert _close(got, ref, scale), (i, got, ref)
            assert _close(got_self, ref_self, scale)
            assert _close(ref_self, ref, scale)  # one kinematics pass = three passes


def test_touch_correction_kernel_matches_reference_on_random_slides(model: ArmModel) -> None:
    """TouchpadCorrection.correction with its kernels (and the loop's kinematics pass reused)
    against the numpy reference, both hemispheres of the target, relative and literal."""
    from tpc_hw.clock import SimClock
    from tpc_hw.control.mapping import TouchpadCorrection

    from .fakes import FakeTouchpads

    lim = model.limits
    rng = np.random.default_rng(8)
    pads = FakeTouchpads(SimClock())
    pads.open()
    flips = 0
    for relative in (True, False):
        m = TouchpadCorrection(pads, model, relative=relative)
        for i in range(200):
            q = rng.uniform(lim.q_min, lim.q_max)
            du = np.round(rng.normal(0, 5, 5)) * (rng.random(5) < 0.7)
            dv = np.round(rng.normal(0, 5, 5)) * (rng.random(5) < 0.7)
            target = model.fk(np.clip(q + rng.normal(0, 0.1, 7), lim.q_min, lim.q_max))
            if i % 2:
                target[3:] = -target[3:]
                flips += 1
            out = []
            for use_kernel in (False, True):
                m.use_kernel = use_kernel
                model.fk_jacobian(q)  # the loop's pass of this cycle
                pads.slide(du, dv)
                out.append(m.correction(0, q, target))
            ref, got = out
            if ref is None:
                assert got is None
                continue
            assert _close(got, ref, float(np.max(np.abs(ref)))), (i, got, ref)
    assert flips > 100
