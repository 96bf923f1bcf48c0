"""Backend registry: names -> backend classes.

Built-in backends are listed here as ``"module:Class"`` strings and imported on first use, so
importing the registry never pulls in python-can, pyserial or zenoh. Third-party backends
register through the entry-point group ``tpc_hw.backends`` (name = backend name, value =
``"package.module:Class"``). A backend class subclasses :class:`tpc_hw.interfaces.Device`, sets
``protocol`` and ``config_class`` (a frozen dataclass parsed from the rig file).
"""

from __future__ import annotations

import importlib
from importlib import metadata

from tpc_hw.errors import ConfigError

ENTRY_POINT_GROUP = "tpc_hw.backends"

BUILTIN_BACKENDS: dict[str, str] = {
    "sim.arm": "tpc_hw.sim_backends.arm:SimArm",
    "sim.touchpads": "tpc_hw.sim_backends.touchpads:SimTouchpads",
    "sim.skin": "tpc_hw.sim_backends.skin:SimSkin",
    "sim.imu": "tpc_hw.sim_backends.imu:SimImu",
    "sim.ft": "tpc_hw.sim_backends.ft:SimForceTorque",
    "touchpad.evdev": "tpc_hw.drivers.touchpad.driver:EvdevTouchpads",
    "touchpad.serial": "tpc_hw.drivers.touchpad.driver:SerialTouchpads",
    "icub.yarp": "tpc_hw.drivers.yarp.controlboard:IcubYarpArm",
    "icub.yarp_ft": "tpc_hw.drivers.yarp.ft:IcubYarpFt",
    "roboskin.can": "tpc_hw.drivers.roboskin.driver:RoboskinCan",
    "xsens.xbus": "tpc_hw.drivers.xsens.driver:XsensXbus",
    "remote": "tpc_hw.transport.remote:RemoteDevice",
    "replay": "tpc_hw.recording.replay:ReplayDevice",
}

_extra: dict[str, str | type] = {}


def register_backend(name: str, target: str | type) -> None:
    """Register a backend at run time (tests, plugins loaded by hand)."""
    _extra[name] = target


def backend_names() -> dict[str, str]:
    """Every known backend name -> its target, built-ins, entry points and run-time ones."""
    names: dict[str, str] = dict(BUILTIN_BACKENDS)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        names.setdefault(ep.name, ep.value)
    for name, target in _extra.items():
        names[name] = (
            target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"
        )
    return names


def _load(target: str) -> type:
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj  # type: ignore[return-value]


def get_backend(name: str, *, source: str = "", key: str = "") -> type:
    """The backend class registered under ``name``; ConfigError naming the choices if unknown."""
    if name in _extra and not isinstance(_extra[name], str):
        return _extra[name]  # type: ignore[return-value]
    names = backend_names()
    if name not in names:
        raise ConfigError(
            f"unknown backend {name!r}; expected one of: {', '.join(sorted(names))}",
            source=source,
            key=key,
        )
    return _load(names[name])


def backends_for_protocol(protocol: str) -> list[str]:
    """Names of the registered backends implementing ``protocol`` (imports them)."""
    out = []
    for name in sorted(backend_names()):
        cls = get_backend(name)
        if getattr(cls, "protocol", None) == protocol:
            out.append(name)
    return out
