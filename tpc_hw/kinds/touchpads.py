"""The ``"touchpads"`` kind: five Ergonomic Touchpads (relative motion and contact per pad).

Protocol :class:`~tpc_hw.interfaces.TouchpadArray`, sample :class:`~tpc_hw.samples.TouchFrame`
(``du``/``dv`` pixels summed since the previous read, ``contact`` of the newest report). The
proxy and replay rule is ``"sum"``: frames received between two reads add their motion, so no
motion is lost in transit; a read with nothing new reports zero motion.
"""

from __future__ import annotations

from tpc_hw.interfaces import TouchpadArray
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import PAD_NAMES, TouchFrame

TOUCHPADS = register_kind(Kind(
    name="touchpads",
    protocol=TouchpadArray,
    sample_type=TouchFrame,
    fields=(
        Field("du", "<f8", ("p",), "px", "motion along u since the previous read"),
        Field("dv", "<f8", ("p",), "px", "motion along v since the previous read"),
        Field("contact", "?", ("p",), "", "finger on the pad at the newest report"),
        Field("pads", STR, ("p",), "", "pad names", fill=PAD_NAMES),
    ),
    merge="sum",
    summed=("du", "dv"),
    code=1,
    default_sizes={"p": len(PAD_NAMES)},
    doc="Ergonomic Touchpads round the wrist and on the hand",
))
