"""Open a rig's devices by protocol, on the rig's clock, and close them whatever happens.

::

    with RigSession.open("lab.toml", only=("arm", "touchpads")) as rig:
        arm = rig.arm("right")          # by side, by device name, or the only arm
        pads = rig.first("touchpads")   # None if the rig has none
        loop = TpcLoop(arm, policy, model=..., ik=..., clock=rig.clock,
                       config=rig.control.loop)

The clock comes from ``[rig] clock`` (``"sim"`` or ``"monotonic"``) and is shared by every
device and the loop, so a simulated rig runs faster than real time and deterministically
(devices are seeded from ``[rig] seed`` plus their order). Devices are opened (INACTIVE: never
moving) on entry and closed in reverse order on exit; the arm is activated only by the loops.
:meth:`RigSession.stop_arms` stops every arm and waits (bounded, on the rig's clock) until the
measured joint velocities are ~0: the CLI calls it on SIGINT/SIGTERM and reports the result.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tpc_hw.clock import Clock, make_clock
from tpc_hw.config import Rig, build_device, load_rig
from tpc_hw.control.settings import ControlConfig
from tpc_hw.errors import ConfigError, DeviceError

STILL_RAD_S = 0.02
"""|dq| below which an arm counts as stopped (rad/s; the transport tests' threshold)."""


@dataclass(frozen=True)
class ArmStop:
    """What :meth:`RigSession.stop_arms` measured on one arm after its stop."""

    name: str
    max_abs_dq: float
    """Largest |dq| of the last state read (rad/s); NaN if no state could be read."""
    waited_s: float
    """Time from the stop to that read, on the rig's clock (s)."""

    @property
    def still(self) -> bool:
        return self.max_abs_dq < STILL_RAD_S

    def describe(self) -> str:
        state = "still" if self.still else "STILL MOVING"
        return f"{self.name} {state} (max |dq| {self.max_abs_dq:.4f} rad/s after " \
               f"{self.waited_s:.2f} s)"


class RigSession:
    """The opened devices of one rig (see the module docstring)."""

    def __init__(self, rig: Rig, clock: Clock, devices: dict[str, Any]) -> None:
        self.rig = rig
        self.clock = clock
        self.devices = devices

    @classmethod
    def open(
        cls,
        rig: Rig | str | Path | None = None,
        *,
        only: Iterable[str] | None = None,
        clock: Clock | None = None,
    ) -> RigSession:
        """Load (if needed) the rig, build and open its devices.

        ``only``: device names or protocols to open (default all). ``clock``: override the
        rig's clock kind (tests). A device that fails to open closes the ones already open.
        """
        if not isinstance(rig, Rig):
            rig = load_rig(rig)
        clock = clock or make_clock(rig.meta.clock)
        wanted = set(only) if only is not None else None
        opened: dict[str, Any] = {}
        try:
            for i, (name, spec) in enumerate(rig.devices.items()):
                if wanted is not None and name not in wanted and spec.protocol not in wanted:
                    continue
                dev = build_device(spec, clock, seed=rig.meta.seed * 1000 + i)
                dev.open()
                opened[name] = dev
        except BaseException:
            cls(rig, clock, opened).close()
            raise
        _link_simulated(rig, opened)
        return cls(rig, clock, opened)

    # -- access ----------------------------------------------------------------------------------
    @property
    def control(self) -> ControlConfig:
        """The rig's ``[control]`` section (defaults when absent)."""
        return self.rig.sections.get("control") or ControlConfig()

    def by_protocol(self, protocol: str) -> dict[str, Any]:
        return {n: d for n, d in self.devices.items() if getattr(d, "protocol", "") == protocol}

    def first(self, protocol: str) -> Any:
        """The first opened device of ``protocol`` (rig order), or None."""
        return next(iter(self.by_protocol(protocol).values()), None)

    def require(self, protocol: str, name: str | None = None) -> Any:
        """The device ``name`` (or the first of ``protocol``); ConfigError naming the choices."""
        devs = self.by_protocol(protocol)
        if name is not None:
            if name in devs:
                return devs[name]
            raise ConfigError(
                f"no opened {protocol} device {name!r}; the rig has: {', '.join(devs) or 'none'}",
                source=self.rig.source,
                key=f"devices.{name}",
            )
        if not devs:
            raise ConfigError(f"the rig has no {protocol} device", source=self.rig.source)
        return next(iter(devs.values()))

    def mounted_on(self, device: str) -> str | None:
        """The arm device ``device`` is mounted on (rig key ``[devices.NAME] mounted_on``)."""
        spec = self.rig.devices.get(device)
        return spec.mounted_on if spec is not None else None

    def name_of(self, device: Any) -> str:
        """The rig name of an opened device."""
        return next(n for n, d in self.devices.items() if d is device)

    def arm(self, which: str | None = None) -> Any:
        """An arm by device name or side (``"right"``/``"left"``); default the first arm."""
        arms = self.by_protocol("arm")
        if which in ("right", "left"):
            for d in arms.values():
                if getattr(getattr(d, "config", None), "side", None) == which:
                    return d
            for n, d in arms.items():
                if n.startswith(which):
                    return d
            raise ConfigError(
                f"no opened {which} arm; the rig has: {', '.join(arms) or 'no arm'}",
                source=self.rig.source,
            )
        return self.require("arm", which)

    # -- lifecycle -------------------------------------------------------------------------------
    def stop_arms(self, wait_s: float = 1.0, poll_s: float = 0.01) -> list[ArmStop]:
        """Stop every opened arm, then read each until it is still or ``wait_s`` has passed
        (rig clock). Never raises DeviceError (a dead link reads as NaN)."""
        import numpy as np

        arms = self.by_protocol("arm")
        for dev in arms.values():
            with contextlib.suppress(DeviceError):
                dev.stop()
        out = []
        t0 = self.clock.now_ns()
        for name, dev in arms.items():
            dq = float("nan")
            for _ in range(max(1, round(wait_s / poll_s)) + 1):
                with contextlib.suppress(DeviceError):
                    s = dev.read()
                    if s.stamp.ok:
                        dq = float(np.max(np.abs(s.dq), initial=0.0))
                if dq < STILL_RAD_S or self.clock.now_ns() - t0 >= wait_s * 1e9:
                    break
                self.clock.sleep_until(self.clock.now_ns() + round(poll_s * 1e9))
            out.append(ArmStop(name, dq, (self.clock.now_ns() - t0) * 1e-9))
        return out

    def close(self) -> None:
        """Stop every arm and close every device, in reverse order; never raises DeviceError."""
        for dev in reversed(list(self.devices.values())):
            if getattr(dev, "protocol", "") == "arm":
                with contextlib.suppress(DeviceError):
                    dev.stop()
            with contextlib.suppress(DeviceError):
                dev.close()

    def __enter__(self) -> RigSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _link_simulated(rig: Rig, opened: dict[str, Any]) -> None:
    """In one process, a simulated sensor that feels the arm it sits on (``sim.ft``'s
    ``attach``) is linked to that arm's ground truth (``mounted_on``, else the simulated arm of
    its ``side``) and to the forearm skin mounted on the same arm (or on none).

    Across processes (``tpc-hw up``: a daemon per device) there is no such link: a ``sim.ft``
    daemon then reads the gravity load of its default posture, whatever the arm does.
    """
    def side(dev: Any) -> Any:
        return getattr(getattr(dev, "config", None), "side", None)

    arms = {n: d for n, d in opened.items() if getattr(d, "protocol", "") == "arm"}
    for name, dev in opened.items():
        attach = getattr(dev, "attach", None)
        if attach is None or getattr(dev, "protocol", "") != "ft":
            continue
        on = rig.devices[name].mounted_on
        if on is None:
            on = next((n for n, a in arms.items() if side(a) == side(dev)), None)
        arm = arms.get(on) if on is not None else None
        skin = next(
            (d for n, d in opened.items()
             if getattr(d, "protocol", "") == "skin" and hasattr(d, "presses")
             and rig.devices[n].mounted_on in (None, on)),
            None,
        )
        attach(arm=arm if hasattr(arm, "true_q") else None, skin=skin)
