"""How ``tpc-hw demo`` shares its work: a spawned worker imports only the simulation, and the
report's figures are drawn once each, after the units that make them (the units themselves are
replaced by small stand-ins here; ``test_demo_quick`` runs the real ones)."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tpc_hw.sim_backends.lab import demo
from tpc_hw.sim_backends.lab import experiments as ex
from tpc_hw.sim_backends.lab.plots import PlotMeta

REPORT_ONLY = ("scipy.stats", "matplotlib", "sklearn")
"""What only the report (statistics, figures) or the skin experiment (e) needs."""


def test_a_worker_imports_the_simulation_but_not_the_reports_statistics_or_matplotlib() -> None:
    # what a spawned worker runs before its first unit: the demo module (its job functions
    # are pickled by reference) and prepare_worker
    code = (
        "import sys\n"
        "import tpc_hw.sim_backends.lab.demo as d\n"
        f"light = [m for m in {REPORT_ONLY!r} if m in sys.modules]\n"
        "d.prepare_worker()\n"
        f"print(light, [m for m in {REPORT_ONLY!r} if m in sys.modules],"
        " 'tpc_hw.sim_backends.lab.experiments' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == "[] [] True", out


def _entry(name: str, with_3d: bool) -> tuple[Any, ...]:
    return (name, name, [], [], [], PlotMeta("ball", with_3d=with_3d))


def test_each_figure_is_drawn_once_after_the_unit_that_makes_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    units = demo.plan(ex.QUICK, full=False, sensitivity=None)
    marked = [u for u in units if u.figures]
    assert marked and all(u.seed == min(ex.QUICK.seeds) for u in marked)
    events: list[tuple[str, Any]] = []

    def fake_unit(unit: demo.Unit, rig: Any = None, on_lab: Any = None) -> tuple:
        events.append(("unit", unit))
        rec = ex.Record()
        tag = f"{unit.kind}{unit.task}_{unit.seed}"
        rec.plots = [_entry(f"{tag}_x", True), _entry(f"{tag}_y", False)]
        return unit, [("", {"a": rec})], demo.UnitTiming(0, 0.0, 0.0, 0.0, 0.0)

    def fake_figure(folder: Path, job: demo.FigureJob) -> tuple:
        events.append(("figure", job.key))
        return job, demo.UnitTiming(0, 0.0, 0.0, 0.0, 0.0)

    monkeypatch.setattr(demo, "run_unit", fake_unit)
    monkeypatch.setattr(demo, "draw_figure", fake_figure)
    bar = demo.ProgressBar(io.StringIO(), sum(u.cost for u in units), len(units))
    results, timings, drawn = demo.execute_units(units, None, bar, plots_dir=tmp_path)

    assert [r[0] for r in results] == units  # the results in plan order
    figures = [k for kind, k in events if kind == "figure"]
    want = {(f"{u.kind}{u.task}_{u.seed}_{s}", k) for u in marked
            for s, k in (("x", "3d"), ("x", "2d"), ("y", "2d"))}
    assert sorted(figures) == sorted(want) and set(drawn) == want  # each once, only these
    for u in marked:  # a unit's figures come after it
        tag = f"{u.kind}{u.task}_{u.seed}"
        first = min(i for i, (kind, k) in enumerate(events) if kind == "figure"
                    and k[0].startswith(tag + "_"))
        assert events.index(("unit", u)) < first
    # no unit waits behind a figure: the figures join the end of the queue
    last_unit = max(i for i, (kind, _) in enumerate(events) if kind == "unit")
    assert all(kind == "figure" for kind, _ in events[last_unit + 1:])
    assert "elapsed" in bar.stream.getvalue() and "left" in bar.stream.getvalue()
