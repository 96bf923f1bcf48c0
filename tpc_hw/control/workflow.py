"""The TPC workflow on any rig: teach, execute with corrections; used by the CLI commands.

- :func:`teach`: N-pose calibration, then teleoperated demonstrations recorded as (T, 8) rows
  ``[tau, x, y, z, qw, qx, qy, qz]`` (root frame). On a simulated IMU
  (a device with ``set_trajectory``) the teacher is scripted: a reaching motion varied per
  demonstration (:func:`scripted_reach`); on a real IMU the teacher moves.
- :func:`execute`: one execution of a policy through :class:`~tpc_hw.control.loop.TpcLoop` with
  the rig's touchpads as correction source, optional scripted swipes on simulated touchpads,
  and refinement or reuse of the policy.
- :func:`execute_bimanual`: both arms at once in one :class:`~tpc_hw.control.loop.MultiArmLoop`,
  each arm corrected by the touchpads mounted on it (rig key ``[devices.NAME] mounted_on``), a
  policy optionally in the other hand's frame.

Both take an opened :class:`~tpc_hw.control.rig_session.RigSession` and build the kinematics
(``tpc_hw.robot``) for the chosen arm.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from tpc_hw.control.loop import ArmTask, LoopResult, MultiArmLoop, MultiArmResult, TpcLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.rig_session import RigSession
from tpc_hw.control.teleop import TeleopLoop, TeleopResult
from tpc_hw.errors import ConfigError

Side = Literal["right", "left"]

# A reaching motion of the human arm (ANGLE_NAMES order, rad): from a rest pose in front of the
# body to an object at chest height; demonstrations differ by a few degrees (teacher variability).
_REST = np.radians([20.0, 15.0, 0.0, 40.0, 0.0, 0.0, 0.0])
_REACH = np.radians([55.0, 25.0, 10.0, 65.0, 10.0, 10.0, 5.0])


def scripted_reach(i: int, duration_s: float, seed: int = 0) -> Callable[[float], np.ndarray]:
    """Human arm angles ``t_s -> (7,) rad`` for demonstration ``i``: rest -> reach, smooth
    (minimum-jerk profile) over 80 % of ``duration_s``, then held."""
    rng = np.random.default_rng([seed, i])
    goal = _REACH + np.radians(rng.normal(0.0, 3.0, 7))
    t_move = 0.8 * duration_s

    def fn(t: float) -> np.ndarray:
        s = min(max(t / t_move, 0.0), 1.0)
        s = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
        return _REST + (goal - _REST) * s

    return fn


def _model(arm: Any) -> Any:
    """The arm's kinematics: its own robot model and limits (the ones IK and safety share)."""
    from tpc_hw.robot.models import arm_model_for

    return arm_model_for(arm)


def teach(
    session: RigSession,
    *,
    side: Side = "right",
    n_demos: int = 1,
    duration_s: float = 4.0,
    rest_s: float = 1.0,
    seed: int = 0,
    npose_wait_s: float = 3.0,
    on_event: Callable[[str], None] = print,
    on_loop: Callable[[Any], Any] | None = None,
) -> list[TeleopResult]:
    """Record ``n_demos`` teleoperated demonstrations of ``duration_s`` seconds each.

    The N-pose calibration is taken ``npose_wait_s`` after the prompt (no wait for a scripted,
    simulated teacher). Before each demonstration the teacher holds the rest pose for
    ``rest_s`` (not recorded) so every one starts from the same place. Returns the results
    (``.demonstration`` (T, 8)).
    """
    imu = session.require("imu")
    arm = session.arm(side)
    cfg = replace(session.control.teleop, side=side)
    scripted = hasattr(imu, "set_trajectory") and hasattr(imu, "set_angles")
    loop = TeleopLoop(
        imu, arm, model=_model(arm), clock=session.clock, config=cfg, safety=session.control.safety
    )
    if on_loop is not None:  # an observer (the lab view) sees the loop before it runs
        on_loop(loop)
    if scripted:
        imu.set_angles(np.zeros(7))
    on_event("calibration: hold the N-pose (arms hanging, palms on the thighs, thumbs forward)")
    if not scripted and npose_wait_s > 0:
        session.clock.sleep_until(session.clock.now_ns() + round(npose_wait_s * 1e9))
    loop.calibrate()
    out: list[TeleopResult] = []
    for i in range(n_demos):
        if scripted:
            imu.set_angles(_REST)
        on_event(f"demonstration {i + 1}/{n_demos}: go to the rest pose")
        loop.run(rest_s)
        if scripted:
            imu.set_trajectory(scripted_reach(i, duration_s, seed))
        on_event(f"demonstration {i + 1}/{n_demos}: recording {duration_s:g} s")
        res = loop.run(duration_s)
        if not res.completed:
            on_event(f"demonstration {i + 1} stopped: {res.aborted}")
        out.append(res)
    return out


@dataclass(frozen=True)
class SwipeSpec:
    """A scripted swipe on simulated touchpads: pad 0..4, px/s, start and duration in s."""

    pad: int
    du_px_s: float
    dv_px_s: float
    start_s: float
    duration_s: float

    @classmethod
    def parse(cls, text: str) -> SwipeSpec:
        """``"PAD:DU:DV:START:DURATION"`` e.g. ``"0:0:-300:1.0:0.5"``."""
        parts = text.split(":")
        try:
            if len(parts) != 5:
                raise ValueError
            pad = int(parts[0])
            du, dv, start, dur = (float(p) for p in parts[1:])
        except ValueError:
            raise ConfigError(
                f"swipe {text!r}: expected PAD:DU:DV:START:DURATION (pad 0..4, px/s, s, s)"
            ) from None
        if not 0 <= pad <= 4 or start < 0 or dur <= 0:
            raise ConfigError(f"swipe {text!r}: pad must be 0..4, start >= 0 and duration > 0")
        return cls(pad, du, dv, start, dur)


class ScheduledSwipes:
    """A do-nothing correction source that starts scripted swipes on simulated touchpads at
    their times (the touchpad source reads the result like any teacher's touch)."""

    touching = False

    def __init__(self, pads: Any, swipes: Sequence[SwipeSpec]) -> None:
        if swipes and not hasattr(pads, "swipe"):
            raise ConfigError("scripted swipes need simulated touchpads (backend sim.touchpads)")
        self.pads = pads
        self.pending = sorted(swipes, key=lambda s: s.start_s)
        self._t0: int | None = None

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> None:
        if self._t0 is None:
            self._t0 = t_ns
        t = (t_ns - self._t0) * 1e-9
        while self.pending and self.pending[0].start_s <= t + 1e-9:
            s = self.pending.pop(0)
            self.pads.swipe(s.pad, s.du_px_s, s.dv_px_s, s.duration_s)
        return None


def execute(
    session: RigSession,
    policy: Any,
    dataset: Any = None,
    *,
    mode: Literal["refine", "reuse"] = "refine",
    side: Side | None = None,
    swipes: Sequence[SwipeSpec] = (),
    pause_while_correcting: bool | None = None,
    rate_hz: float | None = None,
    on_loop: Callable[[Any], Any] | None = None,
) -> LoopResult:
    """Run ``policy`` once on the rig with touch corrections; adapt it if ``dataset`` is given.

    ``side`` defaults to the policy's arm. Reuse runs with delta_lambda off (002 Sec 2.4.2).
    """
    from tpc_hw.robot.ik import IkController

    side = side or getattr(policy, "arm", "right")
    arm = session.arm(side)
    model = _model(arm)
    cfg = replace(session.control.loop, mode=mode)
    if pause_while_correcting is not None:
        cfg = replace(cfg, pause_while_correcting=pause_while_correcting)
    if rate_hz is not None:
        cfg = replace(cfg, rate_hz=float(rate_hz))
    sources: list[Any] = []
    pads = pads_for(session, [session.name_of(arm)]).get(session.name_of(arm))
    if pads is not None:
        if swipes:
            sources.append(ScheduledSwipes(pads, swipes))
        sources.append(TouchpadCorrection(pads, model, session.control.touchpads))
    elif swipes:
        raise ConfigError(
            f"--swipe given but the rig has no touchpads mounted on {session.name_of(arm)}",
            source=session.rig.source,
        )
    loop = TpcLoop(
        arm,
        policy,
        model=model,
        ik=IkController(model),
        sources=sources,
        clock=session.clock,
        config=cfg,
        safety=session.control.safety,
        **ft_for(session, arm),
    )
    if on_loop is not None:  # an observer (the lab view) sees the loop before it runs
        on_loop(loop)
    return loop.run(dataset)


def ft_for(session: RigSession, arm: Any) -> dict[str, Any]:
    """The loop's force/torque guard for ``arm``: ``{"ft": sensor, "ft_guard": guard (limits
    from ``[control.ft]``), "ft_load": gravity model}``
    for the FT sensor the rig mounts on it (``[devices.NAME] mounted_on``), else ``{}``.

    Only an explicit ``mounted_on`` arms the guard: a sensor that says only its side may sit
    on an arm the loop does not drive. The load model is the arm's robot model's.
    """
    name = session.name_of(arm)
    for ft_name, ft in session.by_protocol("ft").items():
        if session.mounted_on(ft_name) == name:
            from tpc_hw.control.ft_guard import FtGuard
            from tpc_hw.robot.ft_load import FtLoadModel
            from tpc_hw.robot.models import device_model, device_side

            return {"ft": ft, "ft_guard": FtGuard(session.control.ft),
                    "ft_load": FtLoadModel(device_side(arm), robot=device_model(arm).urdf_robot)}
    return {}


def pads_for(session: RigSession, arms: Sequence[str]) -> dict[str, Any]:
    """The opened touchpads of each arm in ``arms`` (rig names), by ``mounted_on``.

    One arm: touchpads mounted on it, or on no arm, are its. Several arms in one loop: every
    touchpad must say which arm it is on (ConfigError naming the file and key otherwise).
    """
    out: dict[str, Any] = {}
    for name, dev in session.by_protocol("touchpads").items():
        on = session.mounted_on(name)
        if on is None:
            if len(arms) > 1:
                raise ConfigError(
                    f"touchpads {name!r} are mounted on no arm; with {len(arms)} arms in one "
                    f"loop say which: mounted_on = one of {', '.join(map(repr, arms))}",
                    source=session.rig.source,
                    key=f"devices.{name}.mounted_on",
                )
            on = arms[0]
        if on in arms:
            out.setdefault(on, dev)
    return out


def execute_bimanual(
    session: RigSession,
    policies: Mapping[Side, Any],
    *,
    relative: Mapping[Side, Side] | None = None,
    mode: Literal["refine", "reuse"] = "refine",
    swipes: Mapping[Side, Sequence[SwipeSpec]] | None = None,
    rate_hz: float | None = None,
    on_loop: Callable[[Any], Any] | None = None,
) -> MultiArmResult:
    """Run a policy on each arm of ``policies`` at once in one loop, no adaptation.

    ``relative``: e.g. ``{"left": "right"}``: the left policy is in the right hand's frame,
    placed every cycle on its measured pose. ``swipes``: scripted swipes per side, played on
    the simulated touchpads mounted on that arm. ``on_loop`` sees the loop before it runs.
    """
    from tpc_hw.robot.ik import IkController

    relative = dict(relative or {})
    swipes = dict(swipes or {})
    for side, ref in relative.items():
        if side not in policies or ref not in policies or ref == side:
            raise ConfigError(
                f"relative {side} -> {ref}: both must be other arms given a policy "
                f"(have: {', '.join(policies)})"
            )
    cfg = replace(session.control.loop, mode=mode)
    if rate_hz is not None:
        cfg = replace(cfg, rate_hz=float(rate_hz))
    arms = {side: session.arm(side) for side in policies}
    names = {side: session.name_of(a) for side, a in arms.items()}
    pads = pads_for(session, list(names.values()))
    tasks = []
    for side, policy in policies.items():
        model = _model(arms[side])
        sources: list[Any] = []
        pad = pads.get(names[side])
        if swipes.get(side):
            if pad is None:
                raise ConfigError(
                    f"swipes for the {side} arm but no touchpads are mounted on {names[side]}",
                    source=session.rig.source,
                )
            sources.append(ScheduledSwipes(pad, swipes[side]))
        if pad is not None:
            sources.append(TouchpadCorrection(pad, model, session.control.touchpads))
        ref = relative.get(side)
        tasks.append(
            ArmTask(
                arms[side], policy, model, IkController(model), sources,
                session.control.safety, relative_to=names[ref] if ref else None,
                **ft_for(session, arms[side]),
            )
        )
    loop = MultiArmLoop(tasks, clock=session.clock, config=cfg)
    if on_loop is not None:  # an observer (the lab view) sees the loop before it runs
        on_loop(loop)
    return loop.run()
