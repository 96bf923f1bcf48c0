"""The compiled touching call of the touch mapping M and the compiled chain it uses.

:mod:`tpc_hw.robot.kinematics_kernel` (``chain_pose``: ``ArmModel.fk`` compiled from the
model's packed chain; ``chain_pass``: the loop's pass, ``ArmModel.fk_jacobian``;
``placement_pose``: ``pose_from_placement``) against pinocchio on random joints and
rotations, and :func:`~tpc_hw.control.mapping_kernel.touch_correction_kernel` (one
call per touching cycle) against the per-step path it replaces (joint-increment kernel,
pinocchio ``fk(q + dq)``, increment kernel) and the numpy reference. Tolerance 1e-12 absolute
(m, unit quaternions): far above rounding, so the verdict does not depend on the CPU's vector
units, and far below anything the arm could feel.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.clock import SimClock
from tpc_hw.control.mapping import TouchpadCorrection, TouchpadMappingConfig
from tpc_hw.robot.kinematics import ArmModel, pose_from_placement
from tpc_hw.robot.kinematics_kernel import chain_pose, placement_pose

from .fakes import FakeTouchpads

TOL = 1e-12
MODELS = {
    "right": ArmModel("right"),
    "left": ArmModel("left"),
    "right_torso_hand_link": ArmModel("right", (0.3, -0.2, 0.4), ee_frame="r_hand"),
}


def _joints(seed: int, model: ArmModel, n: int) -> np.ndarray:
    lim = model.limits
    rng = np.random.default_rng(seed)
    wide = rng.uniform(-np.pi, np.pi, (n // 2, 7))  # beyond the limits too: any q
    inside = rng.uniform(lim.q_min, lim.q_max, (n - n // 2, 7))
    return np.vstack([wide, inside])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(MODELS)))
def test_chain_pose_is_the_models_fk(seed: int, name: str) -> None:
    model = MODELS[name]
    assert model.chain is not None and model.chain.shape == (9, 6, 3)
    out = np.empty(7)
    for q in _joints(seed, model, 40):
        chain_pose(model.chain, q, out)
        want = model.fk(q)
        assert np.max(np.abs(out - want)) <= TOL, (q, out, want)
        assert out[3] >= 0.0  # the hemisphere of ArmModel.fk


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(MODELS)))
def test_compiled_pass_is_pinocchios_pass(seed: int, name: str) -> None:
    """``fk_jacobian`` (the loop's pass: hand placement, Jacobian, wrist rotation) by the
    compiled chain against pinocchio's ``computeFrameJacobian`` / ``updateFramePlacement``."""
    model = MODELS[name]
    ref = model.copy()
    ref.use_kernel = False
    for q in _joints(seed, model, 20):
        got = model.fk_jacobian(q)
        want = ref.fk_jacobian(q)
        for a, b in zip(got, want, strict=True):
            assert a.shape == b.shape and a.flags.c_contiguous
            assert np.max(np.abs(a - b)) <= TOL
        p, R, J = got
        assert np.max(np.abs(J - ref.jacobian(q))) <= TOL
        assert np.max(np.abs(R - ref.placement(q)[1])) <= TOL
        assert np.max(np.abs(p - ref.placement(q)[0])) <= TOL
        assert np.max(np.abs(model.touch_kinematics(q)[1] - ref.wrist_rotation(q))) <= TOL


def _rotation(rng: np.random.Generator) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return np.ascontiguousarray(Q * np.sign(np.linalg.det(Q)))


def test_placement_pose_is_pose_from_placement_in_every_branch() -> None:
    rng = np.random.default_rng(5)
    branches: set[str] = set()
    out = np.empty(7)
    for i in range(3000):
        R = _rotation(rng)
        if i % 4 == 0:  # half turns about random axes: trace -1, the i/j/k branches
            a = rng.normal(size=3)
            a /= np.linalg.norm(a)
            R = np.ascontiguousarray(2.0 * np.outer(a, a) - np.eye(3))
        p = rng.normal(size=3)
        tr = np.trace(R)
        branches.add("w" if tr > 0 else "xyz"[int(np.argmax(np.diag(R)))])
        placement_pose(p, R, out)
        want = pose_from_placement(p, R)
        assert np.max(np.abs(out - want)) <= TOL, (R, out, want)
        assert np.array_equal(out[:3], p)
    assert branches == {"w", "x", "y", "z"}, branches


class _NoChain:
    """The same kinematics without the packed chain: M takes its per-step path."""

    def __init__(self, model: ArmModel) -> None:
        self._m = model

    def __getattr__(self, name: str) -> object:
        if name == "chain":
            raise AttributeError(name)
        return getattr(self._m, name)


@pytest.mark.parametrize("hand_gain", ["k_w", "k_v"])
@pytest.mark.parametrize("relative", [True, False])
def test_one_call_touch_kernel_matches_the_step_path_and_the_reference(
    relative: bool, hand_gain: str
) -> None:
    model = MODELS["right"]
    lim = model.limits
    rng = np.random.default_rng(31 + relative)
    pads = FakeTouchpads(SimClock())
    pads.open()
    cfg = TouchpadMappingConfig(hand_gain=hand_gain)  # type: ignore[arg-type]
    fast = TouchpadCorrection(pads, model, cfg, relative=relative)
    steps = TouchpadCorrection(pads, _NoChain(model), cfg, relative=relative)  # type: ignore[arg-type]
    ref = TouchpadCorrection(pads, model, cfg, relative=relative)
    ref.use_kernel = False
    corrected = fresh = 0
    for i in range(300):
        q = rng.uniform(lim.q_min, lim.q_max)
        du = np.round(rng.normal(0, 8, 5)) * (rng.random(5) < 0.6)
        dv = np.round(rng.normal(0, 8, 5)) * (rng.random(5) < 0.6)
        if i % 7 == 0:
            du[:4] = dv[:4] = 0.0  # only the hand pad: no DLS
        target = model.fk(np.clip(q + rng.normal(0, 0.1, 7), lim.q_min, lim.q_max))
        if i % 2:
            target[3:] = -target[3:]
        # the loop's pass of this cycle at q, or (every third call) at other joints (the step
        # path then takes a pass of its own; the one-call kernel always does)
        if i % 3 == 0:
            model.fk_jacobian(np.clip(q + 0.2, lim.q_min, lim.q_max))
            fresh += 1
        else:
            model.fk_jacobian(q)
        out = []
        for m in (fast, steps, ref):
            pads.slide(du, dv)
            out.append(m.correction(0, q, target))
        got, want_steps, want_ref = out
        if want_ref is None:
            assert got is None and want_steps is None
            continue
        corrected += 1
        assert np.max(np.abs(got - want_steps)) <= TOL, (i, got, want_steps)
        assert np.max(np.abs(got - want_ref)) <= TOL, (i, got, want_ref)
        assert np.max(np.abs(fast.last_dq - ref.last_dq)) <= TOL
    assert corrected > 200 and fresh > 50
