"""``icub.yarp_ft`` against a real YARP 3.5.0 ``analogServer`` + ``fakeAnalogSensor``.

Runs tests/yarp_real/real_ft_checks.py in a child pytest inside a new network and PID
namespace with only loopback (as test_real_yarp.py does for the controlboard). Without the YARP
build (tools/build_yarp.sh) the test is skipped with the reason, unless ``TPC_HW_YARP_REAL=1``:
then it builds and any problem fails the test.
"""

from __future__ import annotations

import re

import pytest

from tests.yarp_real.test_real_yarp import _ensure_build, pytest_in_namespace


def test_ft_driver_against_real_yarp_350_analog_server() -> None:
    prefix = _ensure_build()
    for lib in ("yarp_analogServer.so", "yarp_fakeAnalogSensor.so"):
        if not (prefix / "lib" / "yarp" / lib).is_file():
            pytest.fail(f"{prefix} has no {lib}: rebuild with tools/build_yarp.sh")
    out = pytest_in_namespace("tests/yarp_real/real_ft_checks.py",
                              {"TPC_HW_YARP_PREFIX": str(prefix)})
    m = re.search(r"(\d+) passed", out)
    assert m and int(m.group(1)) == 4, out[-3000:]
    assert "skipped" not in out and "failed" not in out, out[-3000:]
