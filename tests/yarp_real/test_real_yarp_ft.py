"""``icub.yarp_ft`` against a real YARP 3.5.0 ``analogServer`` + ``fakeAnalogSensor``.

Runs tests/yarp_real/real_ft_checks.py in a child pytest inside a new network and PID
namespace with only loopback (as test_real_yarp.py does for the controlboard). Without the YARP
build (tools/build_yarp.sh) the test is skipped with the reason, unless ``TPC_HW_YARP_REAL=1``:
then it builds and any problem fails the test.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest

from tests.yarp_real.test_real_yarp import CHILD_TIMEOUT_S, ROOT, _ensure_build


def test_ft_driver_against_real_yarp_350_analog_server() -> None:
    prefix = _ensure_build()
    for lib in ("yarp_analogServer.so", "yarp_fakeAnalogSensor.so"):
        if not (prefix / "lib" / "yarp" / lib).is_file():
            pytest.fail(f"{prefix} has no {lib}: rebuild with tools/build_yarp.sh")
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.fail("unshare and ip (util-linux, iproute2) are needed for the real-YARP test")
    inner = (f"ip link set lo up && exec {sys.executable} -m pytest -o addopts= -q -rA "
             "-p no:cacheprovider tests/yarp_real/real_ft_checks.py")
    env = {**os.environ, "TPC_HW_YARP_PREFIX": str(prefix)}
    proc = subprocess.run(["unshare", "--net", "--pid", "--fork", "--kill-child", "--mount-proc",
                           "--", "sh", "-c", inner], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    m = re.search(r"(\d+) passed", out)
    assert m and int(m.group(1)) == 4, out[-3000:]
    assert "skipped" not in out and "failed" not in out, out[-3000:]
