"""The ``"skin"`` kind: one ROBOSKIN patch (raw taxel bytes and compensated pressure).

Protocol :class:`~tpc_hw.interfaces.TactileSkin`, sample :class:`~tpc_hw.samples.SkinFrame`.
The empty sample (before any reading) is defined once here: ``raw`` 255 everywhere (the
ROBOSKIN wire's "no touch"), ``pressure`` NaN, ``valid`` False, the device's ``taxel_ids``
when known. Property ``taxel_ids`` (int32 (N, 3)); extra method ``calibrate_baseline``.
"""

from __future__ import annotations

from tpc_hw.interfaces import TactileSkin
from tpc_hw.kinds.base import Field, Kind, register_kind
from tpc_hw.samples import SkinFrame

RAW_NO_TOUCH = 255
"""ROBOSKIN raw byte of an untouched taxel (lower = more pressure)."""

TAXEL_IDS = Field("taxel_ids", "<i4", ("n", 3), "", "(board CAN id, triangle, taxel 0..11)")

SKIN = register_kind(Kind(
    name="skin",
    protocol=TactileSkin,
    sample_type=SkinFrame,
    fields=(
        Field("raw", "u1", ("n",), "", "wire bytes, 255 = no touch", fill=RAW_NO_TOUCH),
        Field("pressure", "<f8", ("n",), "", "compensated pressure 0..255, 0 = no touch"),
        TAXEL_IDS,
        Field("valid", "?", ("n",), "", "False for masked, dead or unconnected taxels"),
    ),
    code=2,
    default_sizes={"n": 0},
    properties={"taxel_ids": TAXEL_IDS},
    methods={"calibrate_baseline": "(duration_s: float) -> None"},
    doc="ROBOSKIN patch",
))
