"""The ``"touchpads"`` kind: five Ergonomic Touchpads (relative motion and contact per pad).

Protocol :class:`TouchpadArray`, sample :class:`TouchFrame` (both defined here, importable from
:mod:`tpc_hw.interfaces` and :mod:`tpc_hw.samples` as before)
(``du``/``dv`` pixels summed since the previous read, ``contact`` of the newest report). The
proxy and replay rule is ``"sum"``: frames received between two reads add their motion, so no
motion is lost in transit; a read with nothing new reports zero motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.interfaces import Sensor
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import PAD_NAMES, Stamp


@fast_init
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


@runtime_checkable
class TouchpadArray(Sensor[TouchFrame], Protocol):
    """Five Ergonomic Touchpads: relative motion (pixels) and contact per pad."""


TOUCHPADS = register_kind(Kind("touchpads", TouchpadArray, TouchFrame, (
    Field("du", "<f8", ("p",), "px", "motion along u since the previous read"),
    Field("dv", "<f8", ("p",), "px", "motion along v since the previous read"),
    Field("contact", "?", ("p",), "", "finger on the pad at the newest report"),
    Field("pads", STR, ("p",), "", "pad names", fill=PAD_NAMES),
), merge="sum", summed=("du", "dv"), code=1, default_sizes={"p": len(PAD_NAMES)},
    doc="Ergonomic Touchpads round the wrist and on the hand"))
