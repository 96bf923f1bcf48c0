"""One set of limits, the arm device's: IK, safety, the TPC loop and teleop all respect it.

The device here is a simulated iCub arm whose peer reports narrower limits than the iCub v2.5
defaults (as a real control board reporting its own ``llim``/``vlim`` does): its mechanics still
allow the default range, so anything the controllers plan beyond the reported limits shows up
in the measured joints.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.safety import SafetySupervisor
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.teleop import TeleopLoop
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.robot.models import arm_model_for
from tpc_hw.samples import JointLimits
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
from tpc_hw.teleop import Retargeting

ELBOW, SH_PITCH = 3, 0
Q_START = np.radians([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])
Q_GOAL = np.radians([-70.0, 30.0, 0.0, 95.0, 0.0, 0.0, 0.0])  # beyond the peer's limits


def peer_limits() -> JointLimits:
    base = SimArm(SimArmConfig(side="right")).limits
    q_min, q_max = base.q_min.copy(), base.q_max.copy()
    q_min[SH_PITCH] = np.radians(-50.0)
    q_max[ELBOW] = np.radians(60.0)
    return dataclasses.replace(
        base, q_min=q_min, q_max=q_max, dq_max=np.radians(np.full(7, 60.0)),
        sources=("q: the peer's llim", "dq: the peer's vlim", *base.sources[2:]),
    )


class PeerLimitedArm(SimArm):
    """A sim arm reporting the peer's (narrower) limits; records every joint reading."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._peer = peer_limits()
        self.seen: list[np.ndarray] = []

    @property
    def limits(self) -> JointLimits:
        return self._peer

    def read_latest(self, max_age_s: float):
        s = super().read_latest(max_age_s)
        self.seen.append(np.array(s.q))
        return s


class JointLinePolicy:
    """Mean hand pose along the FK of a joint-space line from Q_START to Q_GOAL."""

    def __init__(self, model: ArmModel, duration_s: float = 2.0) -> None:
        self.model, self.duration_s = model, duration_s
        self.sigma = np.eye(7) * 1e-4

    def predict(self, tau: float):
        s = min(max(tau / self.duration_s, 0.0), 1.0)
        return self.model.fk(Q_START + s * (Q_GOAL - Q_START)), self.sigma

    def predict_batch(self, taus):
        out = [self.predict(t) for t in taus]
        return np.array([m for m, _ in out]), np.array([s for _, s in out])


def zero_delta_lambda(mu, sigma, z, lambda_max):
    return np.zeros(7)


def _arm(clock):
    arm = PeerLimitedArm(SimArmConfig(side="right", q0=tuple(Q_START)), clock=clock, name="arm")
    arm.open()
    return arm


def _ik_path(ik: IkController, model: ArmModel, steps: int = 400, dt: float = 0.01):
    q, target, path = Q_START.copy(), model.fk(Q_GOAL), []
    for _ in range(steps):
        q = q + ik.velocity(q, target, dt) * dt
        path.append(q)
    return np.array(path)


def test_the_arm_model_carries_the_devices_limits_with_their_sources() -> None:
    arm = _arm(SimClock())
    model = arm_model_for(arm)
    assert model.limits is arm.limits and model.limits.sources[0] == "q: the peer's llim"
    assert model.robot == "iCubGazeboV2_5" and model.side == "right"


def test_ik_never_plans_beyond_the_devices_limits() -> None:
    arm = _arm(SimClock())
    lim = arm.limits
    model = arm_model_for(arm)
    path = _ik_path(IkController(model), model)
    assert np.all(path >= lim.q_min - 1e-9) and np.all(path <= lim.q_max + 1e-9)
    assert path[:, ELBOW].max() > np.radians(55.0)  # it did push towards the limit
    sol = IkController(model).solve(Q_START, model.fk(Q_GOAL)).q  # the position solver too
    assert np.all(sol >= lim.q_min) and np.all(sol <= lim.q_max) and not np.allclose(sol, Q_GOAL)
    # the model's default limits would have planned through them
    wide = ArmModel("right")
    assert _ik_path(IkController(wide), wide)[:, ELBOW].max() > lim.q_max[ELBOW] + 0.05


def test_safety_clamps_with_the_devices_limits() -> None:
    arm = _arm(SimClock())
    sup = SafetySupervisor(arm.limits, 0.01)
    q = sup.clip_position(Q_GOAL)
    assert q[ELBOW] <= arm.limits.q_max[ELBOW] and q[SH_PITCH] >= arm.limits.q_min[SH_PITCH]


def test_the_tpc_loop_keeps_the_arm_inside_the_devices_limits() -> None:
    clock = SimClock()
    arm = _arm(clock)
    model = arm_model_for(arm)
    loop = TpcLoop(
        arm, JointLinePolicy(model), model=model, ik=IkController(model), clock=clock,
        config=LoopConfig(settle_s=1.0), delta_lambda=zero_delta_lambda,
    )
    assert loop.safety.limits is arm.limits and loop.smoother.limits is arm.limits
    res = loop.run()
    assert res.aborted is None
    seen = np.array(arm.seen)
    lim = arm.limits
    tol = 1e-3  # sensor noise and quantisation of the sim encoder (rad)
    assert np.all(seen >= lim.q_min - tol) and np.all(seen <= lim.q_max + tol)
    assert seen[:, ELBOW].max() > np.radians(55.0)
    assert np.abs(np.diff(seen, axis=0)).max() / loop.dt_s <= lim.dq_max.max() + 0.05
    arm.close()


def test_the_loops_refuse_kinematics_built_on_other_limits() -> None:
    clock = SimClock()
    arm = _arm(clock)
    wide = ArmModel("right")
    with pytest.raises(ValueError, match="arm_model_for"):
        TpcLoop(arm, JointLinePolicy(wide), model=wide, ik=IkController(wide), clock=clock)
    with pytest.raises(ValueError, match="arm_model_for"):
        TeleopLoop(object(), arm, model=wide, clock=clock)
    arm.close()


def test_teleop_retargeting_clamps_to_the_devices_limits() -> None:
    arm = _arm(SimClock())
    rt = Retargeting.for_arm(arm, margin_rad=0.0)
    assert rt.limits is arm.limits
    q = rt.clamp(Q_GOAL)
    assert q[ELBOW] == arm.limits.q_max[ELBOW] and q[SH_PITCH] == arm.limits.q_min[SH_PITCH]
    with pytest.raises(ValueError, match="joints"):
        Retargeting("right", limits=dataclasses.replace(
            arm.limits, names=arm.limits.names[:6], q_min=arm.limits.q_min[:6]))


def test_the_execute_workflow_plans_with_the_devices_limits(tmp_path, monkeypatch) -> None:
    from tpc_hw import registry
    from tpc_hw.control.rig_session import RigSession
    from tpc_hw.control.workflow import execute

    monkeypatch.setitem(registry._extra, "test.peer_arm", PeerLimitedArm)
    rig = tmp_path / "peer.toml"
    rig.write_text(
        '[rig]\nname = "peer"\nclock = "sim"\n\n[devices.right_arm]\nbackend = "test.peer_arm"\n'
        f"side = \"right\"\nq0 = [{', '.join(repr(float(v)) for v in Q_START)}]\n"
    )
    session = RigSession.open(rig)
    try:
        arm = session.arm("right")
        policy = JointLinePolicy(arm_model_for(arm))
        policy.arm = "right"
        loops = []
        res = execute(session, policy, on_loop=loops.append)
        (loop,) = loops
        assert loop.ik.model.limits is arm.limits and loop.safety.limits is arm.limits
        assert res.aborted is None
        seen = np.array(arm.seen)
        assert np.all(seen <= arm.limits.q_max + 1e-3) and np.all(seen >= arm.limits.q_min - 1e-3)
        assert seen[:, ELBOW].max() > np.radians(55.0)
    finally:
        session.close()
