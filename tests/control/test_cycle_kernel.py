"""The fused per-arm calls give the separate calls' numbers, and the loop's commands with them
are the commands without them, bit for bit.

- :func:`~tpc_hw.control.cycle_kernel.front_kernel` (the kinematics pass and the prediction)
  against the two compiled calls it replaces (exactly) and against pinocchio and the numpy
  prediction (``ArmModel`` with ``use_kernel = False``, ``_Lane.predict_reference``; 1e-12),
  on random joints, policies, corrections, with delta_lambda on and off and a policy in the
  other hand's frame;
- :func:`~tpc_hw.control.cycle_kernel.ik_clip_kernel` against the packed IK step and the
  smoother's clip (exactly) and the IK's numpy reference (``use_kernel = False``; 1e-12);
- a two-arm run with scripted touches on both arms sends the same commands with the fused
  calls as with the separate ones (``fusable`` forced off), and takes the fused calls;
- the safety stage's ``limit_loop`` is ``limit`` (command, what limited it, the counts);
- the scheduler's stage times from stamps follow ``mark``/``skip`` (a skipped or unreached
  stage is 0, its time goes to the next stage run).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.control.test_predict_kernel import make_loop, random_policy
from tpc_hw.clock import SimClock
from tpc_hw.control.cycle_kernel import (
    ik_clip_kernel,
    lane_buffer,
    lane_views,
)
from tpc_hw.control.loop import ArmTask, MultiArmLoop, _Lane
from tpc_hw.control.predict_kernel import OK as PREDICT_OK
from tpc_hw.control.predict_kernel import predict_kernel
from tpc_hw.control.safety import SafetySupervisor
from tpc_hw.control.scheduler import _stage_times
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.smoothing import JointSmoother, clip_velocity_kernel
from tpc_hw.robot import kernels
from tpc_hw.robot.ik import COUPLED_C, IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.robot.kinematics_kernel import chain_pass_pose
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig

TOL = 1e-12


@pytest.fixture(scope="module")
def models() -> dict[str, ArmModel]:
    return {"right": ArmModel("right"), "left": ArmModel("left")}


def _q(rng: np.random.Generator, model: ArmModel) -> np.ndarray:
    lo = np.asarray(model.limits.q_min, dtype=float)
    hi = np.asarray(model.limits.q_max, dtype=float)
    return np.ascontiguousarray(rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo)))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), follows_mean=st.booleans(),
       lambda_max=st.sampled_from([1e-3, 2.0, 1e3]))
def test_the_front_kernel_is_the_pass_and_the_prediction(models, seed, follows_mean,
                                                         lambda_max) -> None:
    rng = np.random.default_rng(seed)
    policies = {s: random_policy(rng, 3, models[s].fk(_q(rng, models[s])))
                for s in ("right", "left")}
    loop = make_loop(models, policies, follows_mean, lambda_max)
    for i, lane in enumerate(loop.lanes):
        assert lane.fusable(loop.lanes[:i])
        lane.fused = True
    j = int(rng.integers(0, 101))
    qs = [_q(rng, models[s]) for s in ("right", "left")]
    deltas = [0.01 * rng.normal(size=7) for _ in qs]
    # the fused call, lane by lane (the reference hand first, as the loop runs it)
    fused = []
    for lane, q, d in zip(loop.lanes, qs, deltas, strict=True):
        lane.q, lane.delta = q.copy(), d.copy()
        assert lane.front(j, lambda_max)
        fused.append((lane._buf.copy(), lane.pose_now.copy(), lane.target.copy()))
    # the two compiled calls it replaces, on buffers of their own: the same bits
    ref_pose = ref_R = None
    for lane, q, d, (buf, _, _) in zip(loop.lanes, qs, deltas, fused, strict=True):
        v = lane_views(lane_buffer(7), 7)
        chain_pass_pose(lane.chain, q, v["p"], v["R"], v["J"], v["R_w"], v["pose"])
        has_ref = lane.ref is not None
        si = lane.sigma_inv[j] if lane.dl is not None else np.eye(7)
        assert predict_kernel(
            v["pose"], lane.table[0][j], si, lane.dl is not None, d, float(lambda_max),
            has_ref, ref_pose if has_ref else np.zeros(7), ref_R if has_ref else np.eye(3),
            np.zeros(4), v["work"], v["target"]) == PREDICT_OK
        for name in ("p", "R", "R_w", "J", "pose", "target"):
            got = lane_views(buf, 7)[name]
            assert np.array_equal(got, v[name]), name
        ref_pose, ref_R = v["pose"].copy(), v["R"].copy()
    # pinocchio and the numpy prediction
    for lane in loop.lanes:
        lane.use_kernel = False
        lane.model.use_kernel = False
    try:
        for lane, q, d in zip(loop.lanes, qs, deltas, strict=True):
            lane.q, lane.delta = q.copy(), d.copy()
            lane.kinematics()
        for lane, (_, pose, target) in zip(loop.lanes, fused, strict=True):
            lane.predict(j, j * 0.01, lambda_max)
            assert np.max(np.abs(lane.pose_now - pose)) < TOL
            assert np.max(np.abs(lane.target - target)) < TOL
    finally:
        for lane in loop.lanes:
            lane.model.use_kernel = True


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([0.02, 0.3, 1.0]))
def test_the_ik_clip_kernel_is_the_ik_step_and_the_clip(models, seed, scale) -> None:
    rng = np.random.default_rng(seed)
    model = models["right"]
    ik = IkController(model)
    q = _q(rng, model)
    buf = lane_buffer(7)
    v = lane_views(buf, 7)
    chain = np.ascontiguousarray(model.chain, dtype=float)
    chain_pass_pose(chain, q, v["p"], v["R"], v["J"], v["R_w"], v["pose"])
    v["target"][:] = v["pose"]
    v["target"][:3] += rng.normal(0.0, 0.02, 3)
    v["target"][3:] += rng.normal(0.0, 0.02, 4)
    v["target"][3:] /= np.linalg.norm(v["target"][3:])
    sm = JointSmoother(model.limits, 0.001, scale=scale)
    dq, e, vt = np.zeros(7), np.zeros(6), np.full(7, 7.0)
    st_f = ik_clip_kernel(q, buf, 0.001, ik._params, np.ascontiguousarray(COUPLED_C), dq, e,
                          sm._vmax, vt)
    dq2, e2, vt2 = np.zeros(7), np.zeros(6), np.full(7, 7.0)
    st_s = kernels.ik_step_kernel(q, v["p"], v["R"], v["J"], v["target"], 0.001, ik._params,
                                  np.ascontiguousarray(COUPLED_C), dq2, e2)
    assert st_f == st_s
    assert np.array_equal(dq, dq2) and np.array_equal(e, e2)
    if st_s == kernels.OK:
        assert clip_velocity_kernel(dq2, sm._vmax, vt2)
        assert np.array_equal(vt, vt2)
        ik.use_kernel = False  # the numpy reference
        ref = ik.velocity_at(q, v["p"], v["R"], v["J"], v["target"], 0.001)
        assert np.max(np.abs(ref - dq)) < TOL * max(1.0, float(np.abs(ref).max()))
    else:
        assert np.array_equal(vt, np.full(7, 7.0))  # not written


def _two_arm_run(models, fuse: bool) -> tuple[dict[str, np.ndarray], list[bool]]:
    from tpc_hw.control.mapping import TouchpadCorrection
    from tpc_hw.control.workflow import ScheduledSwipes, SwipeSpec
    from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig

    clock = SimClock()
    tasks, sent = [], {}
    for side in ("right", "left"):
        arm = SimArm(SimArmConfig(side=side), clock=clock, name=f"{side}_arm")
        pads = SimTouchpads(SimTouchpadsConfig(rate_hz=200.0), clock=clock, name=f"{side}_pads")
        arm.open()
        pads.open()
        log: list[np.ndarray] = []
        sent[arm.name] = log

        def record(dq, *a, _send=arm.send_velocity, _log=log, **k):
            _log.append(np.array(dq, dtype=float))
            return _send(dq, *a, **k)

        arm.send_velocity = record  # type: ignore[method-assign]
        q0 = np.asarray(SimArmConfig(side=side).q0, dtype=float)
        pol = random_policy(np.random.default_rng(3), 2, models[side].fk(q0), duration_s=0.6)
        swipes = [SwipeSpec(0, 0.0, -200.0, 0.1, 0.15), SwipeSpec(1, 150.0, 0.0, 0.3, 0.1)]
        tasks.append(ArmTask(arm, pol, models[side], IkController(models[side]),
                             sources=[ScheduledSwipes(pads, swipes),
                                      TouchpadCorrection(pads, models[side])],
                             relative_to="right_arm" if side == "left" else None))
    loop = MultiArmLoop(tasks, clock=clock, config=LoopConfig(rate_hz=200.0))
    if not fuse:
        for lane in loop.lanes:
            lane.fusable = lambda earlier: False  # type: ignore[method-assign]
    res = loop.run()
    assert res.completed
    assert all(r.corrected.any() for r in res.arms.values())  # the touch path ran
    return {k: np.array(v) for k, v in sent.items()}, [lane.fused for lane in loop.lanes]


def test_a_two_arm_run_sends_the_same_commands_with_the_fused_calls(models) -> None:
    fused, took = _two_arm_run(models, True)
    separate, took_sep = _two_arm_run(models, False)
    assert took == [True, True] and took_sep == [False, False]
    for name in fused:
        assert fused[name].shape == separate[name].shape and len(fused[name]) > 100
        assert np.array_equal(fused[name], separate[name]), name


def test_an_arm_before_its_reference_hand_takes_the_separate_calls(models) -> None:
    """The fused order runs arm by arm; an arm listed before the hand its policy lives on
    would see that hand's pose of the previous cycle, so the run keeps the separate calls
    (every pass, then every prediction)."""
    clock = SimClock()
    tasks = []
    for side in ("left", "right"):
        arm = SimArm(SimArmConfig(side=side), clock=clock, name=f"{side}_arm")
        arm.open()
        q0 = np.asarray(SimArmConfig(side=side).q0, dtype=float)
        pol = random_policy(np.random.default_rng(4), 2, models[side].fk(q0), duration_s=0.2)
        tasks.append(ArmTask(arm, pol, models[side], IkController(models[side]),
                             relative_to="right_arm" if side == "left" else None))
    loop = MultiArmLoop(tasks, clock=clock, config=LoopConfig(rate_hz=100.0))
    assert loop.run().completed
    assert [lane.fused for lane in loop.lanes] == [False, False]


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), touching=st.booleans(),
       speed=st.sampled_from([0.01, 0.5, 5.0]), hold=st.booleans())
def test_limit_loop_is_limit(models, seed, touching, speed, hold) -> None:
    rng = np.random.default_rng(seed)
    model = models["right"]
    a = SafetySupervisor(model.limits, 0.001)
    b = SafetySupervisor(model.limits, 0.001)
    if hold:
        a.hold("test", 0)
        b.hold("test", 0)
    q = _q(rng, model)
    dq = rng.normal(0.0, speed, 7)
    if seed % 7 == 0:
        dq[seed % 3] = np.nan
    dq_prev = rng.normal(0.0, speed, 7)
    ddq_prev = rng.normal(0.0, 50 * speed, 7)
    Jv = np.ascontiguousarray(model.jacobian(q)[:3])
    ca = a.limit(q, dq, dq_prev, ddq_prev, touching=touching, jacobian_v=Jv)
    cb = b.limit_loop(q, dq, dq_prev, ddq_prev, touching, Jv)
    assert np.array_equal(ca.dq, cb.dq) and np.array_equal(ca.ddq, cb.ddq)
    assert ca.limited == cb.limited
    assert a.counts == b.counts


def test_stage_times_from_stamps_follow_mark_and_skip() -> None:
    # a full cycle; one whose 3rd stage was skipped; one that ended after its 1st stage
    log = np.array([[100, 110, 130, 160, 200],
                    [500, 505, 0, 540, 541],
                    [900, 950, 0, 0, 0]], dtype=np.int64)
    assert _stage_times(log).tolist() == [[10, 20, 30, 40], [5, 0, 35, 1], [50, 0, 0, 0]]
    assert _stage_times(log[:0]).shape == (0, 4)


def test_the_scheduler_records_marks_and_stamps_alike() -> None:
    from tpc_hw.control.scheduler import CycleScheduler

    s = CycleScheduler(SimClock(), 1000.0, ("a", "b", "c"), 4, stage_cpu=True)
    s.start()
    s.wait()
    s.mark()
    s.skip()
    s.mark()
    s.end_cycle()
    s.wait()
    s.stamps[1] = s.stamps[0] + 7  # a loop body's own stamp
    s.end_cycle()
    st_ = s.stats()
    assert st_.stage_ns.shape == (2, 3) and st_.stage_cpu_ns.shape == (2, 3)
    assert st_.stage_ns[0, 1] == 0 and st_.stage_ns[0, 0] >= 0 and st_.stage_ns[0, 2] >= 0
    assert st_.stage_ns[1].tolist() == [7, 0, 0]
    assert (st_.stage_ns[0].sum() <= st_.compute_ns[0])


def test_the_lane_buffers_are_views_of_one_vector(models) -> None:
    clock = SimClock()
    arm = SimArm(SimArmConfig(side="right"), clock=clock, name="right_arm")
    q0 = np.asarray(SimArmConfig(side="right").q0, dtype=float)
    pol = random_policy(np.random.default_rng(2), 2, models["right"].fk(q0), duration_s=0.2)
    lane = _Lane(ArmTask(arm, pol, models["right"], IkController(models["right"])), 0.01,
                 LoopConfig(rate_hz=100.0))
    for a in (lane._p, lane._R, lane._J, lane._R_w, lane._pose_buf, lane._target_buf,
              lane._work, lane._Jv):
        assert a.base is lane._buf or a.base is lane._buf.base or np.shares_memory(a, lane._buf)
        assert a.flags.c_contiguous
