"""`tpc-hw demo --quick` reproduces the papers' qualitative findings (seed 002, Ch. 2-3).

The quick variant runs once for the module (about half a minute on the simulated clock); each
test checks one finding on its records and the report folder it wrote.
"""

from __future__ import annotations

import io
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


def _full(recs: dict, key: str) -> float:
    return float(
        np.mean([r["full"] for (_, k), runs in recs["a"].rows.items() if k == key for r in runs])
    )


def test_tactile_refinement_beats_four_demonstrations(demo: tuple) -> None:
    recs, _, _ = demo
    assert _full(recs, "4d'") > _full(recs, "4d")


def test_eight_demonstrations_do_not_beat_refinement(demo: tuple) -> None:
    recs, _, _ = demo
    assert _full(recs, "8d") <= _full(recs, "4d'")


def test_refinement_narrows_and_more_teleoperation_widens_the_envelope(demo: tuple) -> None:
    recs, _, _ = demo
    std = {
        k: np.mean(
            [r["std"][0] for (_, kk), runs in recs["a"].rows.items() if kk == k for r in runs]
        )
        for k in ("4d", "4d'", "8d")
    }
    assert std["4d'"] < std["4d"] < std["8d"]


def test_reuse_takes_a_policy_from_about_zero_to_at_least_80_percent(demo: tuple) -> None:
    rows = demo[0]["b"].rows
    for label in ("c", "r"):
        assert max(rows[("before", label)]) <= 0.1, (
            f"the previous policy already solved task {label}"
        )
        assert min(r["full"] for r in rows[("chain", f"pi_{label}")]) >= 0.8
    # mirroring the right-arm tray policy puts the left hand on the left tray grasp
    assert min(r["mean"] for r in rows[("chain", "pi_l")]) == 1.0


def test_delta_lambda_shortens_the_executions_from_far_starts(demo: tuple) -> None:
    lengths = demo[0]["c"].rows
    assert lengths, "no starting position was run"
    for start, (lam, lam_c) in lengths.items():
        assert lam < 1.0 and lam_c < 1.0, f"{start}: {lam:.2f}, {lam_c:.2f}"


def test_report_folder_has_tables_plots_datasets_and_policies(demo: tuple) -> None:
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
    assert "Table 3.2" in readme and "paper" in readme
    assert "report written to" in log


def test_saved_policies_load_and_predict(demo: tuple) -> None:
    from tpc_hw.policy.tpc import Policy

    _, out, _ = demo
    path = next((out / "policies").glob("ball_4d.npz"))
    policy = Policy.load(path)
    mu, sigma = policy.predict(policy.duration_s)
    assert mu.shape == (7,) and sigma.shape == (7, 7)
    assert abs(np.linalg.norm(mu[3:]) - 1.0) < 1e-9
