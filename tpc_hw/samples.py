"""Stamped sample types returned by the device protocols.

Every sample carries a :class:`Stamp`: ``seq`` (per-device counter of samples produced),
``t_host_ns`` (host clock, monotonic or simulated, in integer nanoseconds, when the sample was
taken), ``t_device_s`` (the device's own clock in seconds, ``None`` when it has none) and a
:class:`Status`. Arrays are numpy arrays; units and frames are given per field.

Until a device has produced its first sample, ``read()`` returns a sample whose status is
``WAITING_FOR_FIRST_READ`` and whose arrays are NaN (never invented zeros).

The sample type of each device kind is defined in its kind module (:mod:`tpc_hw.kinds`:
``TouchFrame`` in ``touchpads``, ``SkinFrame`` in ``skin``, ``ImuFrame`` in ``imu``,
``JointState`` in ``arm``) and importable from here as before.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw._lazy import lazy_attributes

PAD_NAMES: tuple[str, ...] = ("T0", "T1", "T2", "T3", "T4")
"""Ergonomic touchpads: T0..T3 round the wrist, T4 on the back of the hand."""

IMU_SEGMENTS: tuple[str, ...] = ("upper_arm", "forearm", "hand")
"""Human-arm segments carrying one IMU each, in this order in :class:`ImuFrame`."""


class Status(enum.IntEnum):
    OK = 0
    WAITING_FOR_FIRST_READ = 1
    TIMEOUT = 2
    ERROR = 3
    PARTIAL = 4
    """Fresh, but some fields are missing (NaN), e.g. an IMU not configured to send its rate
    of turn; the other fields are valid."""


@fast_init
@dataclass(frozen=True, slots=True)
class Stamp:
    seq: int
    t_host_ns: int
    t_device_s: float | None = None
    status: Status = Status.OK

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Per-joint limits (float64 (n,) each), with where each number comes from.

    ``q_min``/``q_max`` rad, ``dq_max`` rad/s, ``ddq_max`` rad/s^2, ``dddq_max`` rad/s^3.
    """

    names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray
    sources: tuple[str, ...] = ()

    def clip_q(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.q_min, self.q_max)


def nan_array(*shape: int) -> np.ndarray:
    """A float64 array of NaN: the content of a not-yet-read sample."""
    return np.full(shape, np.nan)


__getattr__ = lazy_attributes(__name__, {
    "TouchFrame": "tpc_hw.kinds.touchpads", "SkinFrame": "tpc_hw.kinds.skin",
    "ImuFrame": "tpc_hw.kinds.imu", "JointState": "tpc_hw.kinds.arm"})
"""Sample types defined by their kind module (:mod:`tpc_hw.kinds`), importable from here."""
