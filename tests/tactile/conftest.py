"""Shared fixture: one scripted labelling session (sim skin + sim teacher), made once."""

from __future__ import annotations

import pytest

from tpc_hw.calibration.label_tool import run_scripted
from tpc_hw.tactile.dataset import load_recording


@pytest.fixture(scope="session")
def sim_session(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("skin") / "session.jsonl"
    summary = run_scripted(str(path), examples=12, seed=11)
    return path, summary, load_recording(path)
