"""``tpc-hw demo``: the papers' experiments on the default rig, with tables beside the paper's.

Writes a report folder: ``README.md`` (every table), ``tables/*.csv|md``, ``plots/*.png``,
``datasets/*.npz``, ``policies/*.npz``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.sim_backends.lab import bimanual, skin_refinement
from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab import report as rp
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.store import atomic_write_text

TASK_LABEL = {
    "ball": "ball",
    "cylinder": "cylinder",
    "tray_right": "tray, right",
    "tray_left": "tray, left",
}


def _ms(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


class _Progress:
    def __init__(self, stream: Any) -> None:
        self.t0 = time.perf_counter()
        self.stream = stream

    def __call__(self, msg: str) -> None:
        print(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}", file=self.stream, flush=True)


def table_a(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_3_2_refinement",
        "Table 3.2: success on S (%), ours vs paper (full set)",
        ["task", "policy", "mean", "S_p", "S_o", "random", "full S", "paper full S"],
    )
    avg: dict[str, list[float]] = {}
    for (name, key), runs in rec.rows.items():
        cols = {c: _ms([r[c] for r in runs]) for c in ("mean", "S_p", "S_o", "random", "full")}
        paper = rp.PAPER_TABLE_3_2[name][("4d", "4d'", "8d").index(key)]
        t.add(
            TASK_LABEL[name],
            key,
            *(rp.pct(cols[c]) for c in ("mean", "S_p", "S_o", "random", "full")),
            f"{paper:.1f}",
        )
        avg.setdefault(key, []).extend(r["full"] for r in runs)
    for key in ("4d", "4d'", "8d"):
        if key in avg:
            paper = np.mean(
                [v[("4d", "4d'", "8d").index(key)] for v in rp.PAPER_TABLE_3_2.values()]
            )
            t.add("average", key, "", "", "", "", rp.pct(_ms(avg[key])), f"{paper:.1f}")
    s = rp.Table(
        "table_3_3_std",
        "Table 3.3: normalised std dev of the final envelope (x1e-2)",
        ["policy", "full", "position", "orientation", "paper full/pos/orient"],
    )
    for key in ("4d", "4d'", "8d"):
        stds = [r["std"] for (n, k), runs in rec.rows.items() if k == key for r in runs]
        if stds:
            m = np.mean(np.asarray(stds), axis=0) * 100
            p = rp.PAPER_TABLE_3_3[key]
            s.add(key, f"{m[0]:.2f}", f"{m[1]:.2f}", f"{m[2]:.2f}", "/".join(f"{v:.1f}" for v in p))
    return [t, s]


def table_b(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_3_4_reuse",
        "Table 3.4: sequential reuse, success on S (%), mean ± sd over trials",
        ["policy", "mean", "S_p", "S_o", "random", "full S", "paper full S"],
    )
    for (kind, label), runs in rec.rows.items():
        if kind != "chain":
            continue
        cols = {c: _ms([r[c] for r in runs]) for c in ("mean", "S_p", "S_o", "random", "full")}
        t.add(
            label,
            *(rp.pct(cols[c]) for c in ("mean", "S_p", "S_o", "random", "full")),
            f"{rp.PAPER_TABLE_3_4[label]:.1f}",
        )
    b = rp.Table(
        "reuse_before",
        "Before reuse: the previous policy attempting the new task (paper: 0 %)",
        ["new task", "previous policy's success on S (%)"],
    )
    for (kind, label), runs in rec.rows.items():
        if kind == "before":
            b.add({"c": "cylinder (pi_b')", "r": "tray, right (pi_c')"}[label], rp.pct(_ms(runs)))
    e = rp.Table(
        "table_3_5_ellipsoid",
        "Ellipsoid level of the final position envelope (Table 3.5)",
        ["policy", "ellipsoid level"],
    )
    for (kind, label), runs in rec.rows.items():
        if kind == "ellipsoid":
            m, sd = _ms(runs)
            e.add(label, f"{m:.1f} ± {sd:.1f}")
    return [t, b, e]


def table_c(rec: ex.Record) -> list[rp.Table]:
    t = rp.Table(
        "table_2_3_delta_lambda",
        "Table 2.3: execution length as a fraction of plain GMR's",
        ["start", "pi", "pi_lambda", "pi_lambda,c", "paper pi_lambda", "paper pi_lambda,c"],
    )
    for start, (lam, lam_c) in rec.rows.items():
        p = rp.PAPER_TABLE_2_3[start]
        t.add(start, "1", f"{lam:.2f}", f"{lam_c:.2f}", f"{p[0]:.2f}", f"{p[1]:.2f}")
    return [t]


def run(
    out: Path, *, quick: bool = False, rig: Any = None, stream: Any = sys.stdout
) -> dict[str, Any]:
    """Run the experiments and write the report folder; returns the records (tests use them)."""
    scale = ex.QUICK if quick else ex.FULL
    progress = _Progress(stream)
    out.mkdir(parents=True, exist_ok=True)
    lab = Lab.open(rig)
    try:
        recs = {
            "a": ex.refinement_vs_demonstrations(lab, scale, progress),
            "b": ex.reuse_sequence(lab, scale, progress),
            "c": ex.delta_lambda_lengths(lab, scale, progress),
        }
        if not quick:
            recs["d"] = bimanual.bimanual_basket(lab, scale, progress)
            recs["e"] = skin_refinement.skin_refinement(lab, scale, progress)
    finally:
        lab.close()
    tables = table_a(recs["a"]) + table_b(recs["b"]) + table_c(recs["c"])
    if "d" in recs:
        tables += bimanual.bimanual_tables(recs["d"])
    if "e" in recs:
        tables += skin_refinement.skin_tables(recs["e"])
    (out / "tables").mkdir(exist_ok=True)
    for t in tables:
        t.save(out / "tables")
        print("\n" + t.text(), file=stream)
    progress("writing plots, datasets and policies")
    if "d" in recs:
        (out / "plots").mkdir(exist_ok=True)
        bimanual.covariance_change_plot(out / "plots" / "d_bimanual_covariance.png", recs["d"])
    if "e" in recs:
        skin_refinement.skin_plots(out / "plots", recs["e"])
    for rec in recs.values():
        for name, title, curves, demos, execs in rec.plots:
            rp.plot_policies(out / "plots" / f"{name}.png", title, curves, demos, execs)
        for name, pol in rec.policies.items():
            pol.save(out / "policies" / f"{name.replace(chr(39), '_refined')}.npz")
        for name, data in rec.datasets.items():
            data.save(out / "datasets" / f"{name}.npz")
    md = [
        "# tpc-hw demo report",
        "",
        f"Variant: {'quick' if quick else 'full'}; "
        f"learning trials (teacher seeds): {list(scale.seeds)}.",
        "",
    ]
    md += [t.markdown() for t in tables]
    md += [
        "Plots: "
        + ", ".join(f"[{p.name}](plots/{p.name})" for p in sorted((out / "plots").glob("*.png")))
    ]
    atomic_write_text(out / "README.md", "\n".join(md) + "\n")
    progress(f"report written to {out}")
    return recs
