"""Correction sources: anything that turns the teacher's touch into a pose increment.

A :class:`CorrectionSource` is polled once per control cycle by the TPC loop
(:mod:`tpc_hw.control.loop`). It returns ``delta_eps``, a (7,) increment of the 7-D pose
``[x, y, z (m, robot root frame), qw, qx, qy, qz]`` to add to the current target pose, or
``None`` while nobody touches. Implementations: :class:`tpc_hw.control.mapping.TouchpadCorrection`
(Ergonomic Touchpads, matrix M) and ``tpc_hw.tactile.source.SkinCorrectionSource`` (ROBOSKIN
classifier). :class:`ScriptedCorrection` replays a fixed schedule (tests, demos without touch).

A source may raise :class:`~tpc_hw.errors.DeviceError` (stale or failed device); the loop then
holds the arm still and reports the reason.

A source declares what it is instead of being recognised by its class name: ``technique``,
the label of the rows it produces (one of :data:`tpc_hw.policy.dataset.TECHNIQUES`, e.g.
``"touchpad_correction"``, ``"skin_correction"``; see
:func:`tpc_hw.policy.dataset.register_technique` for a new one) and ``device``, the device it
reads (None for a source without one). :func:`source_technique`, :func:`sources_technique` and
:func:`source_device` read them (a source declaring nothing is a touchpad-correction source with
no device, the old default).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class CorrectionSource(Protocol):
    """Touch -> pose increment, polled every control cycle."""

    @property
    def touching(self) -> bool:
        """True while the teacher is in contact with the robot (drives the speed cap)."""
        ...

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        """The increment ``delta_eps`` (7,) for this cycle, or None when nobody touches.

        ``t_ns``: loop clock time (ns). ``q``: measured joints (7,) rad. ``pose``: the current
        target pose (7,) (regression + delta_lambda + accumulated correction), root frame, wxyz.
        """
        ...


DEFAULT_TECHNIQUE = "touchpad_correction"
"""The technique of a source that declares none."""


def source_technique(source: object) -> str:
    """The technique ``source`` declares (:data:`DEFAULT_TECHNIQUE` if none)."""
    return str(getattr(source, "technique", None) or DEFAULT_TECHNIQUE)


def sources_technique(sources: Iterable[object]) -> str:
    """The label of a run's corrected rows: the first technique other than the default that
    a source declares, else the default."""
    declared = [source_technique(s) for s in sources]
    return next((t for t in declared if t != DEFAULT_TECHNIQUE), DEFAULT_TECHNIQUE)


def source_device(source: object) -> Any:
    """The device a correction source declares it reads, or None."""
    if not isinstance(source, CorrectionSource):
        return None
    return getattr(source, "device", None)


@dataclass(frozen=True)
class Nudge:
    """One scripted correction: from ``t_start_s`` for ``duration_s`` add ``rate`` per second.

    ``rate``: (7,) pose increment per second (m/s on x, y, z; 1/s on the quaternion parts).
    Times are seconds on the loop clock relative to ``ScriptedCorrection.t0_ns``.
    """

    t_start_s: float
    duration_s: float
    rate: tuple[float, ...]


class ScriptedCorrection:
    """A :class:`CorrectionSource` that replays nudges on the loop clock (no device).

    ``t0_ns`` is set on the first call (the start of the execution) unless given;
    ``technique`` labels its rows (default :data:`DEFAULT_TECHNIQUE`).
    """

    device = None

    def __init__(self, nudges: Sequence[Nudge], t0_ns: int | None = None, *,
                 technique: str = DEFAULT_TECHNIQUE) -> None:
        self.technique = technique
        self.nudges = list(nudges)
        for n in self.nudges:
            if len(n.rate) != 7:
                raise ValueError(f"Nudge.rate must have 7 values, got {len(n.rate)}")
        self.t0_ns = t0_ns
        self._last_ns: int | None = None
        self._touching = False

    @property
    def touching(self) -> bool:
        return self._touching

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        if self.t0_ns is None:
            self.t0_ns = t_ns
        last = self._last_ns if self._last_ns is not None else t_ns
        self._last_ns = t_ns
        dt = max(0.0, (t_ns - last) * 1e-9)
        t = (t_ns - self.t0_ns) * 1e-9
        out = np.zeros(7)
        active = False
        for n in self.nudges:
            if n.t_start_s <= t < n.t_start_s + n.duration_s:
                active = True
                out += np.asarray(n.rate, dtype=float) * dt
        self._touching = active
        return out if active and dt > 0 else None


class CallbackCorrection:
    """Adapter: a plain function ``(t_ns, q, pose) -> (7,) | None`` as a CorrectionSource,
    with the ``technique`` and ``device`` it declares."""

    def __init__(self, fn: Callable[[int, np.ndarray, np.ndarray], np.ndarray | None], *,
                 technique: str = DEFAULT_TECHNIQUE, device: Any = None) -> None:
        self.technique = technique
        self.device = device
        self._fn = fn
        self._touching = False

    @property
    def touching(self) -> bool:
        return self._touching

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        out = self._fn(t_ns, q, pose)
        self._touching = out is not None
        return out
