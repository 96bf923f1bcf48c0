"""The experiments of seed 002, Ch. 2-3, on the simulated lab.

(a) refinement vs more demonstrations (Tables 3.1-3.3), (b) the efficient reuse sequence
ball -> cylinder -> tray-right -> mirrored tray-left with refinement after each (Table 3.4),
(c) delta_lambda execution length from 4 starting positions (Table 2.3), (d) the bimanual
ball-into-basket task and its reuse for a cylinder (Sec 3.5).

Success is measured as the paper does: the 21-pose test set S of a policy's final envelope
(:func:`tpc_hw.policy.metrics.test_set_S`: the mean, 14 extremums, 6 random poses), each pose
checked against the object's grasp region (:mod:`.world`). Reported: mean, S_p (6 position
extremums), S_o (8 orientation extremums), random (6) and the full set.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tpc_hw.policy import metrics, tpc
from tpc_hw.policy.dataset import Dataset, Source
from tpc_hw.sim_backends.lab.plots import PlotMeta
from tpc_hw.sim_backends.lab.session import Q_HOME, Lab
from tpc_hw.sim_backends.lab.teacher import SimTeacher, TeacherStyle, pose_error6
from tpc_hw.sim_backends.lab.world import TASKS, Task

Progress = Callable[[str], None]

K_RANGE = range(1, 9)


@dataclass(frozen=True)
class Scale:
    """How much of each experiment to run (the demo and its --quick variant), and the
    assumptions of the simulated teacher and of GMR it runs with."""

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    refine_executions: int = 3
    tasks_a: tuple[str, ...] = ("ball", "cylinder", "tray_right", "tray_left")
    starts_c: int = 4
    style: TeacherStyle = field(default_factory=TeacherStyle)
    covariance: str = "mixture"
    """GMR covariance form of every derived policy (:mod:`tpc_hw.policy.gmr`)."""

    def teacher(self, seed: int) -> SimTeacher:
        return SimTeacher(seed, style=dataclasses.replace(self.style))


FULL = Scale()
QUICK = Scale(seeds=(0, 1, 2), refine_executions=2, tasks_a=("ball", "cylinder"), starts_c=2)


def success_breakdown(task: Task, policy: Any) -> dict[str, float]:
    """Success rates on S: mean (1), S_p (6 position extremums), S_o (8), random (6), full."""
    S = metrics.test_set_S(policy)
    ok = np.array([task.success(p) for p in S], dtype=float)
    return {
        "mean": ok[0],
        "S_p": ok[1:7].mean(),
        "S_o": ok[7:15].mean(),
        "random": ok[15:].mean(),
        "full": ok.mean(),
    }


def std_devs(policy: Any) -> tuple[float, float, float]:
    """Normalised standard deviation |S|^(1/2N) of the final envelope: full, position, orient."""
    _, sigma = policy.predict(policy.duration_s)
    nc = metrics.normalised_covariance(sigma)
    return float(nc["full"]), float(nc["position"]), float(nc["orientation"])


@dataclass
class Record:
    """Everything one experiment produced (tables' numbers, plus what the report plots)."""

    rows: dict[str, Any] = field(default_factory=dict)
    plots: list[tuple[str, str, list, list, list, PlotMeta]] = field(default_factory=list)
    """``(name, title, curves, demonstrations, executions, what it shows)`` (:mod:`.plots`)"""
    policies: dict[str, Any] = field(default_factory=dict)
    datasets: dict[str, Any] = field(default_factory=dict)
    log: RefineLog = field(default_factory=lambda: RefineLog())
    extra: dict[str, Any] = field(default_factory=dict)

    def merge(self, other: Record) -> None:
        """Append ``other``'s per-seed rows (lists) to ours; one-off results over all seeds
        (e.g. (e)'s classifier evaluation) travel in ``extra``; plots etc. stay ours if we have
        any."""
        for k, v in other.rows.items():
            if not isinstance(v, list):
                raise TypeError(f"row {k!r} is not a per-seed list; one-off results go in extra")
            self.rows.setdefault(k, []).extend(v)
        if not self.plots and not self.policies:
            self.plots, self.policies = other.plots, other.policies
            self.datasets, self.extra = other.datasets, other.extra
        else:  # a plot of a task run in another unit (same seed first): keep the first of a name
            have = {p[0] for p in self.plots}
            self.plots = self.plots + [p for p in other.plots if p[0] not in have]
        for k, v in other.extra.items():  # one-off results (e.g. (e)'s classifier): first wins
            self.extra.setdefault(k, v)
        for f in dataclasses.fields(RefineLog):
            setattr(self.log, f.name, getattr(self.log, f.name) + getattr(other.log, f.name))


class Demonstrations:
    """The teacher's demonstrations of one learning trial, made once and shared by the
    experiments (the first four of a task are the 4-demonstration set everywhere)."""

    def __init__(self, lab: Lab, teacher: SimTeacher) -> None:
        self.lab = lab
        self.teacher = teacher
        self._demos: dict[str, list[np.ndarray]] = {}
        self._derived: dict[tuple[str, int, int], tuple[Dataset, Any]] = {}
        self.refined: dict[tuple[str, str, int], tuple[Any, Any, RefineLog]] = {}
        """``(task, covariance, executions)`` -> the 4-demonstration policy refined by this
        teacher, its dataset and what became of the executions: (a) makes it, (b) starts from
        it (the same protocol: 4 demonstrations, then refinement)."""

    def policy(self, task: Task, n: int, seed: int, covariance: str) -> tuple[Dataset, Any]:
        """The dataset of the first ``n`` demonstrations of ``task`` and the policy derived
        from it, derived once per (task, n, seed): the GMR covariance form does not enter the
        fit, so the policies of both forms share one GMM."""
        key = (task.name, n, seed)
        if key not in self._derived:
            src = Source(f"teacher{self.teacher.seed}", "teleoperation", task.name)
            data = Dataset.from_demonstrations(self.get(task, n), source=src, arm=task.side)
            self._derived[key] = (data, tpc.derive(data, K_RANGE, seed=seed))
        data, policy = self._derived[key]
        if policy.covariance != covariance:
            policy = dataclasses.replace(policy, covariance=covariance)
        return data, policy

    def fork(self, style: TeacherStyle) -> Demonstrations:
        """The same demonstrations so far, continued (and corrected) by a copy of the teacher
        in its present random state with ``style``: a paired sensitivity variant."""
        teacher = copy.deepcopy(self.teacher)
        teacher.style = dataclasses.replace(style)
        teacher._bias = {}
        out = Demonstrations(self.lab, teacher)
        out._demos = {k: list(v) for k, v in self._demos.items()}
        out._derived = dict(self._derived)  # made from demonstrations the fork shares
        return out

    def get(self, task: Task, n: int) -> list[np.ndarray]:
        have = self._demos.setdefault(task.name, [])
        while len(have) < n:
            have.append(self.lab.demonstrate(self.teacher, task, len(have)))
        return have[:n]


def _curve(label: str, policy: Any) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    taus = np.linspace(0.0, policy.duration_s, 120)
    mu, sigma = policy.predict_batch(taus)
    return label, taus, mu, sigma


@dataclass
class RefineLog:
    """What became of the executions of a refinement (counted over a whole experiment):
    ``refined``, corrected executions the policy was refined with; ``uncorrected``, the teacher
    did not touch (the policy already went where the teacher wanted); ``discarded``, corrected,
    but the hand ended where the teacher did not want it (not taught with); ``rejected``,
    refined, but the refined policy failed its validation (the previous one kept)."""

    refined: int = 0
    uncorrected: int = 0
    discarded: int = 0
    rejected: int = 0

    def add(self, other: RefineLog) -> None:
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


def validated(task: Task, old: Any, new: Any) -> bool:
    """The teacher's check of a refined policy: where its motion ends (the final regression
    mean, where an uncorrected execution ends) must grasp whenever the previous policy's did."""
    ok_new = task.success(new.predict(new.duration_s)[0])
    return ok_new or not task.success(old.predict(old.duration_s)[0])


def keep_refined(log: RefineLog, task: Task, policy: Any, refined: Any, content: bool) -> bool:
    """Count what becomes of one corrected execution in ``log`` and whether the policy it
    ``refined`` (None: the teacher did not touch) is kept: not if the teacher is not
    ``content`` with where the hand ended, nor if it fails :func:`validated` against
    ``policy``."""
    if refined is None:
        log.uncorrected += 1
    elif not content:
        log.discarded += 1
    elif not validated(task, policy, refined):
        log.rejected += 1
    else:
        log.refined += 1
        return True
    return False


def refine_n(
    lab: Lab,
    teacher: SimTeacher,
    task: Task,
    policy: Any,
    data: Dataset,
    n: int,
    executions: list[np.ndarray] | None = None,
    log: RefineLog | None = None,
) -> tuple[Any, Dataset]:
    """``n`` executions corrected by the teacher's touch, each followed by refinement.

    A refinement is never decided by one unlucky execution: an execution the teacher is not
    content with (:meth:`TouchCorrector.satisfied`) is not taught with, and a refined policy is
    kept only if :func:`validated`.
    """
    log = RefineLog() if log is None else log
    for _ in range(n):
        res = lab.execute(policy, task, data, teacher=teacher, mode="refine")
        if executions is not None:
            executions.append(np.column_stack([res.taus, res.poses, res.corrected]))
        content = res.policy is not None and res.corrector.satisfied(res.poses[-1])
        if keep_refined(log, task, policy, res.policy, content):
            policy, data = res.policy, res.dataset
    return policy, data


# -- (a) ----------------------------------------------------------------------------------------
def refinement_vs_demonstrations(
    lab: Lab,
    scale: Scale,
    progress: Progress,
    demos_of: dict[int, Demonstrations] | None = None,
) -> Record:
    """Per seed and task: 4 demonstrations, 4 + refinement, 8 demonstrations (Tables 3.1-3.3).
    ``demos_of``: the trials' demonstrations by seed, shared with the other experiments."""
    rec = Record()
    for seed in scale.seeds:
        demo_set = (demos_of or {}).get(seed) or Demonstrations(lab, scale.teacher(seed))
        teacher = demo_set.teacher
        for name in scale.tasks_a:
            task = TASKS[name]
            progress(f"(a) seed {seed} {name}: 8 teleoperated demonstrations")
            demos = demo_set.get(task, 8)
            d4, p4 = demo_set.policy(task, 4, seed, scale.covariance)
            d8, p8 = demo_set.policy(task, 8, seed, scale.covariance)
            progress(f"(a) seed {seed} {name}: {scale.refine_executions} corrected executions")
            execs: list[np.ndarray] = []
            log = RefineLog()
            p4r, d4r = refine_n(lab, teacher, task, p4, d4, scale.refine_executions, execs, log)
            rec.log.add(log)
            demo_set.refined[(name, scale.covariance, scale.refine_executions)] = (p4r, d4r, log)
            for key, pol in (("4d", p4), ("4d'", p4r), ("8d", p8)):
                rec.rows.setdefault((name, key), []).append(
                    {**success_breakdown(task, pol), "std": std_devs(pol), "seed": seed}
                )
            if seed == scale.seeds[0]:
                rec.plots.append(
                    (
                        f"a_{name}",
                        f"(a) {name}: 4 demos, refined, 8 demos",
                        [_curve("4d", p4), _curve("4d'", p4r), _curve("8d", p8)],
                        demos[:4],
                        execs,
                        PlotMeta(name, exec_label="corrected execution", with_3d=True),
                    )
                )
                rec.policies.update({f"{name}_4d": p4, f"{name}_4d_refined": p4r, f"{name}_8d": p8})
                rec.datasets.update({f"{name}_4d": d4, f"{name}_4d_refined": d4r, f"{name}_8d": d8})
    return rec


# -- (b) ----------------------------------------------------------------------------------------
REUSE_ATTEMPTS = 3
"""A reuse the teacher is not content with (the corrected execution ended off its aim) is
re-run, at most this many executions in all; the last one is used if none satisfied."""


def reuse_sequence(
    lab: Lab,
    scale: Scale,
    progress: Progress,
    demos_of: dict[int, Demonstrations] | None = None,
) -> Record:
    """ball (4 demos) -> refine -> reuse for cylinder -> refine -> reuse for tray-right ->
    refine -> mirror for tray-left -> refine (002 Table 3.4)."""
    rec = Record()
    for seed in scale.seeds:
        demo_set = (demos_of or {}).get(seed) or Demonstrations(lab, scale.teacher(seed))
        teacher = demo_set.teacher
        ball, cyl, tr, tl = (TASKS[n] for n in ("ball", "cylinder", "tray_right", "tray_left"))
        progress(f"(b) seed {seed}: ball, 4 demonstrations + refinement")
        d, pb = demo_set.policy(ball, 4, seed, scale.covariance)
        done = demo_set.refined.get(("ball", scale.covariance, scale.refine_executions))
        if done is None:
            pb_r, db_r = refine_n(lab, teacher, ball, pb, d, scale.refine_executions, log=rec.log)
        else:  # (a) has refined this very policy with this teacher: the same first step
            pb_r, db_r, log = done
            rec.log.add(log)
        chain = [("pi_b", ball, pb), ("pi_b'", ball, pb_r)]
        rec.extra.setdefault("ball_refined", {})[seed] = (pb, pb_r)
        policy, data, prev_task = pb_r, db_r, ball
        for label, task in (("c", cyl), ("r", tr)):
            progress(f"(b) seed {seed}: reuse of the {prev_task.name} policy for {task.name}")
            before = success_breakdown(task, policy)["full"]
            rec.rows.setdefault(("before", label), []).append(before)
            for _ in range(REUSE_ATTEMPTS):
                res = lab.execute(policy, task, data, teacher=teacher, mode="reuse")
                if res.policy is None:
                    raise RuntimeError(
                        f"reuse for {task.name} produced no policy: {getattr(res, 'note', '')}"
                    )
                if res.corrector.satisfied(res.poses[-1]):
                    break
                rec.log.discarded += 1
            p_new, d_new = res.policy, res.dataset
            err = pose_error6(task.goal, res.poses[-1])
            progress(
                f"(b) seed {seed}: corrected execution ended {100 * np.linalg.norm(err[:3]):.1f} cm"
                f" / {np.rad2deg(np.linalg.norm(err[3:])):.0f} deg from the {task.name} grasp"
                f" after {res.swipes} swipes"
            )
            progress(f"(b) seed {seed}: refinement of pi_{label}")
            execs = [np.column_stack([res.taus, res.poses, res.corrected])]
            p_ref, d_ref = refine_n(
                lab, teacher, task, p_new, d_new, scale.refine_executions, execs, rec.log
            )
            chain += [(f"pi_{label}", task, p_new), (f"pi_{label}'", task, p_ref)]
            if seed == scale.seeds[0]:
                rec.plots.append(
                    (
                        f"b_reuse_{task.name}",
                        f"(b) reuse {prev_task.name} -> {task.name}",
                        [
                            _curve(f"{prev_task.name} policy", policy),
                            _curve(f"pi_{label}", p_new),
                            _curve(f"pi_{label}'", p_ref),
                        ],
                        [],
                        execs,
                        PlotMeta(task.name, exec_label="corrected execution"),
                    )
                )
            policy, data, prev_task = p_ref, d_ref, task
        progress(f"(b) seed {seed}: mirroring tray-right -> tray-left, refinement")
        p_l = tpc.mirror_policy(policy, hand_frame="hand_dh")
        d_l = tpc.mirror_dataset(data, hand_frame="hand_dh")
        p_lr, _ = refine_n(lab, teacher, tl, p_l, d_l, scale.refine_executions, log=rec.log)
        chain += [("pi_l", tl, p_l), ("pi_l'", tl, p_lr)]
        for label, task, pol in chain:
            rec.rows.setdefault(("chain", label), []).append(success_breakdown(task, pol))
            if task.name == "cylinder" or task.name.startswith("tray"):
                rec.rows.setdefault(("ellipsoid", label), []).append(_ellipsoid(pol))
        if seed == scale.seeds[0]:
            rec.policies.update({lbl: pol for lbl, _, pol in chain})
    return rec


def _ellipsoid(policy: Any) -> float:
    _, sigma = policy.predict(policy.duration_s)
    return float(metrics.ellipsoid_level(sigma[:3, :3]))


# -- (c) ----------------------------------------------------------------------------------------
STARTS = (
    (0.55, np.deg2rad([5.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0])),
    (0.35, np.deg2rad([-8.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    (0.70, np.deg2rad([0.0, -5.0, 8.0, 0.0, 0.0, 0.0, 0.0])),
    (0.90, np.deg2rad([5.0, 5.0, -5.0, 0.0, 0.0, 0.0, 0.0])),
)
"""Starting postures s1..s4: the shoulder and elbow part of the way from the demonstrations'
start toward the grasp (fraction; the wrist stays as at the start), plus a sideways offset
(rad). Plain GMR first goes back to the regression's start (002 Fig 2.5b); with delta_lambda
the arm may stay within lambda_max deviations of it."""


def delta_lambda_lengths(
    lab: Lab, scale: Scale, progress: Progress, ball_policies: dict[int, tuple[Any, Any]]
) -> Record:
    """Execution length from far starting postures, plain GMR vs GMR + delta_lambda (Table 2.3),
    per seed with that trial's ball policies ``(pi from 4 demonstrations, pi refined)`` (made by
    :func:`reuse_sequence`)."""
    rec = Record()
    task = TASKS["ball"]
    for seed in scale.seeds:
        p, p_c = ball_policies[seed]
        execs = []
        for i, (frac, off) in enumerate(STARTS[: scale.starts_c]):
            reach = np.asarray(task.grasp_q) - Q_HOME
            reach[4:] = 0.0  # the wrist as at the start: the hand keeps its starting orientation
            q0 = lab.arm("right").limits.clip_q(Q_HOME + frac * reach + off)
            progress(f"(c) seed {seed} start s{i + 1}: pi, pi_lambda, pi_lambda,c")
            plain = lab.execute(p, task, start_q=q0, use_delta_lambda=False)
            lam = lab.execute(p, task, start_q=q0, use_delta_lambda=True)
            lam_c = lab.execute(p_c, task, start_q=q0, use_delta_lambda=True)
            base = metrics.execution_length(plain.poses)
            rec.rows.setdefault(f"s{i + 1}", []).append(
                (
                    metrics.execution_length(lam.poses) / base,
                    metrics.execution_length(lam_c.poses) / base,
                )
            )
            if i == 0:
                execs = [np.column_stack([r.taus, r.poses]) for r in (plain, lam)]
        if seed == scale.seeds[0]:
            rec.plots.append(
                (
                    "c_delta_lambda",
                    "(c) from start s1: plain GMR (thin) vs delta_lambda (dashed)",
                    [_curve("pi", p)],
                    execs[:1],
                    execs[1:],
                    PlotMeta(task.name, "plain GMR execution", "delta_lambda execution"),
                )
            )
    return rec
