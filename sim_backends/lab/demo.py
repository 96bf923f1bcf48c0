"""``tpc-hw demo``: the papers' experiments on the default rig, with tables beside the paper's.

Every experiment runs once per learning trial (teacher seed); the trials run in worker
processes (one unit of work = one seed's experiment, each on its own simulated lab), and every
table cell is the mean ± sd over seeds with a 95 % bootstrap interval (:mod:`.stats`). The
papers' findings are tested on those intervals (:mod:`.findings`); the full variant re-runs them
on the quick variant with each assumption of the simulated teacher switched (sensitivity).

Writes a report folder: ``README.md`` (findings, sensitivity, every table), ``report.json``
(the same, for the project's README table: ``tpc-hw demo --readme-table``), ``tables/*.csv|md``,
``plots/*.png``, ``datasets/*.npz``, ``policies/*.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from tpc_hw.sim_backends.lab import bimanual, plots, skin_refinement
from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab import findings as fd
from tpc_hw.sim_backends.lab import tables as tb
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.store import atomic_write_text

DEFAULT_WORKERS = 2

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
    def label(self) -> str:
        what = {"main": "(a) ball, (b), (c)", "a": f"(a) {self.task}", "d": "(d)", "e": "(e)",
                "sens": "sensitivity (shared demonstrations)"}
        tag = f"[{self.variant}] " if self.variant else ""
        seed = "all seeds" if self.kind == "e" else f"seed {self.seed}"
        return f"{tag}{what[self.kind]} {seed}"


Results = list[tuple[str, dict[str, ex.Record]]]
"""A unit's records per variant ("" for the main run)."""


def _shared_sensitivity(lab: Lab, unit: Unit) -> Results:
    """The :data:`SHARED_DEMOS` variants of one seed on the same demonstrations: the defaults'
    teacher makes them; each variant's teacher is a copy of it (same random state) with the
    variant's style, so corrections differ only by the switched assumption."""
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
            recs["d"] = bimanual.bimanual_basket(lab, one, quiet)
        elif unit.kind == "e":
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
    units = []
    for s in scale.seeds:
        units.append(Unit("main", s, scale))
        units += [Unit("a", s, scale, task=t) for t in scale.tasks_a[1:]]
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
    # the longest first: two workers finish together
    return sorted(units, key=lambda u: -u.cost)


class ProgressBar:
    """``[#####-----] 12/30 units, 40 % of the work, elapsed 12 s, about 18 s left``."""

    def __init__(self, stream: Any, total: float, n: int) -> None:
        self.stream = stream
        self.total = total
        self.n = n
        self.done = 0.0
        self.count = 0
        self.t0 = time.perf_counter()
        self.t0_wall = time.time()
        """the start in ``time.time()`` terms (:class:`UnitTiming`'s clock)"""
        self.cpu0 = time.process_time()
        self.marks: list[tuple[str, float, float]] = []
        """``(phase, wall s since the start, this process's CPU s)`` at the end of each phase"""

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def mark(self, phase: str) -> None:
        self.marks.append((phase, self.elapsed(), time.process_time()))

    def advance(self, unit: Unit) -> None:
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
        print(f"[{self.elapsed():6.1f} s] {msg}", file=self.stream, flush=True)


def execute_units(
    units: list[Unit], rig: Any, workers: int, bar: ProgressBar,
    on_lab: Callable[[Lab], Any] | None = None,
) -> tuple[list[tuple[Unit, Results]], list[UnitTiming]]:
    """Run the units, ``workers`` processes at once (1, or an ``on_lab`` observer: in this
    process). Returns the results and the units' timings, both in plan order."""
    results: list[Any] = [None] * len(units)
    timings: list[Any] = [None] * len(units)
    if workers <= 1 or on_lab is not None:
        for i, u in enumerate(units):
            _, recs, timings[i] = run_unit(u, rig, on_lab)
            results[i] = (u, recs)
            bar.advance(u)
        return results, timings
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited lab state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending: dict[Future, int] = {pool.submit(run_unit, u, rig): i for i, u in enumerate(units)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                i = pending.pop(f)
                u, recs, timings[i] = f.result()
                results[i] = (u, recs)
                bar.advance(u)
    return results, timings


def merge(results: list[tuple[Unit, Results]], variant: str) -> dict[str, ex.Record]:
    """The records of one variant, seed by seed in increasing order (the first seed's plots and
    policies are the report's)."""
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
    units then run one after another in this process."""
    if on_lab is not None:
        workers = 1
    scale = ex.QUICK if quick else ex.FULL
    if seeds is not None:
        scale = dataclasses.replace(scale, seeds=tuple(seeds))
    if sensitivity is None:
        sensitivity = not quick
    sens_scale = ex.QUICK if sensitivity else None
    units = plan(scale, full=not quick, sensitivity=sens_scale)
    bar = ProgressBar(stream, sum(u.cost for u in units), len(units))
    sens_note = (
        f", sensitivity on the quick variant ((a) on {', '.join(SENS_TASKS_A)}; seeds "
        f"{list(ex.QUICK.seeds)})"
    )
    bar.note(
        f"{'quick' if quick else 'full'} variant, teacher seeds {list(scale.seeds)}"
        + (sens_note if sensitivity else "")
        + f": {len(units)} units on {max(1, workers)} worker process(es)"
    )
    cpu_parent0 = time.process_time()
    results, timings = execute_units(units, rig, workers, bar, on_lab)
    bar.mark("units done")
    cpu_units = sum(t.cpu_s for t in timings) if workers > 1 and on_lab is None else 0.0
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
    )
    recs["timeline"] = {"units": list(zip(units, timings, strict=True)), "phases": bar.marks,
                        "t0_wall": bar.t0_wall, "cpu0": bar.cpu0}
    return recs


def draw_plots(jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]], workers: int) -> None:
    """Render the report's figures, ``workers`` processes at once (matplotlib is single-threaded
    and a figure takes about 0.7 s). The processes are forked from this one once matplotlib is
    imported, so none pays the interpreter's start; each figure is its own file."""
    if workers <= 1 or len(jobs) <= 1:
        for fn, args in jobs:
            fn(*args)
        return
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
) -> dict[str, Any]:
    """Findings, tables, plots and the report folder from the units' results."""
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
        tables += bimanual.bimanual_tables(recs["d"])
    if "e" in recs:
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
    for rec in recs.values():
        for name, title, curves, demos, execs, meta in rec.plots:
            jobs.append((plots.task_figures,
                         (out / "plots", name, title, curves, demos, execs, meta)))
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
