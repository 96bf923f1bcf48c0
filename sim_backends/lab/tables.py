"""The demo's tables from the per-seed records, and the report's README.

Every cell is ``mean ± sd [95 % bootstrap interval]`` over the teacher seeds (:mod:`.stats`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab import report as rp
from tpc_hw.sim_backends.lab.stats import summarize

TASK_LABEL = {
    "ball": "ball",
    "cylinder": "cylinder",
    "tray_right": "tray, right",
    "tray_left": "tray, left",
}
COLS = ("mean", "S_p", "S_o", "random", "full")
KEYS = ("4d", "4d'", "8d")


def pct(values: list[float]) -> str:
    return summarize(values).cell(100.0)


def per_seed_task_mean(rows: dict, key: str, col: str | int = "full") -> list[float]:
    """Per seed (in seed order), the mean over tasks of ``col`` for policy ``key`` of (a);
    an int ``col`` is an index into the normalised std devs (0 full, 1 position, 2 orient)."""
    by_seed: dict[int, list[float]] = {}
    for (_, k), runs in rows.items():
        if k == key:
            for r in runs:
                v = r["std"][col] if isinstance(col, int) else r[col]
                by_seed.setdefault(r["seed"], []).append(float(v))
    return [float(np.mean(by_seed[s])) for s in sorted(by_seed)]


def table_a(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_3_2_refinement",
        "Table 3.2: success on S (%), ours (mean ± sd [95 % CI] over seeds) vs paper (full set)",
        ["task", "policy", "mean", "S_p", "S_o", "random", "full S", "paper full S"],
    )
    for (name, key), runs in rec.rows.items():
        paper = rp.PAPER_TABLE_3_2[name][KEYS.index(key)]
        t.add(
            TASK_LABEL[name],
            key,
            *(pct([r[c] for r in runs]) for c in COLS),
            f"{paper:.1f}",
        )
    for key in KEYS:
        vals = per_seed_task_mean(rec.rows, key)
        if vals:
            names = sorted({n for n, _ in rec.rows})  # a fixed order: the same rounding
            paper = np.mean([rp.PAPER_TABLE_3_2[n][KEYS.index(key)] for n in names])
            t.add("average of tasks", key, "", "", "", "", pct(vals), f"{paper:.1f}")
    s = rp.Table(
        "table_3_3_std",
        "Table 3.3: normalised std dev of the final envelope (x1e-2), mean over tasks per seed",
        ["policy", "full", "position", "orientation", "paper full/pos/orient"],
    )
    for key in KEYS:
        cols = [per_seed_task_mean(rec.rows, key, i) for i in range(3)]
        if cols[0]:
            p = rp.PAPER_TABLE_3_3[key]
            s.add(
                key,
                *(summarize(c).cell(100.0, 2) for c in cols),
                "/".join(f"{v:.1f}" for v in p),
            )
    return [t, s]


def _of_kind(rec: ex.Record, kind: str) -> list[tuple[str, Any]]:
    """(b)'s rows of one kind ("chain", "before", "ellipsoid"): ``(label, per-seed values)``."""
    return [(label, runs) for (k, label), runs in rec.rows.items() if k == kind]


def table_b(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_3_4_reuse",
        "Table 3.4: sequential reuse, success on S (%), mean ± sd [95 % CI] over seeds",
        ["policy", "mean", "S_p", "S_o", "random", "full S", "paper full S"],
    )
    for label, runs in _of_kind(rec, "chain"):
        t.add(
            label,
            *(pct([r[c] for r in runs]) for c in COLS),
            f"{rp.PAPER_TABLE_3_4[label]:.1f}",
        )
    b = rp.Table(
        "reuse_before",
        "Before reuse: the previous policy attempting the new task (paper: 0 %)",
        ["new task", "previous policy's success on S (%)"],
    )
    for label, runs in _of_kind(rec, "before"):
        b.add({"c": "cylinder (pi_b')", "r": "tray, right (pi_c')"}[label], pct(runs))
    e = rp.Table(
        "table_3_5_ellipsoid",
        "Ellipsoid level of the final position envelope (Table 3.5)",
        ["policy", "ellipsoid level"],
    )
    for label, runs in _of_kind(rec, "ellipsoid"):
        e.add(label, summarize(runs).cell())
    return [t, b, e]


def table_c(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_2_3_delta_lambda",
        "Table 2.3: execution length as a fraction of plain GMR's (mean ± sd [95 % CI])",
        ["start", "pi", "pi_lambda", "pi_lambda,c", "paper pi_lambda", "paper pi_lambda,c"],
    )
    for start, runs in rec.rows.items():
        p = rp.PAPER_TABLE_2_3[start]
        lam = summarize([r[0] for r in runs]).cell(1.0, 2)
        lam_c = summarize([r[1] for r in runs]).cell(1.0, 2)
        t.add(start, "1", lam, lam_c, f"{p[0]:.2f}", f"{p[1]:.2f}")
    return [t]


def refinement_log(recs: dict[str, Any]) -> rp.Table:
    t = rp.Table(
        "refinement_log",
        "What became of the corrected executions (counts over all seeds)",
        ["experiment", "refined with", "not touched", "discarded by the teacher",
         "refined policy rejected by validation"],
    )
    for k in ("a", "b", "d", "e"):
        if k in recs:
            lg = recs[k].log
            t.add(k, str(lg.refined), str(lg.uncorrected), str(lg.discarded), str(lg.rejected))
    return t


def findings_markdown(findings: list[dict[str, Any]]) -> str:
    lines = ["| finding | statistic: mean ± sd [95 % CI] | needs | verdict |", "|---|---|---|---|"]
    for f in findings:
        verdict = "holds" if f["holds"] else "does not hold"
        lines.append(
            f"| {f['claim']} | {f['statistic']}: {f['cell']} {f['unit']} | "
            f"{f['side']} {f['threshold_shown']:g} | **{verdict}** |"
        )
    return "\n".join(lines) + "\n"


def sensitivity_markdown(sens: dict[str, list[dict[str, Any]]]) -> str:
    if not sens:
        return ""
    names = list(sens)
    keys = [f["key"] for f in sens[names[0]]]
    claims = {f["key"]: f["claim"] for f in sens[names[0]]}
    lines = ["| finding | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for k in keys:
        cells = []
        for n in names:
            f = next((x for x in sens[n] if x["key"] == k), None)
            if f is None:
                cells.append("-")
                continue
            same = " (the defaults' run: the assumption does not enter)" if f.get(
                "as_defaults") else ""
            cells.append(f"{'holds' if f['holds'] else '**does not hold**'}: {f['cell']}{same}")
        lines.append(f"| {claims[k]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report_markdown(report: dict[str, Any], out: Path) -> str:
    md = [
        "# tpc-hw demo report",
        "",
        f"Variant: {report['variant']}; learning trials (teacher seeds): {report['seeds']}. "
        "Cells: mean ± sd [95 % percentile bootstrap interval of the mean] over seeds.",
        "",
        "## Findings of the papers",
        "",
        findings_markdown(report["findings"]),
    ]
    if report["sensitivity"]:
        md += [
            "## Sensitivity: each assumption switched (quick variant, seeds "
            f"{report['sensitivity_seeds']})",
            "",
            "Each column re-runs the findings of (a) (on the ball) and (b) with one assumption "
            "switched, the rest at their defaults; the variants that leave the first four "
            "demonstrations unchanged run on the defaults' demonstrations (paired), so a column "
            "differs from `defaults` by its assumption and the teacher's corrections only. A "
            "finding that holds under `defaults` but not in a column depends on that "
            "assumption.",
            "",
            sensitivity_markdown(report["sensitivity"]),
        ]
    md += ["## Tables", ""]
    for t in report["tables"]:
        tab = rp.Table(t["name"], t["title"], t["header"])
        tab.rows = t["rows"]
        md.append(tab.markdown())
    plots = sorted((out / "plots").glob("*.png"))
    md.append("Plots: " + ", ".join(f"[{p.name}](plots/{p.name})" for p in plots))
    tm = report["times"]
    md += ["", f"Run time: {tm['wall_s']} s wall, {tm['cpu_s']} s CPU, {tm['workers']} workers."]
    return "\n".join(md) + "\n"
