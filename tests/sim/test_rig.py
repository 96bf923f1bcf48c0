"""The sim sensors as a rig builds them: registry names, config tables, range errors."""

from __future__ import annotations

import pytest

from tpc_hw.clock import SimClock
from tpc_hw.config import build_device, load_rig, parse_rig
from tpc_hw.errors import ConfigError


@pytest.mark.parametrize("name", sorted(load_rig().devices))
def test_default_rig_builds_and_reads(name: str) -> None:
    """Every device of the embedded default rig (one a kind at least) is a sim that reads OK."""
    rig = load_rig()
    spec = rig.devices[name]
    assert spec.backend == f"sim.{spec.protocol}"
    dev = build_device(spec, SimClock(), seed=rig.meta.seed)
    with dev:
        assert dev.read().stamp.ok


@pytest.mark.parametrize(
    ("backend", "table", "key"),
    [
        ("sim.touchpads", {"rate_hz": -1.0}, "rate_hz"),
        ("sim.touchpads", {"faults": {"drop_prob": 2.0}}, "faults.drop_prob"),
        ("sim.imu", {"side": "middle"}, "side"),
        ("sim.imu", {"mount_about_long_axis_rad": [0.0, 9.0, 0.0]}, "mount_about_long_axis_rad"),
        ("sim.skin", {"n_dead_taxels": 400}, "n_dead_taxels"),
        ("sim.skin", {"noise": 1.0}, "noise"),
    ],
)
def test_bad_parameters_name_the_key(backend: str, table: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=f"devices.dev.{key}"):
        parse_rig({"devices": {"dev": {"backend": backend, **table}}})


def test_parameters_reach_the_device() -> None:
    rig = parse_rig({"devices": {
        "imu": {"backend": "sim.imu", "side": "left", "rate_hz": 50.0},
        "pads": {"backend": "sim.touchpads", "faults": {"fail_on_read": 2}},
    }})
    imu = build_device(rig.devices["imu"], SimClock())
    assert imu.arm.side == "left" and imu.period_ns == 20_000_000
    assert build_device(rig.devices["pads"], SimClock()).faults.fail_on_read == 2
