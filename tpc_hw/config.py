"""Rig files (TOML) parsed into typed, validated configurations.

A rig names its devices, each with a backend and that backend's parameters::

    [rig]
    name = "default"
    clock = "sim"            # "sim" | "monotonic"
    seed = 0

    [devices.right_arm]
    backend = "sim.arm"
    side = "right"
    model = "icub-v2.5"      # the robot model: URDF and default limits (tpc_hw.robot.models)

Backend parameters are the fields of the backend's frozen ``config_class`` dataclass. One key
belongs to every device table, not to its backend: ``mounted_on = "right_arm"`` says which arm
of the rig a touchpad, skin patch or other sensor is mounted on (its corrections go to that
arm; it must name an arm device of the same rig). Field
metadata may carry ``range=(lo, hi)`` (inclusive) and ``choices=(...)``; :func:`parse_dataclass`
checks types, ranges, choices, unknown and missing keys, and every error names the file, the
key and what was expected. Other top-level sections (``[loop]``, ``[transport]``, ...) are parsed
by the modules that own them, listed in :data:`SECTIONS`.
"""

from __future__ import annotations

import dataclasses
import importlib
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from tpc_hw.errors import ConfigError

DEFAULT_RIG = "default"

SECTIONS: dict[str, str] = {
    # section name -> "module:Dataclass" that parses it (owned by that module)
    "control": "tpc_hw.control.settings:ControlConfig",
    "transport": "tpc_hw.transport.zenoh_config:TransportConfig",
}


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array of {_describe(args[0])}"
        return f"array of {len(args)} values"
    if tp is type(None):
        return "nothing (omit the key)"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str, source: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert TOML types to it."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
    elif origin in (types.UnionType, typing.Union):
        for arg in typing.get_args(tp):
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where, source)
            except ConfigError:
                continue
    elif origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, list):
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(
                    _coerce(v, args[0], f"{where}[{i}]", source) for i, v in enumerate(value)
                )
            if len(value) == len(args):
                return tuple(
                    _coerce(v, a, f"{where}[{i}]", source)
                    for i, (v, a) in enumerate(zip(value, args, strict=True))
                )
    elif origin is dict:
        if isinstance(value, dict):
            return dict(value)
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif dataclasses.is_dataclass(tp):
        if isinstance(value, dict):
            return parse_dataclass(tp, value, source=source, prefix=where)
    raise ConfigError(f"expected {_describe(tp)}, got {value!r}", source=source, key=where)


def parse_dataclass(cls: type, data: dict[str, Any], *, source: str = "", prefix: str = "") -> Any:
    """Build the dataclass ``cls`` from a TOML table, validating every key."""
    if not isinstance(data, dict):
        what = f"a [{prefix}] table" if prefix else "a table"
        raise ConfigError(f"expected {what}, got {data!r}", source=source, key=prefix)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise ConfigError(
                f"unknown key; expected one of: {', '.join(sorted(fields)) or '(none)'}",
                source=source,
                key=f"{prefix}.{key}" if prefix else key,
            )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        where = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(
                    f"missing required key ({_describe(hints[name])})", source=source, key=where
                )
            continue
        value = _coerce(data[name], hints[name], where, source)
        lo_hi = f.metadata.get("range")
        if lo_hi is not None:
            lo, hi = lo_hi
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                if v is not None and not (lo <= v <= hi):
                    raise ConfigError(
                        f"expected a value in [{lo}, {hi}], got {v!r}", source=source, key=where
                    )
        choices = f.metadata.get("choices")
        if choices is not None and value not in choices:
            raise ConfigError(
                f"expected one of {list(choices)}, got {value!r}", source=source, key=where
            )
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.source:
            raise
        # raised by the config's own checks, keyed relative to its table: locate it in the file
        detail = str(exc).removeprefix(f"key '{exc.key}': ") if exc.key else str(exc)
        key = ".".join(k for k in (prefix, exc.key) if k)
        raise ConfigError(detail, source=source, key=key) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc), source=source, key=prefix) from exc


def ranged(default: Any, lo: float, hi: float, doc: str = "") -> Any:
    """A dataclass field with an inclusive range checked by :func:`parse_dataclass`."""
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


# -- rig ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigMeta:
    name: str = "default"
    clock: Literal["sim", "monotonic"] = "sim"
    seed: int = ranged(0, 0, 2**31 - 1, "seed of the simulated devices (non-negative)")


@dataclass(frozen=True)
class DeviceSpec:
    """One ``[devices.NAME]`` table: the backend name and its parsed config."""

    name: str
    backend: str
    protocol: str
    config: Any
    mounted_on: str | None = None
    """The arm device this device is mounted on (``mounted_on`` key), or None."""


@dataclass(frozen=True)
class Rig:
    meta: RigMeta
    devices: dict[str, DeviceSpec]
    sections: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def by_protocol(self, protocol: str) -> dict[str, DeviceSpec]:
        return {n: d for n, d in self.devices.items() if d.protocol == protocol}


def parse_rig(data: dict[str, Any], *, source: str = "<rig>") -> Rig:
    from tpc_hw.registry import get_backend

    allowed = {"rig", "devices", *SECTIONS}
    for key in data:
        if key not in allowed:
            raise ConfigError(
                f"unknown section; expected one of: {', '.join(sorted(allowed))}",
                source=source,
                key=key,
            )
    meta = parse_dataclass(RigMeta, data.get("rig", {}), source=source, prefix="rig")
    devices: dict[str, DeviceSpec] = {}
    raw_devices = data.get("devices", {})
    if not isinstance(raw_devices, dict) or not raw_devices:
        raise ConfigError(
            "expected at least one [devices.NAME] table", source=source, key="devices"
        )
    for dev_name, table in raw_devices.items():
        prefix = f"devices.{dev_name}"
        if not isinstance(table, dict):
            raise ConfigError("expected a table", source=source, key=prefix)
        table = dict(table)
        mounted_on = table.pop("mounted_on", None)
        if mounted_on is not None and not isinstance(mounted_on, str):
            raise ConfigError(
                f"expected the name of an arm device (a string), got {mounted_on!r}",
                source=source,
                key=f"{prefix}.mounted_on",
            )
        backend = table.pop("backend", None)
        if not isinstance(backend, str):
            raise ConfigError(
                "missing required key 'backend' (a backend name, e.g. 'sim.arm')",
                source=source,
                key=f"{prefix}.backend",
            )
        cls = get_backend(backend, source=source, key=f"{prefix}.backend")
        config_cls = getattr(cls, "config_class", None)
        if config_cls is None:
            if table:
                raise ConfigError(
                    f"backend {backend!r} takes no parameters", source=source, key=prefix
                )
            config = None
        else:
            config = parse_dataclass(config_cls, table, source=source, prefix=prefix)
        # proxies of any protocol (``remote``, ``replay``) name it in their config
        protocol = cls.protocol_for(config) if hasattr(cls, "protocol_for") else cls.protocol
        devices[dev_name] = DeviceSpec(dev_name, backend, protocol, config, mounted_on)
    arms = [n for n, d in devices.items() if d.protocol == "arm"]
    for dev_name, spec in devices.items():
        if spec.mounted_on is None:
            continue
        if spec.protocol == "arm" or spec.mounted_on not in arms:
            what = "an arm is not mounted on another device" if spec.protocol == "arm" else (
                f"no arm device {spec.mounted_on!r} in this rig; its arms: "
                f"{', '.join(arms) or 'none'}"
            )
            raise ConfigError(what, source=source, key=f"devices.{dev_name}.mounted_on")
    sections: dict[str, Any] = {}
    for key, target in SECTIONS.items():
        module_name, _, attr = target.partition(":")
        section_cls = getattr(importlib.import_module(module_name), attr)
        sections[key] = parse_dataclass(section_cls, data.get(key, {}), source=source, prefix=key)
    return Rig(meta, devices, sections, source)


def load_rig(path: str | Path | None = None) -> Rig:
    """Load a rig file; ``None`` or ``"default"`` is the embedded all-simulated rig."""
    if path is None or str(path) in {DEFAULT_RIG, "builtin:default"}:
        text = resources.files("tpc_hw").joinpath("rigs/default.toml").read_text()
        source = "builtin:default"
    else:
        p = Path(path)
        source = str(p)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read rig file: {exc.strerror}", source=source) from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"not valid UTF-8 (TOML files are UTF-8): byte {exc.start}: "
                              f"{exc.reason}", source=source) from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=source) from exc
    return parse_rig(data, source=source)


def build_device(spec: DeviceSpec, clock: Any, *, seed: int = 0) -> Any:
    """Instantiate (not open) the backend of one device spec on the given clock."""
    from tpc_hw.registry import get_backend

    cls = get_backend(spec.backend)
    return cls(spec.config, clock=clock, name=spec.name, seed=seed)
