"""The command line and the installed package layout, as a user meets them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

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
    assert out.returncode == 1
    assert f"{bad}: key 'devices.right_arm.rate_hz': expected float" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.slow
def test_plain_install_maps_the_top_level_folders(tmp_path: Path) -> None:
    """`pip install .` (not editable) puts drivers/, sim_backends/, calibration/ under tpc_hw."""
    src = tmp_path / "src"
    shutil.copytree(
        ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "reports", "*.egg-info")
    )
    wheel_dir = tmp_path / "wheel"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(src),
        ],
        check=True,
        timeout=300,
        capture_output=True,
    )
    (wheel,) = wheel_dir.glob("tpc_hw-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in (
        "tpc_hw/drivers/__init__.py",
        "tpc_hw/sim_backends/__init__.py",
        "tpc_hw/calibration/__init__.py",
        "tpc_hw/rigs/default.toml",
    ):
        assert pkg in names
    assert not any(
        n.startswith(("drivers/", "sim_backends/", "calibration/", "tests/")) for n in names
    )
    venv = tmp_path / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120
    )
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        timeout=300,
        capture_output=True,
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(target)
    out = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            "import tpc_hw.drivers, tpc_hw.sim_backends, tpc_hw.calibration, tpc_hw\n"
            "print(tpc_hw.drivers.__file__)",
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert str(target) in out.stdout
