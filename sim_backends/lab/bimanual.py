"""(d) The bimanual ball-into-basket task and its reuse for a cylinder (002 Sec 3.5, Figs 3.7-3.8).

The right hand carries the basket; its policy is in the root frame. The left hand carries the
object; its policy is expressed in the frame of the right hand (the basket), so the object is
placed relative to wherever the basket goes. The teacher demonstrates each arm separately
(teleoperating both at once degrades demonstrations, 002 footnote 4), demonstration i of the
left arm being paired with demonstration i of the right one.

Executions run both arms at once in one TPC loop (:func:`both_arms`,
:class:`~tpc_hw.control.loop.MultiArmLoop`): the left policy's prediction is brought to the
root frame every cycle with the right hand's *measured* pose, and the teacher corrects either
arm during the same execution, each on the touchpads mounted on it. Reuse for the cylinder: the
left arm executes the ball policy while the teacher guides it by touch to the cylinder pose
above the basket; the accumulated correction, resolved in the right-hand frame of each cycle,
shifts the relative dataset (tpc.reuse).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tpc_hw.config import DeviceSpec, build_device
from tpc_hw.control.loop import ArmTask, MultiArmLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.settings import LoopConfig
from tpc_hw.policy import metrics, tpc
from tpc_hw.policy.dataset import Dataset, Source, mean_quaternion
from tpc_hw.policy.frames import (
    dataset_relative_to,
    pose_from_frame,
    prediction_to_root,
)
from tpc_hw.sim_backends.lab import report as rp
from tpc_hw.sim_backends.lab.experiments import K_RANGE, Progress, Record, Scale, validated
from tpc_hw.sim_backends.lab.session import (
    PAUSE_WHILE_CORRECTING,
    Q_HOME,
    Lab,
    LabError,
    TeacherInTheLoop,
)
from tpc_hw.sim_backends.lab.stats import summarize
from tpc_hw.sim_backends.lab.teacher import SimTeacher, TouchCorrector, pose_error6
from tpc_hw.sim_backends.lab.world import BASKET, DROP_BALL, DROP_CYLINDER, RelativeTask
from tpc_hw.sim_backends.touchpads import SimTouchpadsConfig


class RelativePolicy:
    """A left-hand policy in the right-hand frame, seen in the root frame along a right-hand
    trajectory ``right`` ((T, 8) rows [tau, pose], interpolated in tau)."""

    def __init__(self, policy: Any, right: np.ndarray) -> None:
        self.policy = policy
        self.right = np.asarray(right, dtype=float)
        self.duration_s = float(policy.duration_s)

    def right_pose(self, tau: float) -> np.ndarray:
        return _interp_pose(self.right, tau)

    def predict(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        mu, sigma = self.policy.predict(tau)
        mu, sigma = prediction_to_root(mu, sigma, self.right_pose(tau))
        if mu[3] < 0:  # the hemisphere of the arm's forward kinematics (qw >= 0)
            flip = np.r_[np.ones(3), -np.ones(4)]
            mu, sigma = mu * flip, sigma * np.outer(flip, flip)
        return mu, sigma

    def predict_batch(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = [self.predict(float(t)) for t in taus]
        return np.array([m for m, _ in out]), np.array([s for _, s in out])


def _success_rel(task: RelativeTask, policy: Any) -> float:
    S = metrics.test_set_S(policy)
    return float(np.mean([task.success(p) for p in S]))


def _hemisphere(data: Dataset) -> np.ndarray:
    return mean_quaternion(data.points[:, 4:])


def _interp_pose(traj: np.ndarray, tau: float) -> np.ndarray:
    p = np.array([np.interp(tau, traj[:, 0], traj[:, c]) for c in range(1, 8)])
    p[3:] /= np.linalg.norm(p[3:])
    return p


@dataclass
class BimanualRun:
    """One execution of both arms in one loop: each arm's loop result, the teacher's swipes on
    each arm's touchpads, and where the left hand was meant to end (7,) (root)."""

    right: Any
    left: Any
    swipes: dict[str, int]
    aim_left: np.ndarray
    corrector_left: Any
    planned_right_end: np.ndarray
    """(7,) where the right hand's policy mean ends (root): the basket's planned place."""


@dataclass(eq=False)
class _AimAtBasket:
    """The teacher looks at the basket in the right hand while guiding the left: before each
    look, the left corrector's aim is the drop pose above where the teacher expects the basket
    to end, i.e. the right hand's measured pose carried by the rest of the right motion (the
    right corrector's :meth:`~TouchCorrector.expected_final`). Aiming at the basket's present
    place while it still travels would make the teacher push the left hand the wrong way."""

    inner: Any  # the left arm's CorrectionSource
    corrector: Any  # the left corrector, whose aim is set here
    right: Any  # the right arm's corrector
    loop_ref: dict  # {"loop": the MultiArmLoop} once it exists
    goal: np.ndarray  # (7,) the drop pose in the basket's frame
    right_arm: str
    _t0: int | None = field(default=None, init=False)

    @property
    def touching(self) -> bool:
        return bool(self.inner.touching)

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        if self._t0 is None:
            self._t0 = t_ns
        t = (t_ns - self._t0) * 1e-9
        now = self.loop_ref["loop"].measured_pose(self.right_arm)
        basket_end = self.right.expected_final(self.right.phase(t), now)
        self.corrector.aim = pose_from_frame(self.goal, basket_end)
        return self.inner.correction(t_ns, q, pose)


LEFT_PADS = "touchpads_left"


class _EitherTouched:
    """A mapping as the teacher sees it in one loop: the robot waits while *either* arm is
    touched (one task), so the teacher's sense of the motion's phase counts both."""

    def __init__(self, own: Any, mappings: list[Any]) -> None:
        self._own = own
        self._all = mappings

    @property
    def touching(self) -> bool:
        return any(bool(m.touching) for m in self._all)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._own, name)


def _touchpads(lab: Lab, right_arm: str, left_arm: str) -> tuple[Any, Any]:
    """The touchpads on the right arm (the rig's) and on the left arm: the default rig has one
    set; (d) mounts a second, as a rig entry ``[devices.touchpads_left] backend =
    "sim.touchpads", mounted_on = "left_arm"`` would (opened here on the lab's clock)."""
    pads = lab.session.by_protocol("touchpads")
    right = next((d for n, d in pads.items() if lab.session.mounted_on(n) in (None, right_arm)),
                 None)
    left = next((d for n, d in pads.items() if lab.session.mounted_on(n) == left_arm), None)
    if left is None:
        left = lab.session.devices.get(LEFT_PADS)
    if left is None:
        spec = DeviceSpec(LEFT_PADS, "sim.touchpads", "touchpads", SimTouchpadsConfig(), left_arm)
        left = build_device(spec, lab.clock, seed=lab.session.rig.meta.seed * 1000 + 99)
        left.open()
        lab.session.devices[LEFT_PADS] = left  # closed with the lab's session
    if right is None:
        raise LabError("the lab rig has no touchpads for the right arm")
    return right, left


def _planned(policy: Any, n: int = 80) -> np.ndarray:
    """(n, 8) rows [tau, mean pose] of a root-frame policy: the path the teacher expects."""
    taus = np.linspace(0.0, float(policy.duration_s), n)
    mus, _ = policy.predict_batch(taus)
    return np.column_stack([taus, mus])


BASKET_MOVE_M = np.array([0.0, 0.0, 0.03])
"""In the reuse execution the teacher also moves the basket (the right hand) 3 cm up by touch,
in the same execution as the left-hand guidance: the cylinder must follow the basket."""


def both_arms(
    lab: Lab, teacher: SimTeacher, p_right: Any, p_left: Any, mode: str,
    basket_move_m: np.ndarray | None = None,
) -> BimanualRun:
    """Both arms in one TPC loop: the right arm carries the basket (root-frame policy) while
    the left arm runs ``p_left`` in the right hand's frame, placed every cycle on the right
    hand's measured pose. The teacher corrects either arm during the same execution, each on
    the touchpads mounted on it: the right toward the basket pose, the left toward the cylinder
    drop pose above wherever the basket is now. ``basket_move_m`` (3,): the teacher wants the
    basket this far (root frame) from where it would guide it otherwise."""
    for side in ("right", "left"):
        lab.move_to(side, Q_HOME)
    names = {side: lab.session.name_of(lab.arm(side)) for side in ("right", "left")}
    pads_r, pads_l = _touchpads(lab, names["right"], names["left"])
    loop_ref: dict = {}
    duration = float(max(p_right.duration_s, p_left.duration_s))
    tasks, correctors, mappings = [], {}, []
    for side, policy, pads in (("right", p_right, pads_r), ("left", p_left, pads_l)):
        model = lab.models[side]
        pads.clear()
        mapping = TouchpadCorrection(pads, model, relative=True)
        mappings.append(mapping)
        if side == "right":
            aim = teacher.correction_aim(BASKET)
            if basket_move_m is not None:
                aim[:3] += basket_move_m
            seen, region = policy, BASKET.region
        else:
            planned_right = _planned(p_right)
            aim = pose_from_frame(DROP_CYLINDER.goal, planned_right[-1, 1:])
            seen, region = RelativePolicy(policy, planned_right), DROP_CYLINDER.region
        corrector = TouchCorrector(
            teacher, aim, pads, model, duration, _EitherTouched(mapping, mappings), seen, region,
            robot_waits=PAUSE_WHILE_CORRECTING,
        )
        source: Any = TeacherInTheLoop(corrector, mapping)
        if side == "left":
            source = _AimAtBasket(
                source, corrector, correctors["right"], loop_ref, DROP_CYLINDER.goal,
                names["right"],
            )
        correctors[side] = corrector
        tasks.append(ArmTask(
            lab.arm(side), policy, model, lab.iks[side], [source],
            relative_to=names["right"] if side == "left" else None,
        ))
    cfg = LoopConfig(mode=mode, settle_s=3.0, pause_while_correcting=PAUSE_WHILE_CORRECTING)
    loop = MultiArmLoop(tasks, clock=lab.clock, config=cfg)
    loop_ref["loop"] = loop
    lab.observe(loop)
    res = loop.run()
    for side in ("right", "left"):
        lab.arm(side).deactivate()
    if not res.completed:
        raise LabError(f"bimanual execution aborted: {res.aborted}")
    left = res[names["left"]]
    aim_left = pose_from_frame(DROP_CYLINDER.goal, left.frame_poses[-1])
    return BimanualRun(
        res[names["right"]], left, {s: c.swipes for s, c in correctors.items()}, aim_left,
        correctors["left"], planned_right[-1, 1:],
    )


ONE_LOOP = "one loop: "
"""Prefix of the rows about executing both arms in one loop (their own table)."""


def _log_run(rec: Record, run: BimanualRun) -> None:
    """Per execution of both arms: the teacher's swipes on each arm and whether both arms
    were corrected in that same execution (per-seed lists, merged over seeds)."""
    log = rec.extra.setdefault("_one_loop", {"right": [], "left": [], "both": []})
    log["right"].append(run.swipes["right"])
    log["left"].append(run.swipes["left"])
    log["both"].append(float(run.right.corrected.any() and run.left.corrected.any()))


def _close_log(rec: Record) -> None:
    log = rec.extra.pop("_one_loop", None)
    if not log:
        return
    rec.rows.setdefault(ONE_LOOP + "swipes on the right arm per execution", []).append(
        float(np.mean(log["right"])))
    rec.rows.setdefault(ONE_LOOP + "swipes on the left arm per execution", []).append(
        float(np.mean(log["left"])))
    rec.rows.setdefault(ONE_LOOP + "executions with both arms corrected (%)", []).append(
        100.0 * float(np.mean(log["both"])))


def demonstrated(lab: Lab, teacher: SimTeacher, scale: Scale, seed: int
                 ) -> tuple[Dataset, Dataset, Any, Any]:
    """4 demonstrations per arm (basket right, ball left, paired): the right dataset, the left
    one in the right hand's frame, and their policies."""
    ball_root = DROP_BALL.root_task()
    right_demos = [lab.demonstrate(teacher, BASKET, i) for i in range(4)]
    left_demos = [
        lab.demonstrate(teacher, ball_root, i, aim=pose_from_frame(DROP_BALL.goal, r[-1, 1:]))
        for i, r in enumerate(right_demos)
    ]
    d_right = Dataset.from_demonstrations(
        right_demos, source=Source(f"teacher{seed}", "teleoperation", "basket")
    )
    d_left = Dataset.from_demonstrations(
        left_demos, source=Source(f"teacher{seed}", "teleoperation", "drop_ball"), arm="left"
    )
    d_rel = dataset_relative_to(d_left, d_right)
    p_right = tpc.derive(d_right, K_RANGE, seed=seed, covariance=scale.covariance)
    p_ball = tpc.derive(d_rel, K_RANGE, seed=seed, covariance=scale.covariance)
    return d_right, d_rel, p_right, p_ball


def bimanual_basket(lab: Lab, scale: Scale, progress: Progress) -> Record:
    rec = Record()
    for seed in scale.seeds:
        teacher = scale.teacher(seed)
        progress(f"(d) seed {seed}: 4 demonstrations per arm (basket right, ball left)")
        d_right, d_rel, p_right, p_ball = demonstrated(lab, teacher, scale, seed)

        progress(f"(d) seed {seed}: reuse of ball-into-basket for the cylinder")
        run = both_arms(lab, teacher, p_right, p_ball, "reuse", basket_move_m=BASKET_MOVE_M)
        res = run.left
        err = pose_error6(run.aim_left, res.poses[-1])
        moved = float(np.linalg.norm(run.right.poses[-1, :3] - run.planned_right_end[:3]))
        progress(
            f"(d) seed {seed}: both arms in one loop; the teacher moved the basket "
            f"{100 * moved:.1f} cm and the left hand ended {100 * np.linalg.norm(err[:3]):.1f} cm"
            f" / {np.rad2deg(np.linalg.norm(err[3:])):.0f} deg from the cylinder drop pose above "
            f"it; swipes right {run.swipes['right']}, left {run.swipes['left']}"
        )
        _log_run(rec, run)
        for k, v in (
            ("reuse execution: basket moved by touch (cm)", 100 * moved),
            ("reuse execution: left hand to the drop pose above the moved basket (cm)",
             100 * float(np.linalg.norm(err[:3]))),
        ):
            rec.rows.setdefault(ONE_LOOP + k, []).append(v)
        p_cyl, d_cyl = tpc.reuse(
            p_ball,
            d_rel,
            res.relative_execution(_hemisphere(d_rel)),
            K_RANGE,
            seed=seed,
            task="drop_cylinder",
        )
        progress(f"(d) seed {seed}: refinement of the reused cylinder policy")
        p_cyl_r, d_cyl_r = p_cyl, d_cyl
        corrected_runs = 0
        for _ in range(scale.refine_executions):
            run = both_arms(lab, teacher, p_right, p_cyl_r, "refine")
            _log_run(rec, run)
            res = run.left
            ex_rel = res.relative_execution(_hemisphere(d_cyl_r))
            if not ex_rel.corrected.any():  # no correction: the teacher was satisfied
                rec.log.uncorrected += 1
            elif not run.corrector_left.satisfied(res.poses[-1]):
                rec.log.discarded += 1  # the teacher does not teach with a failed execution
            else:
                p_new, d_new = tpc.refine(p_cyl_r, d_cyl_r, ex_rel, k_range=K_RANGE, seed=seed)
                if validated(DROP_CYLINDER, p_cyl_r, p_new):
                    corrected_runs += 1
                    rec.log.refined += 1
                    p_cyl_r, d_cyl_r = p_new, d_new
                else:
                    rec.log.rejected += 1
        rec.rows.setdefault("corrected executions in refinement", []).append(corrected_runs)
        _close_log(rec)

        rows = {
            "basket (right, root frame)": BASKET.success_rate(metrics.test_set_S(p_right)),
            "ball into basket (left, in right-hand frame)": _success_rel(DROP_BALL, p_ball),
            "ball policy attempting the cylinder": _success_rel(DROP_CYLINDER, p_ball),
            "cylinder, reused": _success_rel(DROP_CYLINDER, p_cyl),
            "cylinder, reused + refined": _success_rel(DROP_CYLINDER, p_cyl_r),
        }
        for k, v in rows.items():
            rec.rows.setdefault(k, []).append(v)
        if seed == scale.seeds[0]:
            rec.policies.update(
                {
                    "bimanual_right_basket": p_right,
                    "bimanual_left_ball": p_ball,
                    "bimanual_left_cylinder_reused": p_cyl,
                    "bimanual_left_cylinder_refined": p_cyl_r,
                }
            )
            rec.datasets.update({"bimanual_right": d_right, "bimanual_left_relative": d_rel})
            rec.extra.update({"ball": p_ball, "cyl": p_cyl, "cyl_r": p_cyl_r})
    return rec


def covariance_change_plot(path: Any, rec: Record) -> None:
    """Figs 3.7-3.8: normalised covariance over time of the left-hand policy before/after reuse
    and after refinement, position and orientation blocks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pols = rec.extra
    taus = np.linspace(0, pols["ball"].duration_s, 100)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for label, key in (
        ("ball (demonstrated)", "ball"),
        ("cylinder (reused)", "cyl"),
        ("cylinder (reused + refined)", "cyl_r"),
    ):
        _, sig = pols[key].predict_batch(np.clip(taus, 0, pols[key].duration_s))
        nc = metrics.normalised_covariance(sig)
        axes[0].plot(taus, nc["position"], label=label)
        axes[1].plot(taus, nc["orientation"], label=label)
    axes[0].set_title("left hand, position |S_x|^(1/6)")
    axes[1].set_title("left hand, orientation |S_q|^(1/8)")
    for ax in axes:
        ax.set_xlabel("tau (s)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def bimanual_tables(rec: Record) -> list[rp.Table]:
    t = rp.Table(
        "bimanual_basket",
        "(d) Bimanual ball-into-basket and its reuse for a cylinder: success on S (%), "
        "mean ± sd [95 % CI] over seeds",
        ["policy", "success on S (%)", "paper"],
    )
    paper = {
        "ball policy attempting the cylinder": "not reported",
        "cylinder, reused": "placed (Fig 3.6)",
        "cylinder, reused + refined": "placed, envelope narrowed (Fig 3.8)",
    }
    one = rp.Table(
        "bimanual_one_loop",
        "(d) Both arms in one TPC loop (the left policy placed every cycle on the right hand's "
        "measured pose), the teacher correcting either arm in the same execution: mean ± sd "
        "[95 % CI] over seeds",
        ["", "value"],
    )
    for k, runs in rec.rows.items():
        if k.startswith(ONE_LOOP):
            one.add(k[len(ONE_LOOP):], summarize(runs).cell(1.0))
            continue
        if k == "corrected executions in refinement":
            continue
        t.add(k, summarize(runs).cell(100.0), paper.get(k, "task achieved (Fig 3.6)"))
    return [t, one] if one.rows else [t]
