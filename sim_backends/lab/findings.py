"""The papers' findings (seed 002, Ch. 2-3) as statistics per teacher seed, tested on their
95 % bootstrap interval over seeds (:class:`.stats.Finding`).

A finding needs the experiments it rests on: (a) for the refinement ones, (b) for reuse and
mirroring, (c) for delta_lambda; findings whose records are missing are left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tpc_hw.sim_backends.lab.stats import Finding
from tpc_hw.sim_backends.lab.tables import per_seed_task_mean


def _chain(rows: dict, label: str, col: str = "full") -> list[float]:
    return [float(r[col]) for r in rows[("chain", label)]]


def findings(recs: dict[str, Any]) -> list[Finding]:
    out: list[Finding] = []
    if "a" in recs:
        rows = recs["a"].rows
        f = {k: np.array(per_seed_task_mean(rows, k)) for k in ("4d", "4d'", "8d")}
        sd = {k: np.array(per_seed_task_mean(rows, k, 0)) for k in ("4d", "4d'", "8d")}
        out += [
            Finding("refinement_beats_4d", "tactile refinement beats 4 demonstrations",
                    "success on S, 4d' - 4d (mean over tasks)", ">", 0.0,
                    tuple(f["4d'"] - f["4d"])),
            Finding("8d_not_better", "8 demonstrations do not beat refinement",
                    "success on S, 4d' - 8d (mean over tasks)", ">=", 0.0,
                    tuple(f["4d'"] - f["8d"])),
            Finding("refinement_narrows", "refinement narrows the final envelope",
                    "normalised std, 4d - 4d' (x1e-2)", ">", 0.0,
                    tuple(sd["4d"] - sd["4d'"]), unit="x1e-2"),
            Finding("teleop_widens", "more teleoperation widens the final envelope",
                    "normalised std, 8d - 4d (x1e-2)", ">", 0.0,
                    tuple(sd["8d"] - sd["4d"]), unit="x1e-2"),
        ]
    if "b" in recs:
        rows = recs["b"].rows
        before = np.maximum(rows[("before", "c")], rows[("before", "r")])
        reused = np.minimum(_chain(rows, "pi_c"), _chain(rows, "pi_r"))
        pairs = [("pi_b", "pi_b'"), ("pi_c", "pi_c'"), ("pi_r", "pi_r'"), ("pi_l", "pi_l'")]
        diffs = np.array([np.subtract(_chain(rows, b), _chain(rows, a)) for a, b in pairs])
        out += [
            Finding("before_reuse_fails", "the previous policy fails the new task (paper: 0 %)",
                    "success on S of pi_b' on the cylinder, pi_c' on the tray (the larger)",
                    "<=", 0.1, tuple(before)),
            Finding("reuse_reaches_80", "reuse takes the new task to at least 80 %",
                    "success on S of pi_c and pi_r (the smaller)", ">=", 0.8, tuple(reused)),
            Finding("mirroring_works", "mirroring gives a working left-arm policy",
                    "success on S of pi_l (mirrored pi_r')", ">=", 0.8,
                    tuple(_chain(rows, "pi_l"))),
            Finding("refinement_not_worse", "refinement does not make a reused policy worse",
                    "success on S, refined - before, worst of pi_b, pi_c, pi_r, pi_l",
                    ">=", -0.05, tuple(diffs.min(axis=0))),
        ]
    if "c" in recs:
        rows = recs["c"].rows
        lam = np.mean([[r[0] for r in runs] for runs in rows.values()], axis=0)
        lam_c = np.mean([[r[1] for r in runs] for runs in rows.values()], axis=0)
        out += [
            Finding("delta_lambda_shortens", "delta_lambda shortens executions from far starts",
                    "length with delta_lambda / plain GMR's (mean over starts)", "<", 1.0,
                    tuple(lam), scale=1.0, unit=""),
            Finding("delta_lambda_shortens_refined",
                    "delta_lambda shortens executions of the refined policy too",
                    "length of pi_lambda,c / plain GMR's (mean over starts)", "<", 1.0,
                    tuple(lam_c), scale=1.0, unit=""),
        ]
    return out


def as_dict(f: Finding) -> dict[str, Any]:
    s = f.summary
    return {
        "key": f.key,
        "claim": f.claim,
        "statistic": f.statistic,
        "side": f.side,
        "threshold": f.threshold,
        "threshold_shown": f.scale * f.threshold,
        "unit": f.unit,
        "values": list(f.values),
        "mean": s.mean,
        "sd": s.sd,
        "lo": s.lo,
        "hi": s.hi,
        "n": s.n,
        "cell": s.cell(f.scale, 2 if f.scale == 1.0 else 1),
        "holds": f.holds,
        "line": f.line(),
    }
