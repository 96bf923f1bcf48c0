"""The compiled predict stage gives the numpy reference's target on random policies.

Random GMMs over [tau, pose] (hypothesis) become policies for a two-arm loop, the right arm in
the root frame and the left arm's policy in the right hand's frame (002 Sec 3.5); at random
joint states, tau and accumulated corrections, both lanes' measured pose and target from
:func:`tpc_hw.control.predict_kernel.predict_kernel` (``use_kernel``) and from the reference
(``use_kernel = False``) agree to 1e-12, with delta_lambda on (both the scaled and the unscaled
branch of eq 2.5) and off.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import ArmTask, MultiArmLoop
from tpc_hw.control.poses import pose_add, quat_from_matrix
from tpc_hw.control.predict_kernel import hand_pose_kernel, pose_add_into
from tpc_hw.control.settings import LoopConfig
from tpc_hw.policy.gmm import GMM
from tpc_hw.policy.tpc import Policy
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig

TOL = 1e-12
DURATION_S = 1.0


@pytest.fixture(scope="module")
def models() -> dict[str, ArmModel]:
    return {"right": ArmModel("right"), "left": ArmModel("left")}


def random_policy(rng: np.random.Generator, k: int, centre: np.ndarray,
                  duration_s: float = DURATION_S) -> Policy:
    """K components along tau in [0, duration_s]; means near ``centre`` (7,), random SPD
    covariances."""
    means = np.empty((k, 8))
    means[:, 0] = np.sort(rng.uniform(0.0, duration_s, k))
    means[:, 1:] = centre + rng.normal(0.0, 0.05, (k, 7))
    covs = np.empty((k, 8, 8))
    for i in range(k):
        a = rng.normal(0.0, 0.05, (8, 8))
        covs[i] = a @ a.T + np.diag(np.r_[0.05, np.full(7, 1e-4)])
    priors = rng.uniform(0.2, 1.0, k)
    return Policy(GMM(priors / priors.sum(), means, covs), duration_s=duration_s)


def make_loop(models: dict[str, ArmModel], policies: dict[str, Policy], follows_mean: bool,
              lambda_max: float) -> MultiArmLoop:
    clock = SimClock()
    tasks = []
    for side, pol in policies.items():
        arm = SimArm(SimArmConfig(side=side), clock=clock, name=f"{side}_arm")
        tasks.append(ArmTask(arm, pol, models[side], IkController(models[side]),
                             relative_to="right_arm" if side == "left" else None))
    cfg = LoopConfig(rate_hz=100.0, use_delta_lambda=not follows_mean, lambda_max=lambda_max)
    loop = MultiArmLoop(tasks, clock=clock, config=cfg)
    taus = np.arange(int(DURATION_S * 100) + 1) * 0.01
    for lane in loop.lanes:
        lane.prepare(taus, DURATION_S, follows_mean, cfg)
    return loop


def one_cycle(loop: MultiArmLoop, qs, deltas, j: int, lambda_max: float, kernel: bool,
              hemis=None):
    """One predict stage of every lane; ``hemis``: each lane's hemisphere state before it
    (the last cycle's root-frame mean quaternion, zeros before the first). Returns per lane
    the measured pose, the target and the hemisphere state after it."""
    for i, (lane, q, d) in enumerate(zip(loop.lanes, qs, deltas, strict=True)):
        lane.use_kernel = kernel
        lane.q = q.copy()
        lane.delta = d.copy()
        if hemis is not None:
            lane.hemi[:] = hemis[i]
    for lane in loop.lanes:
        lane.kinematics()
    out = []
    for lane in loop.lanes:
        lane.predict(j, j * 0.01, lambda_max)
        out.append((lane.pose_now.copy(), lane.target.copy(), lane.hemi.copy()))
    return out


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(1, 5),
    follows_mean=st.booleans(),
    lambda_max=st.sampled_from([1e-3, 2.0, 1e3]),
)
def test_predict_kernel_matches_the_reference_on_random_policies(
    models: dict[str, ArmModel], seed: int, k: int, follows_mean: bool, lambda_max: float
) -> None:
    rng = np.random.default_rng(seed)
    q0 = np.asarray(SimArmConfig().q0, dtype=float)
    centres = {s: models[s].fk(q0) for s in ("right", "left")}
    # the left policy lives in the right hand's frame: its mean near the left hand seen from
    # it, with a random orientation (so that the root-frame mean lands in either hemisphere)
    rel = centres["left"].copy()
    rel[:3] -= centres["right"][:3]
    rel[3:] = rng.normal(0.0, 1.0, 4)
    rel[3:] /= np.linalg.norm(rel[3:])
    policies = {"right": random_policy(rng, k, centres["right"]),
                "left": random_policy(rng, k, rel)}
    loop = make_loop(models, policies, follows_mean, lambda_max)
    assert all(lane.table is not None for lane in loop.lanes)
    if not follows_mean:
        assert all(lane.sigma_inv is not None for lane in loop.lanes)
    lim = models["right"].limits
    for _ in range(8):
        qs = [np.clip(q0 + rng.normal(0.0, 0.3, 7), lim.q_min, lim.q_max) for _ in loop.lanes]
        deltas = [rng.normal(0.0, 0.02, 7) for _ in loop.lanes]
        j = int(rng.integers(0, 101))
        # the relative lane's hemisphere state: none yet (qw >= 0) or a random last mean
        hemis = [np.zeros(4) if rng.random() < 0.3 else rng.normal(size=4) for _ in qs]
        got = one_cycle(loop, qs, deltas, j, lambda_max, kernel=True, hemis=hemis)
        ref = one_cycle(loop, qs, deltas, j, lambda_max, kernel=False, hemis=hemis)
        for (pg, tg, hg), (pr, tr, hr) in zip(got, ref, strict=True):
            assert np.all(np.abs(pg - pr) <= TOL), (pg, pr)
            assert np.all(np.abs(tg - tr) <= TOL), (tg, tr)
            assert abs(np.linalg.norm(tg[3:]) - 1.0) <= TOL
            assert np.all(np.abs(hg - hr) <= TOL)
        # the relative lane's mean kept the hemisphere it was given (or qw >= 0 without one)
        h_after, h_before = got[1][2], hemis[1]
        assert (h_after[0] >= 0.0) if not h_before.any() else (h_after @ h_before >= 0.0)


def test_hand_pose_and_pose_add_kernels_match_the_python_helpers() -> None:
    rng = np.random.default_rng(3)
    out = np.empty(7)
    branches = set()
    for i in range(400):
        # random rotations, some near each of Shepperd's four branches
        a = rng.normal(0.0, 1.0, 4)
        a[i % 4] += 3.0 * (i % 8 >= 4)
        w, x, y, z = a / np.linalg.norm(a)
        R = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        tr = np.trace(R)
        branches.add(-1 if tr > 0 else int(np.argmax(np.diag(R))))
        p = rng.normal(0.0, 1.0, 3)
        hand_pose_kernel(p, R, out)
        assert np.all(np.abs(out - np.r_[p, quat_from_matrix(R)]) <= TOL)
        pose = np.r_[rng.normal(0.0, 1.0, 3), rng.normal(0.0, (1e-13, 1.0)[i % 2], 4)]
        inc = rng.normal(0.0, 0.1, 7)
        pose_add_into(pose, inc, np.empty(7), out)
        assert np.all(np.abs(out - pose_add(pose, inc)) <= TOL)
    assert branches == {-1, 0, 1, 2}  # every branch of Shepperd's method ran


def test_a_run_with_touches_compiles_no_kernel_inside_the_cycle(models) -> None:
    """Every kernel the cycle calls was compiled before the run for the array layouts the
    cycle passes (a new layout would compile for seconds inside a 1 kHz cycle)."""
    from tpc_hw.control import (
        cycle_kernel,
        mapping_kernel,
        predict_kernel,
        safety_kernel,
        smoothing,
    )
    from tpc_hw.control.mapping import TouchpadCorrection
    from tpc_hw.control.workflow import ScheduledSwipes, SwipeSpec
    from tpc_hw.robot import kernels
    from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig

    clock = SimClock()
    tasks = []
    for side in ("right", "left"):
        arm = SimArm(SimArmConfig(side=side), clock=clock, name=f"{side}_arm")
        pads = SimTouchpads(SimTouchpadsConfig(rate_hz=100.0), clock=clock, name=f"{side}_pads")
        arm.open()
        pads.open()
        swipes = [SwipeSpec(0, 0.0, -200.0, 0.2, 0.3), SwipeSpec(4, 100.0, 0.0, 0.2, 0.3)]
        q0 = np.asarray(SimArmConfig(side=side).q0, dtype=float)
        centre = models[side].fk(q0)
        pol = random_policy(np.random.default_rng(1), 2, centre)
        tasks.append(ArmTask(arm, pol, models[side], IkController(models[side]),
                             sources=[ScheduledSwipes(pads, swipes),
                                      TouchpadCorrection(pads, models[side])]))
    loop = MultiArmLoop(tasks, clock=clock, config=LoopConfig(rate_hz=100.0))
    fns = [getattr(mod, name)
           for mod in (cycle_kernel, mapping_kernel, predict_kernel, safety_kernel, smoothing,
                       kernels)
           for name in dir(mod) if hasattr(getattr(mod, name), "signatures")]
    before = {f: len(f.signatures) for f in fns}
    res = loop.run()
    assert res.completed
    assert all(r.corrected.any() for r in res.arms.values())  # the touch path ran
    assert {f: len(f.signatures) for f in fns} == before


def test_a_non_finite_ik_step_is_a_counted_deceleration(models) -> None:
    """The loop's packed IK call reports a non-finite step like the reference's (here: an
    infinite null-space gain), and the loop then decelerates (zero IK velocity) and counts it,
    never sending a NaN."""
    clock = SimClock()
    arm = SimArm(SimArmConfig(side="right"), clock=clock, name="right_arm")
    arm.open()
    ik = IkController(models["right"])
    q0 = np.asarray(SimArmConfig(side="right").q0, dtype=float)
    pol = random_policy(np.random.default_rng(5), 2, models["right"].fk(q0), duration_s=0.2)
    loop = MultiArmLoop([ArmTask(arm, pol, models["right"], ik)], clock=clock,
                        config=LoopConfig(rate_hz=100.0))
    sent: list[np.ndarray] = []
    send = arm.send_velocity

    def record(dq, *a, **k):
        sent.append(np.array(dq, dtype=float))
        return send(dq, *a, **k)

    arm.send_velocity = record  # type: ignore[method-assign]
    ik.null_gain = np.inf  # z = -inf * s^3: not finite at any q off the joints' mid-range
    res = loop.run()
    assert res.completed
    n = res["right_arm"].safety_counts.get("ik_non_finite", 0)
    assert n >= len(res["right_arm"].taus)
    # zero IK velocity from rest: ruckig holds the arm still (to its own rounding)
    assert sent and all(np.isfinite(s).all() and np.abs(s).max() < 1e-9 for s in sent)


def test_the_one_call_correction_is_the_clamp_then_the_add(models) -> None:
    """``correction_add_kernel`` (the loop's touching path) gives exactly
    ``SafetySupervisor.clamp_correction`` then the in-place add of the correction, for
    increments inside the bounds, beyond either bound and with a NaN or inf; and the loop
    counts a clamp and a bad increment as the supervisor does."""
    from tpc_hw.control.predict_kernel import correction_add_kernel, pose_add_into
    from tpc_hw.control.safety import SafetySupervisor
    from tpc_hw.control.safety_kernel import CORRECTION_BAD, CORRECTION_CLAMPED

    sup = SafetySupervisor(models["right"].limits, 0.001)
    c = sup.config
    rng = np.random.default_rng(11)
    seen = set()
    for i in range(400):
        eps = rng.normal(0.0, (0.005, 0.02, 0.08)[i % 3], 7)
        if i % 17 == 0:
            eps[rng.integers(7)] = (np.nan, np.inf, -np.inf)[i % 3]
        target = rng.normal(size=7)
        target[3:] /= np.linalg.norm(target[3:])
        delta = rng.normal(0.0, 0.01, 7)
        want_eps, clamped = sup.clamp_correction(eps)
        want_delta = delta + want_eps
        want_target = target.copy()
        pose_add_into(want_target, want_eps, np.empty(7), want_target)
        out = np.empty(7)
        st = correction_add_kernel(eps, c.max_correction_m, c.max_correction_quat, delta,
                                   target, np.empty(7), out)
        assert np.array_equal(out, want_eps)
        assert np.array_equal(delta, want_delta)
        assert np.array_equal(target, want_target)
        bad = not np.isfinite(eps).all()
        assert st == (CORRECTION_BAD if bad else CORRECTION_CLAMPED if clamped else 0)
        seen.add(st)
    assert seen == {0, CORRECTION_CLAMPED, CORRECTION_BAD}


@pytest.mark.parametrize("kernel", [True, False])
def test_the_loop_counts_clamped_and_bad_corrections_on_either_path(models, kernel) -> None:
    from tpc_hw.control.sources import Nudge, ScriptedCorrection

    clock = SimClock()
    arm = SimArm(SimArmConfig(side="right"), clock=clock, name="right_arm")
    arm.open()
    q0 = np.asarray(SimArmConfig(side="right").q0, dtype=float)
    pol = random_policy(np.random.default_rng(6), 2, models["right"].fk(q0), duration_s=0.3)
    big = np.zeros(7)
    big[0] = 50.0  # m/s: every cycle's increment is beyond the 2 cm bound
    src = ScriptedCorrection([Nudge(0.05, 0.1, tuple(big))])
    loop = MultiArmLoop([ArmTask(arm, pol, models["right"], IkController(models["right"]),
                                 sources=[src])], clock=clock, config=LoopConfig(rate_hz=100.0))
    loop.lanes[0].use_kernel = kernel
    res = loop.run()["right_arm"]
    assert res.completed
    n = int(res.corrected.sum())
    assert n >= 5
    assert res.safety_counts.get("correction_clamp", 0) == n
    assert np.all(np.abs(np.diff(res.deltas[:, 0])) <= 0.02 + 1e-12)  # each one bounded
