"""The command line as a user meets it (the installed package: test_packaging.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tpc_hw.cli import COMMAND_MODULES

ROOT = Path(__file__).resolve().parents[2]


def _tpc(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tpc_hw", *args], capture_output=True, text=True, timeout=120, **kw
    )


def test_help_lists_every_command() -> None:
    out = _tpc("--help")
    assert out.returncode == 0
    for name in COMMAND_MODULES:
        assert name in out.stdout


def test_rig_check_accepts_the_default_rig() -> None:
    out = _tpc("rig", "check")
    assert out.returncode == 0, out.stderr
    assert "right_arm" in out.stdout and out.stdout.strip().endswith("OK")


def test_rig_check_names_file_key_and_expectation(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[devices.right_arm]\nbackend = "sim.arm"\nrate_hz = "fast"\n')
    out = _tpc("rig", "check", str(bad))
    assert out.returncode == 2  # bad input
    assert f"{bad}: key 'devices.right_arm.rate_hz': expected float" in out.stderr
    assert "Traceback" not in out.stderr
