"""The README's results block is the one `tpc-hw demo --readme-table` generates from the committed
reference report (no static figures)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tpc_hw.sim_backends.lab.readme import load_report, readme_block, readme_table

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "docs" / "reference_report"


def test_readme_results_block_matches_the_reference_report() -> None:
    readme = (ROOT / "README.md").read_text()
    assert readme_block(readme) == readme_table(REFERENCE), (
        "README.md's demo results differ from `tpc-hw demo --readme-table docs/reference_report`;"
        " paste the command's output between the markers"
    )


def test_the_reference_report_rests_on_several_seeds() -> None:
    rep = load_report(REFERENCE)
    assert len(rep["seeds"]) >= (5 if rep["variant"] == "full" else 3)
    assert rep["findings"] and all(f["n"] == len(rep["seeds"]) for f in rep["findings"])
    for variant in rep["sensitivity"].values():  # the full variant's sensitivity section
        assert {f["key"] for f in variant} >= {"refinement_beats_4d", "reuse_reaches_80"}
    if rep["variant"] == "full":
        assert len(rep["sensitivity"]) >= 6 and len(rep["sensitivity_seeds"]) >= 3


def test_the_cli_prints_the_block() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "tpc_hw", "demo", "--readme-table", str(REFERENCE)],
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout
    assert out == readme_table(REFERENCE)
