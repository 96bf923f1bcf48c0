"""The ``"skin"`` kind: one ROBOSKIN patch (raw taxel bytes and compensated pressure).

Protocol :class:`TactileSkin`, sample :class:`SkinFrame` (both defined here, importable from
:mod:`tpc_hw.interfaces` and :mod:`tpc_hw.samples` as before).
The empty sample (before any reading) is defined once here: ``raw`` 255 everywhere (the
ROBOSKIN wire's "no touch"), ``pressure`` NaN, ``valid`` False, the device's ``taxel_ids``
when known. Property ``taxel_ids`` (int32 (N, 3)); extra method ``calibrate_baseline``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.interfaces import Lifecycle
from tpc_hw.kinds.base import Field, Kind, register_kind
from tpc_hw.samples import Stamp


@fast_init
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


@runtime_checkable
class TactileSkin(Lifecycle, Protocol):
    """A ROBOSKIN patch: raw taxel bytes and compensated pressure."""

    @property
    def taxel_ids(self) -> np.ndarray: ...

    def read(self) -> SkinFrame: ...

    def read_latest(self, max_age_s: float) -> SkinFrame: ...

    def calibrate_baseline(self, duration_s: float = 1.0) -> None:
        """Re-measure the no-touch baseline of every taxel (nobody may touch the skin)."""
        ...


RAW_NO_TOUCH = 255
"""ROBOSKIN raw byte of an untouched taxel (lower = more pressure)."""

TAXEL_IDS = Field("taxel_ids", "<i4", ("n", 3), "", "(board CAN id, triangle, taxel 0..11)")

SKIN = register_kind(Kind("skin", TactileSkin, SkinFrame, (
    Field("raw", "u1", ("n",), "", "wire bytes, 255 = no touch", fill=RAW_NO_TOUCH),
    Field("pressure", "<f8", ("n",), "", "compensated pressure 0..255, 0 = no touch"),
    TAXEL_IDS,
    Field("valid", "?", ("n",), "", "False for masked, dead or unconnected taxels"),
), code=2, default_sizes={"n": 0}, properties={"taxel_ids": TAXEL_IDS},
    identity={"taxel_ids": "taxel_ids"},
    methods={"calibrate_baseline": "(duration_s: float) -> None"}, doc="ROBOSKIN patch"))
