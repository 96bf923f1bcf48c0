"""Stamped sample types returned by the device protocols.

Every sample carries a :class:`Stamp`: ``seq`` (per-device counter of samples produced),
``t_host_ns`` (host clock, monotonic or simulated, in integer nanoseconds, when the sample was
taken), ``t_device_s`` (the device's own clock in seconds, ``None`` when it has none) and a
:class:`Status`. Arrays are numpy arrays; units and frames are given per field.

Until a device has produced its first sample, ``read()`` returns a sample whose status is
``WAITING_FOR_FIRST_READ`` and whose arrays are NaN (never invented zeros).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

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
class TouchFrame:
    """Relative motion per pad since the previous read.

    ``du``, ``dv``: float64 (5,), pixels, pad coordinates, summed over all reports since the
    last ``read()``. ``contact``: bool (5,), finger on the pad at the newest report.
    """

    stamp: Stamp
    du: np.ndarray
    dv: np.ndarray
    contact: np.ndarray
    pads: tuple[str, ...] = PAD_NAMES


@dataclass(frozen=True, slots=True)
class SkinFrame:
    """One reading of every taxel of a skin patch.

    ``raw``: uint8 (N,), wire convention (ROBOSKIN: 255 = no touch, lower = more pressure).
    ``pressure``: float64 (N,), compensated pressure, >= 0, 0 = no touch, same 0..255 scale
    (iCub skinManager's compensated output). ``taxel_ids``: int32 (N, 3) rows of
    (board CAN id, triangle index on the board, taxel index 0..11). ``valid``: bool (N,), False
    for masked, dead or not-connected channels.
    """

    stamp: Stamp
    raw: np.ndarray
    pressure: np.ndarray
    taxel_ids: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, slots=True)
class ImuFrame:
    """One reading of the three segment IMUs (order :data:`IMU_SEGMENTS`).

    ``quat``: float64 (3, 4), unit quaternion wxyz, sensor orientation in the IMU's world frame
    (ENU for XSens). ``acc``: (3, 3) m/s^2, sensor frame. ``gyro``: (3, 3) rad/s, sensor frame.
    ``counter``: int64 (3,), the device packet counter.
    """

    stamp: Stamp
    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    counter: np.ndarray
    segments: tuple[str, ...] = IMU_SEGMENTS


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint state: ``q`` rad, ``dq`` rad/s, float64 (n,), order ``names``."""

    stamp: Stamp
    q: np.ndarray
    dq: np.ndarray
    names: tuple[str, ...] = field(default=())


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
