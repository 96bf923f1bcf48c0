"""Rig files: every mistake is a clear error naming the file, the key and what was expected."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from tpc_hw.config import load_rig, parse_dataclass, ranged
from tpc_hw.errors import ConfigError
from tpc_hw.kinds import all_kinds
from tpc_hw.registry import register_backend


@dataclass(frozen=True)
class _Inner:
    gain: float = ranged(1.0, 0.0, 10.0)


@dataclass(frozen=True)
class _Cfg:
    port: str
    rate_hz: float = ranged(100.0, 1.0, 1000.0)
    mode: Literal["a", "b"] = "a"
    ids: tuple[int, ...] = ()
    inner: _Inner = field(default_factory=_Inner)


def test_parse_dataclass_coerces_and_validates() -> None:
    cfg = parse_dataclass(
        _Cfg, {"port": "/dev/x", "rate_hz": 50, "ids": [1, 2], "inner": {"gain": 2}}
    )
    assert cfg == _Cfg("/dev/x", 50.0, "a", (1, 2), _Inner(2.0))
    assert isinstance(cfg.rate_hz, float)


@pytest.mark.parametrize(
    ("table", "key", "words"),
    [
        ({}, "dev.port", "missing required key"),
        ({"port": 3}, "dev.port", "expected str"),
        ({"port": "p", "rate_hz": 0.5}, "dev.rate_hz", "[1.0, 1000.0]"),
        ({"port": "p", "rate_hz": "fast"}, "dev.rate_hz", "expected float"),
        ({"port": "p", "mode": "c"}, "dev.mode", "'a' | 'b'"),
        ({"port": "p", "ids": [1, "x"]}, "dev.ids[1]", "expected int"),
        ({"port": "p", "rat_hz": 3}, "dev.rat_hz", "unknown key"),
        ({"port": "p", "inner": {"gain": 11}}, "dev.inner.gain", "[0.0, 10.0]"),
    ],
)
def test_parse_dataclass_errors_name_key_and_expectation(table: dict, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_dataclass(_Cfg, table, source="lab.toml", prefix="dev")
    msg = str(err.value)
    assert msg.startswith("lab.toml: ")
    assert f"key '{key}'" in msg
    assert words in msg


def test_default_rig_is_all_simulated() -> None:
    rig = load_rig()
    assert rig.meta.clock == "sim"
    assert {d.backend.split(".")[0] for d in rig.devices.values()} == {"sim"}
    assert set(rig.by_protocol("arm")) == {"right_arm", "left_arm"}
    assert set(rig.by_protocol("imu")) == {"imu", "imu_left"}
    # every device kind, from the kinds table (a new kind's sim backend joins the default rig)
    assert {d.protocol for d in rig.devices.values()} == set(all_kinds())


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (
            '[devices.arm]\nbackend = "sim.nope"\n',
            ["key 'devices.arm.backend'", "unknown backend 'sim.nope'", "sim.arm"],
        ),
        ("[devices.arm]\nside = 'right'\n", ["key 'devices.arm.backend'", "missing required key"]),
        (
            '[devices.arm]\nbackend = "sim.arm"\nside = "middle"\n',
            ["key 'devices.arm.side'", "'right' | 'left'"],
        ),
        (
            '[devices.arm]\nbackend = "sim.arm"\nrate_hz = -5.0\n',
            ["key 'devices.arm.rate_hz'", "expected a value in"],
        ),
        (
            '[devices.arm]\nbackend = "sim.arm"\nwatchdog = 0.1\n',
            ["key 'devices.arm.watchdog'", "unknown key"],
        ),
        (
            '[rig]\nclock = "wall"\n[devices.arm]\nbackend = "sim.arm"\n',
            ["key 'rig.clock'", "'sim' | 'monotonic'"],
        ),
        ('[rgi]\nname = "x"\n', ["key 'rgi'", "unknown section"]),
        ("[rig]\nname = \n", ["not valid TOML"]),
        ("[rig]\nname = 'x'\n", ["key 'devices'", "at least one"]),
    ],
)
def test_bad_rig_files_give_clear_errors(tmp_path: Path, text: str, words: list[str]) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_rig(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ")
    for w in words:
        assert w in msg


def test_missing_rig_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read rig file"):
        load_rig(tmp_path / "nope.toml")


def test_runtime_registered_backend_is_usable_in_a_rig(tmp_path: Path) -> None:
    from tpc_hw.interfaces import Device

    @dataclass(frozen=True)
    class PluginCfg:
        gain: float = ranged(1.0, 0.0, 2.0)

    class Plugin(Device):
        protocol = "touchpads"
        config_class = PluginCfg

    register_backend("thirdparty.pads", Plugin)
    try:
        rig = load_rig(_write(tmp_path, '[devices.p]\nbackend = "thirdparty.pads"\ngain = 1.5\n'))
        assert rig.devices["p"].config == PluginCfg(1.5)
    finally:
        from tpc_hw import registry

        registry._extra.pop("thirdparty.pads")


def test_entry_point_backends_are_found(monkeypatch: pytest.MonkeyPatch) -> None:
    """Third-party packages register backends through the `tpc_hw.backends` entry-point group."""
    from importlib import metadata

    from tpc_hw import registry

    ep = metadata.EntryPoint(
        name="acme.pads",
        value="tpc_hw.sim_backends.touchpads:SimTouchpads",
        group=registry.ENTRY_POINT_GROUP,
    )
    real = metadata.entry_points

    def fake(**kw):
        if kw.get("group") == registry.ENTRY_POINT_GROUP:
            return metadata.EntryPoints([ep])
        return real(**kw)

    monkeypatch.setattr(registry.metadata, "entry_points", fake)
    assert registry.backend_names()["acme.pads"] == ep.value
    assert registry.get_backend("acme.pads").__name__ == "SimTouchpads"
    assert "sim.arm" in registry.backend_names()  # built-ins stay
