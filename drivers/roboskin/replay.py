"""Replay of recorded ROBOSKIN CAN traffic (candump ``.log``, Vector ``.asc``, ``.blf``, and every
other format python-can's :class:`can.LogReader` reads) through the same decoder, patch state
and drift compensation as the live driver.

Frame timestamps come from the log (seconds); the compensation runs on them, so a replay gives
the pressures the live driver would have given at recording time.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can

from tpc_hw.drivers.roboskin.codec import (
    CLASS_PERIODIC_ANALOGSENSOR,
    CLASS_PERIODIC_SKIN,
    SkinDecoder,
    TriangleUpdate,
)
from tpc_hw.drivers.roboskin.driver import PatchState, RoboskinCanConfig, pair_gap_s
from tpc_hw.errors import ConfigError, ProtocolError
from tpc_hw.samples import SkinFrame, Stamp


def _decoder(config: RoboskinCanConfig) -> SkinDecoder:
    legacy = (CLASS_PERIODIC_ANALOGSENSOR,) if config.legacy_class3 else ()
    classes = (CLASS_PERIODIC_SKIN, *legacy)
    return SkinDecoder(
        {b.address: b.triangles for b in config.boards}, classes=classes,
        max_pair_gap=pair_gap_s(config),
    )


def _messages(path: str | Path) -> Iterator[can.Message]:
    p = Path(path)
    if not p.exists():
        raise ConfigError("CAN log file does not exist", source=str(p))
    try:
        reader = can.LogReader(p)
    except ValueError as exc:
        raise ConfigError(f"unsupported CAN log format: {exc}", source=str(p)) from exc
    with reader:
        yield from reader


def iter_updates(
    path: str | Path, config: RoboskinCanConfig | None = None, *, decoder: SkinDecoder | None = None
) -> Iterator[TriangleUpdate]:
    """Every complete triangle in the log (malformed skin frames are counted and skipped:
    see ``decoder.stats.protocol_errors``)."""
    dec = decoder or _decoder(config or RoboskinCanConfig())
    for msg in _messages(path):
        try:
            u = dec.feed_message(msg)
        except ProtocolError:
            continue
        if u is not None:
            yield u


def replay_frames(
    path: str | Path, config: RoboskinCanConfig | None = None, *, decoder: SkinDecoder | None = None
) -> Iterator[SkinFrame]:
    """One :class:`SkinFrame` per bus cycle of the patch: a frame is emitted when a triangle
    updates a second time (a new cycle began), and once at the end of the log.

    ``stamp.t_host_ns`` and ``stamp.t_device_s`` are the log timestamp of the newest update.
    """
    cfg = config or RoboskinCanConfig()
    state = PatchState(cfg.boards, cfg.compensation, cfg.triangle_timeout_s)
    in_cycle: set[tuple[int, int]] = set()
    seq = 0

    def frame() -> SkinFrame:
        valid = state.valid
        t = state.last_t or 0.0
        pressure = state.pressure.copy()
        pressure[~valid] = 0.0
        return SkinFrame(
            Stamp(seq, round(t * 1e9), t), state.raw.copy(), pressure,
            state.taxel_ids.copy(), valid,
        )

    for u in iter_updates(path, cfg, decoder=decoder or _decoder(cfg)):
        key = (u.board, u.triangle)
        if key in in_cycle:
            yield frame()
            seq += 1
            in_cycle.clear()
        in_cycle.add(key)
        state.apply(u)
    if in_cycle:
        yield frame()
