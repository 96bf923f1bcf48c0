"""``tpc-hw demo``: the papers' experiments on the default rig, with tables beside the paper's.

Every experiment runs once per learning trial (teacher seed); the trials run in this process
and spawned workers (one unit of work = one seed's experiment, each on its own simulated lab;
each process takes the next unit when it is free, the longest first, and the report's figures
join the queue's end once the units that make them are done), and every table cell is the
mean ± sd over seeds with a 95 % bootstrap interval (:mod:`.stats`). The papers' findings are
tested on those intervals (:mod:`.findings`); the full variant re-runs them on the quick
variant with each assumption of the simulated teacher switched (sensitivity).

Writes a report folder: ``README.md`` (findings, sensitivity, every table), ``report.json``
(the same, for the project's README table: ``tpc-hw demo --readme-table``), ``tables/*.csv|md``,
``plots/*.png``, ``datasets/*.npz``, ``policies/*.npz``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import multiprocessing
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tpc_hw.store import atomic_write_text

if TYPE_CHECKING:
    from tpc_hw.sim_backends.lab import experiments as ex
    from tpc_hw.sim_backends.lab.session import Lab

# The experiments, the report's statistics and the figures are imported where they are used
# (``_ex()``, :func:`write_report`, :func:`draw_figure`): ``run`` starts its worker process
# before this process imports the simulation, and a worker imports only what its jobs run (no
# statistics; matplotlib once it draws a figure).

DEFAULT_WORKERS = 2
"""Processes running the units: this one and ``DEFAULT_WORKERS - 1`` spawned workers."""

REPORT_MODULES: tuple[str, ...] = (
    "tpc_hw.sim_backends.lab.findings",
    "tpc_hw.sim_backends.lab.tables",
)
"""What :func:`write_report` imports (scipy.stats among them): imported while the last units
run elsewhere (:func:`execute_units`)."""


def _ex() -> Any:
    from tpc_hw.sim_backends.lab import experiments

    return experiments

SENSITIVITY: dict[str, dict[str, Any]] = {
    "defaults": {},
    "fatigue off (x1.0 after the 4th demonstration)": {"style": {"fatigue": 1.0}},
    "touch aim carries the teleoperation bias": {"style": {"touch_bias": True}},
    "teleoperation noise halved": {"style": {"noise_pos_m": 0.005, "noise_rot_deg": 3.0}},
    "teleoperation noise doubled": {"style": {"noise_pos_m": 0.020, "noise_rot_deg": 12.0}},
    "GMR covariance in 002's form (sum beta^2 S_k)": {"covariance": "paper"},
}
"""Each teacher assumption (and the GMR covariance form) switched in turn; the rest default."""

SENS_TASKS_A: tuple[str, ...] = ("ball",)
"""(a) in the sensitivity runs: the ball only (the task whose demonstrations (b) starts from)."""
SHARED_DEMOS: tuple[str, ...] = (
    "defaults",
    "touch aim carries the teleoperation bias",
    "GMR covariance in 002's form (sum beta^2 S_k)",
    "fatigue off (x1.0 after the 4th demonstration)",
)
"""Variants that leave the first four demonstrations as they are: one unit per seed runs them
on the same demonstrations (paired; the fatigue variant re-makes only demonstrations 5-8,
from the same random state)."""
SENS_EXPERIMENTS: dict[str, tuple[str, ...]] = {
    "fatigue off (x1.0 after the 4th demonstration)": ("a",),
}
"""The experiments a variant re-runs (default (a) and (b)). Fatigue enters only demonstrations
5-8, which only (a)'s 8-demonstration policies use: its (b) is the defaults' (b)."""


def sensitivity_scale(base: ex.Scale) -> ex.Scale:
    """The scale the sensitivity variants run at: ``base`` with (a) on the ball only."""
    return dataclasses.replace(base, tasks_a=SENS_TASKS_A)


def variant_scale(base: ex.Scale, change: dict[str, Any]) -> ex.Scale:
    style = dataclasses.replace(base.style, **change.get("style", {}))
    return dataclasses.replace(base, style=style, covariance=change.get("covariance", "mixture"))


# -- units of work ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Unit:
    """One seed's share of the experiments: ``kind`` "main" = (a) on the first task (the ball,
    whose demonstrations (b) and (c) share) + (b) + (c); "a" = (a) on ``task``; "d"; "e" (all
    seeds at once); "sens" = the :data:`SHARED_DEMOS` variants of one seed on one set of
    demonstrations. ``variant``: a sensitivity variant (no (c)), or "" for the main run."""

    kind: str
    seed: int
    scale: ex.Scale
    task: str = ""
    variant: str = ""
    with_c: bool = True
    figures: bool = False
    """this unit's plots are the report's: their figures are drawn once it is done
    (:func:`plan`, :func:`execute_units`)"""

    @property
    def cost(self) -> float:
        """Rough cost in simulated motions: a demonstration or a corrected execution (with its
        policy derivation) 1, an execution without teacher 1/3; (e)'s skin calibration
        (scripted labelling session, cross-validation) 20, its refinements 2 each (measured:
        about 0.5 s CPU per unit of cost for every kind)."""
        r = self.scale.refine_executions
        if self.kind == "main":
            return 8 + r + (2 + 4 * r) + (self.scale.starts_c if self.with_c else 0)
        if self.kind == "a":
            return 8 + r
        if self.kind == "d":
            return 10 + 2 * (1 + r)
        if self.kind == "sens":  # 8 + 4 demonstrations (fatigue's 5-8); (a) + (b), fatigue (a)
            return 8 + 4 + (len(SHARED_DEMOS) - 1) * (2 + 4 * r) + r
        return 20 + len(self.scale.seeds) * (4 + 2 * r)

    @property
    def n_figures(self) -> int:
        """How many of the report's figures this unit's plots make (for the progress bar's
        estimate): (a)'s task (2D and 3D), (b)'s two reuses, (c)."""
        if not self.figures:
            return 0
        return {"main": 2 + 2 + (1 if self.with_c else 0), "a": 2}.get(self.kind, 0)

    @property
    def label(self) -> str:
        what = {"main": "(a) ball, (b), (c)", "a": f"(a) {self.task}", "d": "(d)", "e": "(e)",
                "sens": "sensitivity (shared demonstrations)"}
        tag = f"[{self.variant}] " if self.variant else ""
        seed = "all seeds" if self.kind == "e" else f"seed {self.seed}"
        return f"{tag}{what[self.kind]} {seed}"


Results = list[tuple[str, dict[str, Any]]]
"""A unit's records (:class:`~.experiments.Record`) per variant ("" for the main run)."""

FIGURE_COST = 1.5
"""A figure's cost in :attr:`Unit.cost` units (about 0.7 s CPU, its share of matplotlib's
import included)."""


@dataclasses.dataclass(frozen=True)
class FigureJob:
    """One figure of the report: ``kind`` "2d" or "3d" of a plot entry of ``Record.plots``
    ``(name, title, curves, demonstrations, executions, meta)`` (:func:`.plots.task_figure`)."""

    entry: tuple[Any, ...]
    kind: str

    @property
    def key(self) -> tuple[str, str]:
        return self.entry[0], self.kind

    @property
    def label(self) -> str:
        return f"figure {self.entry[0]} ({self.kind})"


def figure_jobs(entries: list[tuple[Any, ...]]) -> list[FigureJob]:
    """The figures of these plot entries, 3D ones (the costlier) first."""
    jobs = [FigureJob(e, k) for e in entries for k in (("3d", "2d") if e[5].with_3d else ("2d",))]
    return sorted(jobs, key=lambda j: j.kind != "3d")


def unit_figures(pairs: Results) -> list[FigureJob]:
    """The figures of a unit's main-run plots (variant "")."""
    return figure_jobs([e for v, recs in pairs if not v for rec in recs.values()
                        for e in rec.plots])


def draw_figure(folder: Path, job: FigureJob) -> tuple[FigureJob, UnitTiming]:
    """Draw one figure into ``folder`` (in whichever process is free)."""
    from tpc_hw.sim_backends.lab import plots

    cpu0, t0 = time.process_time(), time.time()
    plots.task_figure(folder, *job.entry, kind=job.kind)
    return job, UnitTiming(os.getpid(), t0, time.time(), time.process_time() - cpu0, cpu0)


def _shared_sensitivity(lab: Lab, unit: Unit) -> Results:
    """The :data:`SHARED_DEMOS` variants of one seed on the same demonstrations: the defaults'
    teacher makes them; each variant's teacher is a copy of it (same random state) with the
    variant's style, so corrections differ only by the switched assumption."""
    ex = _ex()
    quiet: ex.Progress = lambda msg: None  # noqa: E731
    one = dataclasses.replace(unit.scale, seeds=(unit.seed,))
    ball = ex.TASKS["ball"]
    base = ex.Demonstrations(lab, one.teacher(unit.seed))
    base.get(ball, 4)
    views: dict[str, ex.Demonstrations] = {}
    fatigue = SHARED_DEMOS[3]
    views[fatigue] = base.fork(variant_scale(one, SENSITIVITY[fatigue]).style)
    base.get(ball, 8)
    out: Results = []
    for name in SHARED_DEMOS:
        vs = variant_scale(one, SENSITIVITY[name])
        view = views.get(name) or (base if name == "defaults" else base.fork(vs.style))
        need = SENS_EXPERIMENTS.get(name, ("a", "b"))
        recs = {"a": ex.refinement_vs_demonstrations(lab, vs, quiet, {unit.seed: view})}
        if "b" in need:
            recs["b"] = ex.reuse_sequence(lab, vs, quiet, {unit.seed: view})
        out.append((name, recs))
    return out


@dataclasses.dataclass(frozen=True)
class UnitTiming:
    """When and where a unit ran: ``pid`` of its process, ``start``/``end`` wall clock
    (``time.time()``, s: comparable across the processes), ``cpu_s`` its CPU time (s, its
    process), ``cpu_before_s`` the CPU its process had used before it (s; for a worker's first
    unit: the interpreter's start and imports)."""

    pid: int
    start: float
    end: float
    cpu_s: float
    cpu_before_s: float


def run_unit(unit: Unit, rig: Any = None, on_lab: Callable[[Lab], Any] | None = None
             ) -> tuple[Unit, Results, UnitTiming]:
    """Run one unit on a lab of its own; returns its records (per variant) and when and where
    it ran (:class:`UnitTiming`). ``on_lab`` sees the lab once it is open (``demo --view``)."""
    from tpc_hw.sim_backends.lab.session import Lab

    ex = _ex()
    cpu0, t0 = time.process_time(), time.time()
    quiet: ex.Progress = lambda msg: None  # noqa: E731
    one = dataclasses.replace(unit.scale, seeds=(unit.seed,))
    lab = Lab.open(rig)
    if on_lab is not None:
        on_lab(lab)
    pairs: Results = []
    try:
        recs: dict[str, ex.Record] = {}
        if unit.kind == "main":
            demos = {unit.seed: ex.Demonstrations(lab, one.teacher(unit.seed))}
            first = dataclasses.replace(one, tasks_a=one.tasks_a[:1])
            recs["a"] = ex.refinement_vs_demonstrations(lab, first, quiet, demos)
            recs["b"] = ex.reuse_sequence(lab, one, quiet, demos)
            if unit.with_c:
                recs["c"] = ex.delta_lambda_lengths(
                    lab, one, quiet, recs["b"].extra["ball_refined"]
                )
        elif unit.kind == "a":
            recs["a"] = ex.refinement_vs_demonstrations(
                lab, dataclasses.replace(one, tasks_a=(unit.task,)), quiet
            )
        elif unit.kind == "d":
            from tpc_hw.sim_backends.lab import bimanual

            recs["d"] = bimanual.bimanual_basket(lab, one, quiet)
        elif unit.kind == "e":
            from tpc_hw.sim_backends.lab import skin_refinement

            recs["e"] = skin_refinement.skin_refinement(lab, unit.scale, quiet)
        elif unit.kind == "sens":
            pairs = _shared_sensitivity(lab, unit)
        else:
            raise ValueError(f"unknown unit kind {unit.kind!r}")
    finally:
        lab.close()
    if not pairs:
        pairs = [(unit.variant, recs)]
    for _, rs in pairs:
        for r in rs.values():
            r.extra.pop("ball_refined", None)
    timing = UnitTiming(os.getpid(), t0, time.time(), time.process_time() - cpu0, cpu0)
    return unit, pairs, timing


def plan(scale: ex.Scale, *, full: bool, sensitivity: ex.Scale | None) -> list[Unit]:
    """The units, the longest first. The report's trajectory figures are the lowest seed's
    (:func:`merge`): that seed's (a)/(b)/(c) units are marked (:attr:`Unit.figures`), and
    their figures are drawn as soon as they are done, sharing the processes with the units."""
    units = []
    first = min(scale.seeds)
    for s in scale.seeds:
        units.append(Unit("main", s, scale, figures=s == first))
        units += [Unit("a", s, scale, task=t, figures=s == first) for t in scale.tasks_a[1:]]
        if full:
            units.append(Unit("d", s, scale))
    if full:
        units.append(Unit("e", scale.seeds[0], scale))
    if sensitivity is not None:
        sens = sensitivity_scale(sensitivity)
        for s in sens.seeds:
            units.append(Unit("sens", s, sens))
        for name, change in SENSITIVITY.items():
            if name in SHARED_DEMOS:
                continue
            vs = variant_scale(sens, change)
            units += [Unit("main", s, vs, variant=name, with_c=False) for s in vs.seeds]
    # the longest first: the processes finish together
    return sorted(units, key=lambda u: -u.cost)


class ProgressBar:
    """``[#####-----] 12/30 units, 40 % of the work, elapsed 12 s, about 18 s left``."""

    def __init__(self, stream: Any, total: float, n: int, t0: float | None = None) -> None:
        self.stream = stream
        self.total = total
        self.n = n
        self.done = 0.0
        self.count = 0
        self.t0 = time.perf_counter() if t0 is None else t0
        """the start (``time.perf_counter()``)"""
        self.t0_wall = time.time() - (time.perf_counter() - self.t0)
        """the start in ``time.time()`` terms (:class:`UnitTiming`'s clock)"""
        self.cpu0 = time.process_time()
        self.marks: list[tuple[str, float, float]] = []
        """``(phase, wall s since the start, this process's CPU s)`` at the end of each phase"""
        self._lock = threading.Lock()  # units finish in this thread and in the feeders'

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def mark(self, phase: str) -> None:
        self.marks.append((phase, self.elapsed(), time.process_time()))

    def advance_quietly(self, cost: float) -> None:
        """Work done that gets no line of its own (a figure)."""
        with self._lock:
            self.done += cost

    def advance(self, unit: Unit) -> None:
        with self._lock:
            self.done += unit.cost
            self.count += 1
            frac = self.done / self.total
            el = self.elapsed()
            left = el * (1 - frac) / frac if frac > 0 else float("nan")
            bar = "#" * round(20 * frac) + "-" * (20 - round(20 * frac))
            print(
                f"[{bar}] {self.count}/{self.n} units, {100 * frac:3.0f} % of the work, "
                f"elapsed {el:5.1f} s, about {left:5.1f} s left  ({unit.label})",
                file=self.stream,
                flush=True,
            )

    def note(self, msg: str) -> None:
        with self._lock:
            print(f"[{self.elapsed():6.1f} s] {msg}", file=self.stream, flush=True)


def prepare_worker() -> int:
    """A spawned worker's first job: import what the units run (while the parent imports the
    same); returns its pid."""
    _ex()
    return os.getpid()


def start_workers(n: int) -> ProcessPoolExecutor | None:
    """``n`` spawned worker processes (a fresh interpreter each: no inherited lab state),
    started now and importing the simulation (:func:`prepare_worker`); None for ``n < 1``."""
    if n < 1:
        return None
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
    for _ in range(n):
        pool.submit(prepare_worker)
    return pool


def execute_units(
    units: list[Unit], rig: Any, bar: ProgressBar, *, pool: ProcessPoolExecutor | None = None,
    pool_size: int = 0, on_lab: Callable[[Lab], Any] | None = None,
    plots_dir: Path | None = None,
) -> tuple[list[tuple[Unit, Results]], list[UnitTiming], dict[tuple[str, str], UnitTiming]]:
    """Run the units in plan order, each taken by the first process free: this one and the
    ``pool_size`` workers of ``pool`` (one feeder thread each keeps its worker busy; no pool,
    or an ``on_lab`` observer: all in this process).

    The figures of a unit marked :attr:`Unit.figures` join the end of the queue once it is
    done (drawn into ``plots_dir``): small jobs last, so the processes finish together. When
    this process has no unit left it imports the report's modules (while the others work).
    Returns the results and the units' timings, both in plan order, and the figures drawn
    (``(name, kind)`` -> timing)."""
    results: list[Any] = [None] * len(units)
    timings: list[Any] = [None] * len(units)
    drawn: dict[tuple[str, str], UnitTiming] = {}
    todo: deque[tuple[int, Unit] | FigureJob] = deque(enumerate(units))
    producing = sum(1 for u in units if u.figures) if plots_dir is not None else 0
    cond = threading.Condition()
    stop = threading.Event()
    errors: list[BaseException] = []

    def take() -> tuple[int, Unit] | FigureJob | None:
        nonlocal producing
        with cond:
            while not stop.is_set():
                if todo:
                    return todo.popleft()
                if producing == 0:
                    return None
                cond.wait()  # a unit still running will queue its figures
            return None

    def done(job: tuple[int, Unit] | FigureJob, out: Any) -> None:
        nonlocal producing
        if isinstance(job, FigureJob):
            drawn[job.key] = out[1]
            bar.advance_quietly(FIGURE_COST)
            return
        i, u = job
        _, recs, timings[i] = out
        results[i] = (u, recs)
        bar.advance(u)
        if u.figures and plots_dir is not None:
            with cond:
                todo.extend(unit_figures(recs))
                producing -= 1
                cond.notify_all()

    def run_here(job: tuple[int, Unit] | FigureJob) -> Any:
        if isinstance(job, FigureJob):
            return draw_figure(plots_dir, job)  # type: ignore[arg-type]
        return run_unit(job[1], rig, on_lab)

    n_feeders = 0 if pool is None or on_lab is not None else pool_size
    feeding = [n_feeders]  # feeders still running: the last one to finish lets the workers go

    def feed(workers: ProcessPoolExecutor) -> None:
        try:
            while (job := take()) is not None:
                fn, args = (draw_figure, (plots_dir, job)) if isinstance(job, FigureJob) else (
                    run_unit, (job[1], rig))
                out = workers.submit(fn, *args).result()
                if not stop.is_set():  # (after a failure here: nothing more to report)
                    done(job, out)
        except BaseException as exc:  # noqa: BLE001 (re-raised in the main thread)
            errors.append(exc)
            with cond:
                stop.set()
                cond.notify_all()
        with cond:
            feeding[0] -= 1
            last = feeding[0] == 0
        if last:  # nothing more for the workers: they exit now, while this process finishes
            workers.shutdown(wait=False)

    feeders = [threading.Thread(target=feed, args=(pool,), name=f"demo-feeder-{k}", daemon=True)
               for k in range(n_feeders)]
    imported = False
    try:
        for t in feeders:
            t.start()
        while (job := take()) is not None:
            done(job, run_here(job))
            if not imported and not any(isinstance(j, tuple) for j in list(todo)):
                for name in REPORT_MODULES:  # no unit left to take: the report's imports now
                    importlib.import_module(name)
                imported = True
        for t in feeders:
            t.join()
    finally:
        with cond:
            stop.set()
            cond.notify_all()
    if errors:
        raise errors[0]
    return results, timings, drawn


def merge(results: list[tuple[Unit, Results]], variant: str) -> dict[str, ex.Record]:
    """The records of one variant, seed by seed in increasing order (the first seed's plots and
    policies are the report's)."""
    ex = _ex()
    out: dict[str, ex.Record] = {}
    chosen = sorted(
        ((u, recs) for u, pairs in results for v, recs in pairs if v == variant),
        key=lambda r: (r[0].seed, r[0].kind not in ("main", "sens"), r[0].task),
    )
    for _, recs in chosen:
        for k, rec in recs.items():
            out.setdefault(k, ex.Record()).merge(rec)
    # (a) rows: put the tasks in the scale's order
    if "a" in out and chosen:
        order = list(chosen[0][0].scale.tasks_a)
        order += sorted({t for t, _ in out["a"].rows} - set(order))
        rows = out["a"].rows
        out["a"].rows = dict(
            sorted(rows.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1]))
        )
    return out


# -- the report ----------------------------------------------------------------------------------
def run(
    out: Path,
    *,
    quick: bool = False,
    rig: Any = None,
    stream: Any = sys.stdout,
    workers: int = DEFAULT_WORKERS,
    seeds: tuple[int, ...] | None = None,
    sensitivity: bool | None = None,
    on_lab: Callable[[Lab], Any] | None = None,
) -> dict[str, Any]:
    """Run the experiments and write the report folder; returns the records (tests use them):
    ``"a"``..``"e"`` merged over seeds, ``"findings"``, ``"sensitivity"`` (variant ->
    findings), ``"times"``. ``on_lab``: an observer of every unit's lab (``demo --view``); the
    units then run one after another in this process. ``workers``: processes running units,
    this one and ``workers - 1`` spawned ones (started first, so that they import the
    simulation while this process does)."""
    t_start = time.perf_counter()
    if on_lab is not None:
        workers = 1
    pool = start_workers(workers - 1)
    try:
        return _run(out, quick, rig, stream, workers, seeds, sensitivity, on_lab, pool, t_start)
    finally:
        if pool is not None:  # its workers are idle by now (or the run failed): let them go
            pool.shutdown(wait=False, cancel_futures=True)


def _run(out: Path, quick: bool, rig: Any, stream: Any, workers: int,
         seeds: tuple[int, ...] | None, sensitivity: bool | None,
         on_lab: Callable[[Lab], Any] | None, pool: ProcessPoolExecutor | None,
         t_start: float) -> dict[str, Any]:
    ex = _ex()
    scale = ex.QUICK if quick else ex.FULL
    if seeds is not None:
        scale = dataclasses.replace(scale, seeds=tuple(seeds))
    if sensitivity is None:
        sensitivity = not quick
    sens_scale = ex.QUICK if sensitivity else None
    units = plan(scale, full=not quick, sensitivity=sens_scale)
    total = sum(u.cost + FIGURE_COST * u.n_figures for u in units)
    bar = ProgressBar(stream, total, len(units), t0=t_start)
    sens_note = (
        f", sensitivity on the quick variant ((a) on {', '.join(SENS_TASKS_A)}; seeds "
        f"{list(ex.QUICK.seeds)})"
    )
    bar.note(
        f"{'quick' if quick else 'full'} variant, teacher seeds {list(scale.seeds)}"
        + (sens_note if sensitivity else "")
        + f": {len(units)} units on {max(1, workers)} process(es)"
    )
    cpu_parent0 = time.process_time()
    (out / "plots").mkdir(parents=True, exist_ok=True)
    results, timings, drawn = execute_units(
        units, rig, bar, pool=pool, pool_size=max(0, workers - 1), on_lab=on_lab,
        plots_dir=out / "plots",
    )
    bar.mark("units done")
    me = os.getpid()  # the units run here count in this process's CPU time
    cpu_units = sum(t.cpu_s for t in [*timings, *drawn.values()] if t.pid != me)
    if pool is not None:
        pool.shutdown(wait=False)  # the workers exit while the report is written
    recs = write_report(
        out,
        results,
        quick=quick,
        scale=scale,
        sensitivity=sensitivity,
        stream=stream,
        bar=bar,
        cpu_s=cpu_units + time.process_time() - cpu_parent0,
        workers=workers,
        drawn=drawn,
        pool=pool,
    )
    recs["timeline"] = {"units": list(zip(units, timings, strict=True)), "phases": bar.marks,
                        "figures": drawn, "t0_wall": bar.t0_wall, "cpu0": bar.cpu0}
    return recs


def draw_plots(jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]], workers: int) -> None:
    """Render the report's figures, ``workers`` processes at once (matplotlib is single-threaded
    and a figure takes about 0.7 s). The processes are forked from this one once matplotlib is
    imported, so none pays the interpreter's start; each figure is its own file."""
    if workers <= 1 or len(jobs) <= 1:
        for fn, args in jobs:
            fn(*args)
        return
    from tpc_hw.sim_backends.lab import plots

    plots._pyplot()  # imported once here, inherited by the forked processes
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        for f in [pool.submit(fn, *args) for fn, args in jobs]:
            f.result()  # a failed figure fails the report, as it did in one process


def write_report(
    out: Path,
    results: list[tuple[Unit, Results]],
    *,
    quick: bool,
    scale: ex.Scale,
    sensitivity: bool,
    stream: Any,
    bar: ProgressBar,
    cpu_s: float,
    workers: int,
    drawn: dict[tuple[str, str], Any] | None = None,
    pool: ProcessPoolExecutor | None = None,
) -> dict[str, Any]:
    """Findings, tables, plots and the report folder from the units' results; the figures
    ``(name, kind)`` in ``drawn`` are drawn already (:func:`execute_units`). ``pool``: the
    units' workers, gone before figures are drawn in forked processes."""
    from tpc_hw.sim_backends.lab import findings as fd
    from tpc_hw.sim_backends.lab import tables as tb

    ex = _ex()
    cpu_parent0 = time.process_time()
    recs: dict[str, Any] = merge(results, "")
    out.mkdir(parents=True, exist_ok=True)
    findings = fd.findings(recs)
    sens: dict[str, list[Any]] = {}
    shared: dict[str, list[str]] = {}
    if sensitivity:
        defaults = merge(results, "defaults")
        for name in SENSITIVITY:
            v = merge(results, name)
            same = [k for k in ("a", "b") if k not in v and k in defaults]
            v.update({k: defaults[k] for k in same})  # the assumption does not enter these
            sens[name] = fd.findings({k: v[k] for k in ("a", "b") if k in v})
            shared[name] = [f.key for f in fd.findings({k: v[k] for k in same})]
    tables = tb.table_a(recs["a"]) + tb.table_b(recs["b"]) + tb.table_c(recs["c"])
    if "d" in recs:
        from tpc_hw.sim_backends.lab import bimanual

        tables += bimanual.bimanual_tables(recs["d"])
    if "e" in recs:
        from tpc_hw.sim_backends.lab import skin_refinement

        tables += skin_refinement.skin_tables(recs["e"])
    tables.append(tb.refinement_log(recs))
    bar.mark("findings and tables")
    (out / "tables").mkdir(exist_ok=True)
    for t in tables:
        t.save(out / "tables")
        print("\n" + t.text(), file=stream)
    print("\nFindings:", file=stream)
    for f in findings:
        print("  " + f.line(), file=stream)
    bar.mark("tables printed and written")
    bar.note("writing plots, datasets and policies")
    (out / "plots").mkdir(exist_ok=True)
    jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
    if "d" in recs:
        jobs.append((bimanual.covariance_change_plot,
                     (out / "plots" / "d_bimanual_covariance.png", recs["d"])))
    if "e" in recs:
        jobs.append((skin_refinement.skin_plots, (out / "plots", recs["e"])))
    rest = figure_jobs([p for rec in recs.values() for p in rec.plots])
    jobs += [(draw_figure, (out / "plots", j)) for j in rest if j.key not in (drawn or {})]
    if pool is not None and len(jobs) > 1 and workers > 1:
        pool.shutdown(wait=True)  # no thread of the units' pool left when this process forks
    draw_plots(jobs, workers)
    bar.mark("plots")
    for rec in recs.values():
        for name, pol in rec.policies.items():
            pol.save(out / "policies" / f"{name.replace(chr(39), '_refined')}.npz")
        for name, data in rec.datasets.items():
            data.save(out / "datasets" / f"{name}.npz")
    bar.mark("policies and datasets")
    times = {
        "wall_s": round(bar.elapsed(), 1),
        "cpu_s": round(cpu_s + time.process_time() - cpu_parent0, 1),
        "workers": max(1, workers),
        "cpus": os.cpu_count(),
    }
    report = {
        "variant": "quick" if quick else "full",
        "seeds": list(scale.seeds),
        "sensitivity_seeds": list(ex.QUICK.seeds) if sensitivity else [],
        "findings": [fd.as_dict(f) for f in findings],
        "sensitivity": {
            k: [{**fd.as_dict(f), "as_defaults": f.key in shared.get(k, [])} for f in v]
            for k, v in sens.items()
        },
        "tables": [{"name": t.name, "title": t.title, "header": t.header, "rows": t.rows}
                   for t in tables],
        "times": times,
    }
    atomic_write_text(out / "report.json", json.dumps(report, indent=1, ensure_ascii=False) + "\n")
    atomic_write_text(out / "README.md", tb.report_markdown(report, out))
    bar.mark("report.json and README.md")
    bar.note(
        f"report written to {out} (wall {times['wall_s']} s, CPU {times['cpu_s']} s over "
        f"{times['workers']} worker(s))"
    )
    recs.update(findings=findings, sensitivity=sens, times=times, report=report)
    return recs
