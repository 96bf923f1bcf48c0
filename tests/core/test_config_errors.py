"""Every registered backend's config errors name the rig file and the full key.

Generic over the registry: for each backend with a ``config_class``, every field is set in turn
to values of the right TOML type but doubtful content (empty, negative, out of range, too few
items, an unknown choice) and to values of the wrong type. Whatever the backend's own checks
(types, ranges, its ``__post_init__``) make of them, a refusal must be a ConfigError that says
``<rig file>: key 'devices.<name>...'`` and points inside that device's table.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal

import pytest

from tpc_hw.config import parse_rig
from tpc_hw.errors import ConfigError
from tpc_hw.registry import backend_names, get_backend

SOURCE = "rigs/bad-rig.toml"
DEVICE = "dev"


def _candidates(tp: Any, f: dataclasses.Field | None = None) -> list[Any]:
    """TOML values to try for a field annotated ``tp`` (good, doubtful and wrong ones)."""
    origin = typing.get_origin(tp)
    lo_hi = f.metadata.get("range") if f is not None else None
    if origin is Literal:
        return [*typing.get_args(tp), "no-such-choice", 3]
    if origin in (types.UnionType, typing.Union):
        return [v for a in typing.get_args(tp) if a is not type(None) for v in _candidates(a, f)]
    if origin is tuple:
        args = typing.get_args(tp)
        item = args[0] if len(args) == 2 and args[1] is Ellipsis else (args[0] if args else Any)
        one = _candidates(item, f)[0]
        return [[], [one], [one] * 2, [one] * 5, [one] * 100, "not an array"]
    if tp is bool:
        return [True, False, "yes"]
    if tp in (int, float):
        values: list[Any] = [0, -1, 1, 10**9, "x"]
        if lo_hi is not None:
            lo, hi = lo_hi
            values += [lo, hi, lo - 1, hi + 1]
        if tp is float:
            values = [float(v) if not isinstance(v, str) else v for v in values] + [math.nan]
        return values
    if tp is str:
        return ["", "x", "/", "127.0.0.1:0", "no-port", "/dev/null", 7]
    if dataclasses.is_dataclass(tp):
        return [{}, {"no_such_key": 1}, "not a table"]
    if origin is dict:
        return [{}, 1]
    return [1, "x"]


def _minimal(config_cls: type) -> dict[str, Any]:
    """Values for the required fields (the first candidate that the field's type accepts)."""
    hints = typing.get_type_hints(config_cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config_cls):
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            out[f.name] = _candidates(hints[f.name], f)[0]
    return out


def _configurable() -> list[str]:
    return sorted(n for n in backend_names()
                  if getattr(get_backend(n), "config_class", None) is not None)


def test_the_registry_has_configurable_backends_of_every_kind() -> None:
    names = _configurable()
    for expected in ("touchpad.evdev", "touchpad.serial", "icub.yarp", "roboskin.can",
                     "xsens.xbus", "sim.arm", "remote"):
        assert expected in names


@pytest.mark.parametrize("backend", _configurable())
def test_config_errors_name_the_rig_file_and_the_full_key(backend: str) -> None:
    config_cls = get_backend(backend).config_class
    hints = typing.get_type_hints(config_cls)
    fields = {f.name: f for f in dataclasses.fields(config_cls) if f.init}
    base = _minimal(config_cls)
    prefix = f"devices.{DEVICE}"
    refused = 0
    for name, f in fields.items():
        for value in _candidates(hints[name], f):
            table = {"backend": backend, **base, name: value}
            try:
                parse_rig({"devices": {DEVICE: table}}, source=SOURCE)
            except ConfigError as exc:
                refused += 1
                where = f"{backend}: {name} = {value!r} -> {exc}"
                assert exc.source == SOURCE, where
                assert exc.key == prefix or exc.key.startswith(prefix + "."), where
                assert str(exc).startswith(f"{SOURCE}: key '{exc.key}': "), where
                if exc.key != prefix:  # a key inside the table names one of its fields
                    field_name = exc.key[len(prefix) + 1:].split(".")[0].split("[")[0]
                    assert field_name in fields, where
            except Exception as exc:  # anything else escapes the rig check
                pytest.fail(f"{backend}: {name} = {value!r} raised {type(exc).__name__}: {exc}")
    assert refused > 0  # the candidates do reach the checks


@pytest.mark.parametrize(("backend", "table", "key"), [
    ("touchpad.evdev", {"paths": ["/dev/input/a"]}, "devices.dev.paths"),
    ("touchpad.evdev", {"scale_px": [1.0]}, "devices.dev.scale_px"),
    ("touchpad.serial", {"scale_px": [1.0, 2.0]}, "devices.dev.scale_px"),
    ("icub.yarp", {"name_server": "robot"}, "devices.dev.name_server"),
    ("icub.yarp", {"prefix": "icub/right_arm"}, "devices.dev.prefix"),
    ("icub.yarp", {"watchdog_s": 0.03, "stream_period_s": 0.04}, "devices.dev.stream_period_s"),
])
def test_touchpad_and_yarp_checks_keep_their_field_in_the_key(
    backend: str, table: dict[str, Any], key: str
) -> None:
    with pytest.raises(ConfigError) as info:
        parse_rig({"devices": {DEVICE: {"backend": backend, **table}}}, source=SOURCE)
    assert str(info.value).startswith(f"{SOURCE}: key '{key}': ")
    assert str(info.value).count("key '") == 1  # said once, in full
