"""ROBOSKIN board configuration: the rig-file dataclasses and the host -> board commands.

Commands (reference ``roboskin_can.md`` §3) are class-2 frames ``ID = 0x200 | src << 4 | dst``
(host src 0) with the opcode in ``data[0]``; no command gets a reply:

* ``SET_BRD_CFG`` (0x4D): ``[skinType & 0xF, period_ms, noLoad]`` - also disables every
  triangle of the board;
* ``SET_TRIANG_CFG`` (0x50): ``[first, last, shift, enable, cdcOffset_lo, cdcOffset_hi]`` -
  triggers the board's calibration snapshot (nobody may touch the skin meanwhile);
* ``SET_TXMODE`` (0x07): ``[0]`` start streaming, ``[1]`` stop.

:func:`startup_commands` gives the host start-up sequence of iCub's ``canBusSkin``: board config,
then one triangle config per contiguous range of enabled triangles, then start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tpc_hw.config import ranged
from tpc_hw.drivers.roboskin.codec import CLASS_POLLING_ANALOGSENSOR, TRIANGLES_PER_BOARD

OP_SET_TXMODE = 0x07
OP_GET_FW_VERSION = 0x1C
OP_TACT_SETUP = 0x4C
OP_SET_BRD_CFG = 0x4D
OP_TACT_SETUP2 = 0x4E
OP_SET_TRIANG_CFG = 0x50
TXMODE_START = 0
TXMODE_STOP = 1
HOST_ADDRESS = 0
BROADCAST_ADDRESS = 0xF

SKIN_TYPE_WITHTEMPCOMP = 0
SKIN_TYPE_PALMFINGERTIP = 1
SKIN_TYPE_WITHOUTTEMPCOMP = 2
SKIN_TYPE_ERGOHAND = 3
SKIN_TYPE_TESTMODERAW = 7
SKIN_TYPE_WITHTEMPCOMPV2 = 8
THERMAL_PAD_TAXELS = (6, 10)
"""Taxels 6 and 10 of a standard triangle are thermal pads, not pressure taxels (types 0, 8)."""

Command = tuple[int, bytes]
"""A host command: (11-bit CAN ID, data bytes)."""


def command_id(board: int, src: int = HOST_ADDRESS) -> int:
    return (CLASS_POLLING_ANALOGSENSOR << 8) | ((src & 0xF) << 4) | (board & 0xF)


def set_brd_cfg(board: int, skin_type: int, period_ms: int, no_load: int) -> Command:
    """SET_BRD_CFG: skin type, streaming period (ms), no-load byte (typ. 240)."""
    for name, v in (("period_ms", period_ms), ("no_load", no_load)):
        if not 0 <= v <= 255:
            raise ValueError(f"{name} must fit a byte, got {v}")
    return command_id(board), bytes((OP_SET_BRD_CFG, skin_type & 0x0F, period_ms, no_load))


def set_triang_cfg(
    board: int, first: int, last: int, shift: int, enabled: bool, cdc_offset: int
) -> Command:
    """SET_TRIANG_CFG for triangles ``first..last`` (inclusive, 0..15); CDC offset little-endian."""
    if not 0 <= first <= last < TRIANGLES_PER_BOARD:
        raise ValueError(f"triangle range {first}..{last} outside 0..15")
    if not 0 <= cdc_offset <= 0xFFFF:
        raise ValueError(f"cdc_offset must fit 16 bits, got {cdc_offset}")
    return command_id(board), bytes(
        (OP_SET_TRIANG_CFG, first, last, shift & 0xFF, 1 if enabled else 0,
         cdc_offset & 0xFF, cdc_offset >> 8)
    )


def set_txmode(board: int, start: bool) -> Command:
    """SET_TXMODE: start (mode 0) or stop (mode 1) streaming."""
    return command_id(board), bytes((OP_SET_TXMODE, TXMODE_START if start else TXMODE_STOP))


@dataclass(frozen=True)
class BoardConfig:
    """One MTB/MTB4 skin board on the bus (``[[devices.NAME.boards]]`` in a rig file)."""

    address: int = ranged(10, 1, 14, "CAN address of the board")
    triangles: tuple[int, ...] = field(default=tuple(range(16)))
    """Enabled triangle slots 0..15, in the order their taxels appear in the SkinFrame."""
    skin_type: int = ranged(SKIN_TYPE_WITHTEMPCOMP, 0, 15, "0 temp-comp, 1 palm, 2 none, 8 v2")
    period_ms: int = ranged(50, 1, 255, "streaming period, ms")
    no_load: int = ranged(240, 0, 255, "no-load byte")
    shift: int = ranged(2, 0, 15, "value scaling 2^-shift")
    cdc_offset: int = ranged(0x2200, 0, 0xFFFF, "AD7147 CDC offset")

    def __post_init__(self) -> None:
        tris = self.triangles
        if not tris or len(set(tris)) != len(tris) or not all(0 <= t < 16 for t in tris):
            raise ValueError(f"board {self.address}: triangles must be distinct 0..15, got {tris}")

    @property
    def thermal_pads(self) -> tuple[int, ...]:
        """Taxel indices that are thermal pads on this board's triangles."""
        if self.skin_type in (SKIN_TYPE_WITHTEMPCOMP, SKIN_TYPE_WITHTEMPCOMPV2):
            return THERMAL_PAD_TAXELS
        return ()


@dataclass(frozen=True)
class CompensationConfig:
    """iCub skinManager drift-compensation parameters (code defaults of ``skinManager.cpp``)."""

    period_s: float = ranged(0.02, 0.001, 1.0, "compensation step period, s")
    calibration_s: float = ranged(5.0, 0.0, 60.0, "baseline calibration at open, s (CAL_TIME)")
    add_threshold: float = ranged(2.0, 0.0, 255.0, "added to the per-taxel touch threshold")
    compensation_gain: float = ranged(0.2, 0.0, 10.0, "baseline gain when not touched")
    contact_compensation_gain: float = ranged(0.0, 0.0, 10.0, "baseline gain while touched")
    zero_up_raw_data: bool = False
    smooth_filter: bool = False
    smooth_factor: float = ranged(0.5, 0.0, 1.0, "smoothing factor a (1.0 clamped to 0.99)")
    binarization: bool = False
    min_baseline: float = ranged(3.0, 0.0, 127.0, "warn when a baseline leaves [min, 255-min]")


def _ranges(triangles: tuple[int, ...]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for t in sorted(triangles):
        if out and out[-1][1] == t - 1:
            out[-1] = (out[-1][0], t)
        else:
            out.append((t, t))
    return out


def startup_commands(boards: tuple[BoardConfig, ...]) -> list[Command]:
    """Board configs, then per-range triangle enables, for every board (no TX start)."""
    cmds: list[Command] = []
    for b in boards:
        cmds.append(set_brd_cfg(b.address, b.skin_type, b.period_ms, b.no_load))
    for b in boards:
        for first, last in _ranges(b.triangles):
            cmds.append(set_triang_cfg(b.address, first, last, b.shift, True, b.cdc_offset))
    return cmds


def start_commands(boards: tuple[BoardConfig, ...]) -> list[Command]:
    return [set_txmode(b.address, True) for b in boards]


def stop_commands(boards: tuple[BoardConfig, ...]) -> list[Command]:
    return [set_txmode(b.address, False) for b in boards]
