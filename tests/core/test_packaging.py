"""What a plain (not editable) install of tpc-hw contains, and that it runs.

The source folders and where they install come from ``PACKAGE_DIRS`` in setup.py (read, not
imported), so a new folder or sub-package is covered without editing this test.
"""

from __future__ import annotations

import ast
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.transport.daemons import Daemon

ROOT = Path(__file__).resolve().parents[2]
SKIP_PARTS = {"__pycache__"}


def package_dirs() -> dict[str, str]:
    """setup.py's ``PACKAGE_DIRS``: import name -> source folder."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "PACKAGE_DIRS" for t in node.targets
        ):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py defines no PACKAGE_DIRS")


def source_files() -> dict[str, Path]:
    """Every file of the installable source tree -> its path inside the wheel."""
    out: dict[str, Path] = {}
    for package, folder in package_dirs().items():
        base = ROOT / folder
        for path in base.rglob("*"):
            rel = path.relative_to(base)
            if not path.is_file() or SKIP_PARTS & set(rel.parts) or path.suffix == ".pyc":
                continue
            out["/".join((*package.split("."), *rel.parts))] = path
    return out


def test_every_source_folder_with_modules_is_a_package() -> None:
    """find_packages only sees folders with __init__.py; a folder without one is left out of
    the wheel (tpc_hw/transport was)."""
    missing = []
    for folder in package_dirs().values():
        for d in [ROOT / folder, *(p for p in (ROOT / folder).rglob("*") if p.is_dir())]:
            if SKIP_PARTS & set(d.parts):
                continue
            if any(d.glob("*.py")) and not (d / "__init__.py").is_file():
                missing.append(str(d.relative_to(ROOT)))
    assert not missing, f"folders with modules but no __init__.py: {missing}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "reports", "*.egg-info", "__pycache__"))
    out = tmp / "dist"
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(out), str(src)],
        capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (whl,) = out.glob("tpc_hw-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_ships_every_file_of_the_source_tree(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = source_files()
    assert len(expected) > 50  # the tree is what we think it is
    missing = sorted(set(expected) - names)
    assert not missing, f"not in the wheel: {missing}"
    # the remapped folders install under tpc_hw only, and no test code ships
    tops = {n.split("/", 1)[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"tpc_hw"}


def _fresh_venv(tmp: Path, wheel: Path) -> Path:
    """A new venv with the wheel installed (not editable); its dependencies come from this
    interpreter's site-packages through a .pth line (no download, no tpc_hw from there: the
    project's editable hook is a .pth file of that folder, which a .pth line does not run)."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    res = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
         "--no-deps", "--no-index", "-q", str(wheel)],
        capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (purelib,) = (venv / "lib").glob("python3*/site-packages")
    (purelib / "zz_tpc_hw_test_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return venv


CLIENT = """
import sys, time
import tpc_hw, tpc_hw.transport
from tpc_hw.clock import MonotonicClock
from tpc_hw.config import build_device, load_rig
from tpc_hw.samples import Status
rig = load_rig(sys.argv[1])
dev = build_device(rig.devices["far_imu"], MonotonicClock())
with dev:
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        s = dev.read()
        if s.stamp.status is Status.OK:
            break
        time.sleep(0.02)
    print(type(dev).__name__, s.stamp.status.name, s.stamp.seq)
print(tpc_hw.__file__)
print(tpc_hw.transport.__file__)
"""


@pytest.mark.slow
@pytest.mark.integration
def test_installed_wheel_serves_a_sim_device_read_through_a_remote_proxy(
    tmp_path: Path, wheel: Path
) -> None:
    from tpc_hw.transport.zenoh_config import free_port

    venv = _fresh_venv(tmp_path, wheel)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rig = tmp_path / "pkgrig.toml"
    rig.write_text(
        '[rig]\nname = "pkgrig"\nclock = "monotonic"\n\n'
        '[devices.imu]\nbackend = "sim.imu"\n\n'
        '[devices.far_imu]\nbackend = "remote"\nprotocol = "imu"\ndevice = "imu"\n'
        f'rig = "pkgrig"\nconnect = ["{endpoint}"]\nopen_timeout_s = 20.0\n')
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    with Daemon(rig, ["imu"], endpoint, command=[str(venv / "bin" / "tpc-hw")], env=env,
                cwd=tmp_path) as daemon:
        daemon.wait_ready(30.0)
        client = subprocess.run([str(venv / "bin" / "python"), "-c", CLIENT, str(rig)],
                                capture_output=True, text=True, env=env, cwd=tmp_path,
                                timeout=60)
        code = daemon.terminate()
        log = daemon.log()
    assert client.returncode == 0, client.stderr
    summary, pkg_file, transport_file = client.stdout.strip().splitlines()[-3:]
    kind, status, seq = summary.split()
    assert (kind, status) == ("RemoteImu", "OK") and int(seq) >= 0
    for f in (pkg_file, transport_file):  # imported from the installed wheel, not the sources
        assert Path(f).resolve().is_relative_to(venv.resolve()), f
    # SIGTERM ends `serve` cleanly with 128 + 15 (issue 12: a signal is never a success)
    assert code == 143, log
