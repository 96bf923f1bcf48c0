"""The contract suite and the driver checks against a real YARP 3.5.0 peer.

Runs a child pytest inside a new network namespace that has only loopback (``unshare -n``,
``ip link set lo up``), where tests/yarp_real/peer.py starts yarpserver and yarpdev (the YARP
build from tools/build_yarp.sh, cached outside the repository). Without that build the test is
skipped with the reason and the command to build it (about 12 minutes on 2 cores), unless
``TPC_HW_YARP_REAL=1`` asks for it: then it builds and any problem fails the test.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.yarp_real.peer import default_prefix, is_built

ROOT = Path(__file__).resolve().parents[2]
CHILD_TIMEOUT_S = 600


def _ensure_build() -> Path:
    prefix = default_prefix()
    if is_built(prefix):
        return prefix
    if os.environ.get("TPC_HW_YARP_REAL") != "1":
        pytest.skip(f"real YARP 3.5 is not built in {prefix}: run tools/build_yarp.sh "
                    "(~12 min on 2 cores, cached) or set TPC_HW_YARP_REAL=1")
    subprocess.run([str(ROOT / "tools" / "build_yarp.sh")], check=True, timeout=3600,
                   env={**os.environ, "TPC_HW_YARP_PREFIX": str(prefix)})
    assert is_built(prefix)
    return prefix


def pytest_in_namespace(args: str, env: dict[str, str]) -> str:
    """Run ``pytest ARGS`` in a child with its own network namespace (loopback only) and PID
    namespace (when the child pytest ends, however it ends, the kernel kills every YARP process
    it left behind); its output, after asserting it exited 0."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.fail("unshare and ip (util-linux, iproute2) are needed for the real-YARP test")
    inner = (f"ip link set lo up && exec {sys.executable} -m pytest -o addopts= -q -rA "
             f"-p no:cacheprovider {args}")
    proc = subprocess.run(["unshare", "--net", "--pid", "--fork", "--kill-child", "--mount-proc",
                           "--", "sh", "-c", inner], cwd=ROOT, env={**os.environ, **env},
                          capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    return out


def test_contract_suite_and_driver_checks_against_real_yarp_350() -> None:
    prefix = _ensure_build()
    out = pytest_in_namespace(
        "-k 'icub.yarp.real or real_checks' tests/contract/test_contract.py "
        "tests/yarp_real/real_checks.py", {"TPC_HW_YARP_REAL_PEER": "1",
                                           "TPC_HW_YARP_PREFIX": str(prefix)})
    m = re.search(r"(\d+) passed", out)
    assert m and int(m.group(1)) >= 15, out[-3000:]  # 10 contract + 5 driver checks
    assert "skipped" not in out and "failed" not in out, out[-3000:]
