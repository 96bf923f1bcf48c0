"""Legacy MTData (MID 0x32) of MTi / MTx / MTi-G mark <= 3, configured by SetOutputMode and
SetOutputSettings instead of SetOutputConfiguration.

The payload has no self-description: its fields follow from (output mode, output settings) in
this order (reference ``xsens_xbus.md`` §4, manual MT0100P.N p. 29): RAW (20 B), RAWGPS (44 B),
temperature, calibrated acc / gyr / mag (each unless its *disable* bit 4/5/6 is set),
orientation (quaternion 4, Euler 3 or matrix 9 values), auxiliary (2 x u16), position,
velocity, status (u8), sample counter (u16), UTC (12 B). Real values are float32, fixed 12.20,
fixed 16.32 or float64 by settings bits 9-8.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from tpc_hw.drivers.xsens.messages import (
    OUTPUTMODE_AUX,
    OUTPUTMODE_CALIB,
    OUTPUTMODE_ORIENT,
    OUTPUTMODE_POSITION,
    OUTPUTMODE_RAW,
    OUTPUTMODE_RAWGPS,
    OUTPUTMODE_STATUS,
    OUTPUTMODE_TEMP,
    OUTPUTMODE_VELOCITY,
    OUTPUTSETTINGS_CALIB_ACC_OFF,
    OUTPUTSETTINGS_CALIB_GYR_OFF,
    OUTPUTSETTINGS_CALIB_MAG_OFF,
    OUTPUTSETTINGS_FORMAT_DOUBLE,
    OUTPUTSETTINGS_FORMAT_FP1220,
    OUTPUTSETTINGS_FORMAT_FP1632,
    OUTPUTSETTINGS_FORMAT_MASK,
    OUTPUTSETTINGS_ORIENT_EULER,
    OUTPUTSETTINGS_ORIENT_MATRIX,
    OUTPUTSETTINGS_TIMESTAMP_COUNTER,
    OUTPUTSETTINGS_TIMESTAMP_UTC,
)
from tpc_hw.errors import ProtocolError

RAW_LEN = 20
RAWGPS_LEN = 44
UTC_LEN = 12


@dataclass(slots=True)
class MtData:
    """Decoded legacy MTData; absent fields are ``None``. Units as in MTData2."""

    temperature: float | None = None
    acceleration: tuple[float, ...] | None = None
    rate_of_turn: tuple[float, ...] | None = None
    magnetic_field: tuple[float, ...] | None = None
    quaternion: tuple[float, ...] | None = None
    euler_deg: tuple[float, ...] | None = None
    rotation_matrix: tuple[float, ...] | None = None
    status_byte: int | None = None
    sample_counter: int | None = None


def _real_size(settings: int) -> tuple[int, str]:
    fmt = settings & OUTPUTSETTINGS_FORMAT_MASK
    return {
        OUTPUTSETTINGS_FORMAT_FP1220: (4, "i"),
        OUTPUTSETTINGS_FORMAT_FP1632: (6, "Ih"),
        OUTPUTSETTINGS_FORMAT_DOUBLE: (8, "d"),
    }.get(fmt, (4, "f"))


def _layout(mode: int, settings: int) -> list[tuple[str, int]]:
    """(field, number of reals or -bytes for opaque/integer fields) in wire order."""
    out: list[tuple[str, int]] = []
    if mode & OUTPUTMODE_RAW:
        out.append(("raw", -RAW_LEN))
    if mode & OUTPUTMODE_RAWGPS:
        out.append(("rawgps", -RAWGPS_LEN))
    if mode & OUTPUTMODE_TEMP:
        out.append(("temperature", 1))
    if mode & OUTPUTMODE_CALIB:
        if not settings & OUTPUTSETTINGS_CALIB_ACC_OFF:
            out.append(("acceleration", 3))
        if not settings & OUTPUTSETTINGS_CALIB_GYR_OFF:
            out.append(("rate_of_turn", 3))
        if not settings & OUTPUTSETTINGS_CALIB_MAG_OFF:
            out.append(("magnetic_field", 3))
    if mode & OUTPUTMODE_ORIENT:
        if settings & OUTPUTSETTINGS_ORIENT_MATRIX:
            out.append(("rotation_matrix", 9))
        elif settings & OUTPUTSETTINGS_ORIENT_EULER:
            out.append(("euler_deg", 3))
        else:
            out.append(("quaternion", 4))
    if mode & OUTPUTMODE_AUX:
        out.append(("aux", -4))
    if mode & OUTPUTMODE_POSITION:
        out.append(("position", 3))
    if mode & OUTPUTMODE_VELOCITY:
        out.append(("velocity", 3))
    if mode & OUTPUTMODE_STATUS:
        out.append(("status_byte", -1))
    if settings & OUTPUTSETTINGS_TIMESTAMP_COUNTER:
        out.append(("sample_counter", -2))
    if settings & OUTPUTSETTINGS_TIMESTAMP_UTC:
        out.append(("utc", -UTC_LEN))
    return out


def mtdata_length(mode: int, settings: int) -> int:
    """Payload length in bytes of MTData for this output mode and settings."""
    size, _ = _real_size(settings)
    return sum(n * size if n > 0 else -n for _, n in _layout(mode, settings))


def decode_mtdata(payload: bytes, mode: int, settings: int) -> MtData:
    """Decode one legacy MTData payload; ProtocolError if its length does not match."""
    want = mtdata_length(mode, settings)
    if len(payload) != want:
        raise ProtocolError(
            f"MTData of {len(payload)} bytes, expected {want} for mode 0x{mode:04X} "
            f"settings 0x{settings:08X}"
        )
    size, code = _real_size(settings)
    out = MtData()
    pos = 0
    for name, n in _layout(mode, settings):
        if n < 0:
            if name == "status_byte":
                out.status_byte = payload[pos]
            elif name == "sample_counter":
                out.sample_counter = struct.unpack_from(">H", payload, pos)[0]
            pos += -n
            continue
        raw = struct.unpack_from(">" + code * n, payload, pos)
        pos += n * size
        if code == "i":
            vals = tuple(v / 1048576.0 for v in raw)
        elif code == "Ih":
            vals = tuple((raw[i + 1] * 4294967296.0 + raw[i]) / 4294967296.0
                         for i in range(0, 2 * n, 2))
        else:
            vals = tuple(raw)
        if hasattr(out, name):
            setattr(out, name, vals[0] if n == 1 else vals)
    return out
