"""`tpc-hw demo --quick` reproduces the papers' findings (seed 002, Ch. 2-3) over 3 teacher seeds.

The quick variant runs once for the module (two worker processes); each test checks one finding
on its 95 % bootstrap interval over seeds, with the margin of the finding's threshold (never an
exact value of one seed), or the report folder it wrote. The verdicts must not change with the
CPU's SIMD dispatch or BLAS threads (``.ci/run`` re-runs this module with
``NPY_DISABLE_CPU_FEATURES=X86_V3``).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from tpc_hw.sim_backends.lab.demo import run


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path, str]:
    out = tmp_path_factory.mktemp("demo")
    log = io.StringIO()
    recs = run(out, quick=True, stream=log)
    return recs, out, log.getvalue()


def _finding(demo: tuple, key: str):
    found = {f.key: f for f in demo[0]["findings"]}
    assert key in found, f"finding {key} missing; have {sorted(found)}"
    f = found[key]
    assert f.summary.n >= 3, "a finding rests on at least 3 teacher seeds"
    return f


@pytest.mark.parametrize(
    "key",
    [
        "8d_not_better",
        "refinement_narrows",
        "teleop_widens",
        "before_reuse_fails",
        "reuse_reaches_80",
        "mirroring_works",
        "delta_lambda_shortens",
        "delta_lambda_shortens_refined",
    ],
)
def test_the_papers_finding_holds_on_its_interval_over_seeds(demo: tuple, key: str) -> None:
    f = _finding(demo, key)
    assert f.holds, f.line()


def test_refinement_is_never_worse_than_4_demonstrations_and_better_on_average(
    demo: tuple,
) -> None:
    # with 3 seeds the interval's lower end is about the worst seed, and a seed whose
    # 4-demonstration policies already grasp cannot gain: no seed worse, the mean better
    # (X86_V3 off and 1 BLAS thread moved the mean from 19 to 7 pp, the verdict stayed)
    f = _finding(demo, "refinement_beats_4d")
    s = f.summary
    assert s.lo >= 0.0 and s.mean > 0.0, f.line()


def test_no_refinement_leaves_a_reused_policy_much_worse_in_any_seed(demo: tuple) -> None:
    # the bug of issue 13: one refinement took tray-right from 100 % to 9.5 %. A refined
    # policy may lose a few poses of S's envelope (the finding "refinement does not make a
    # reused policy worse" is reported, and does not always hold), never the grasp.
    rows = demo[0]["b"].rows
    for a, b in (("pi_b", "pi_b'"), ("pi_c", "pi_c'"), ("pi_r", "pi_r'"), ("pi_l", "pi_l'")):
        before = np.array([r["full"] for r in rows[("chain", a)]])
        after = np.array([r["full"] for r in rows[("chain", b)]])
        assert np.all(after >= before - 0.25), f"{b}: {after} after {before}"


def test_every_table_cell_is_mean_sd_and_interval_over_the_seeds(demo: tuple) -> None:
    _, out, _ = demo
    rep = json.loads((out / "report.json").read_text())
    assert rep["variant"] == "quick" and len(rep["seeds"]) >= 3
    table = next(t for t in rep["tables"] if t["name"] == "table_3_4_reuse")
    for row in table["rows"]:
        for cell in row[1:6]:
            assert "±" in cell and "[" in cell and "]" in cell, cell


def test_report_folder_has_findings_tables_plots_datasets_and_policies(demo: tuple) -> None:
    _, out, log = demo
    for name in (
        "table_3_2_refinement",
        "table_3_3_std",
        "table_3_4_reuse",
        "table_2_3_delta_lambda",
    ):
        csv = (out / "tables" / f"{name}.csv").read_text()
        md = (out / "tables" / f"{name}.md").read_text()
        assert csv.count("\n") >= 3 and md.startswith("### ")
    pngs = sorted((out / "plots").glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert any((out / "policies").glob("*.npz")) and any((out / "datasets").glob("*.npz"))
    readme = (out / "README.md").read_text()
    assert "Table 3.2" in readme and "paper" in readme and "holds" in readme
    assert "report written to" in log and "left" in log and "elapsed" in log


def test_saved_policies_load_and_predict(demo: tuple) -> None:
    from tpc_hw.policy.tpc import Policy

    _, out, _ = demo
    path = next((out / "policies").glob("ball_4d.npz"))
    policy = Policy.load(path)
    mu, sigma = policy.predict(policy.duration_s)
    assert mu.shape == (7,) and sigma.shape == (7, 7)
    assert abs(np.linalg.norm(mu[3:]) - 1.0) < 1e-9


def test_the_units_share_this_process_and_a_worker_and_each_figure_is_drawn_once(
    demo: tuple,
) -> None:
    import os

    recs, out, _ = demo
    tl = recs["timeline"]
    pids = {t.pid for _, t in tl["units"]}
    assert os.getpid() in pids and len(pids) == 2, pids  # 2 processes: this one and a worker
    want = {(p[0], kind) for k in ("a", "b", "c") for p in recs[k].plots
            for kind in (("2d", "3d") if p[5].with_3d else ("2d",))}
    assert want and set(tl["figures"]) == want
    names = {f"{n}.png" if kind == "2d" else f"{n}_3d.png" for n, kind in want}
    assert {p.name for p in (out / "plots").glob("*.png")} == names
