"""Replay of recorded skin traffic (candump, ASC, BLF) through python-can's log readers."""

from __future__ import annotations

import os
from pathlib import Path

import can
import numpy as np
import pytest

from tpc_hw.drivers.roboskin import BoardConfig, RoboskinCanConfig
from tpc_hw.drivers.roboskin.config import set_brd_cfg, set_triang_cfg, set_txmode
from tpc_hw.drivers.roboskin.replay import iter_updates, replay_frames
from tpc_hw.errors import ConfigError
from tpc_hw.sim_backends.emulators.roboskin_board import PatternSource, SkinBoardEmulator

CFG = RoboskinCanConfig(boards=(BoardConfig(address=10, triangles=(0, 1, 4)),))


def _record(path: Path, n_cycles: int = 20) -> PatternSource:
    ch = f"replay-{os.getpid()}-{path.suffix}"
    src = PatternSource(no_load=235)
    src.press(10, 4, taxels=(2, 7), depth=90, t0=0.5)
    emu = SkinBoardEmulator(ch, {10: range(16)}, source=src)
    host = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    tap = can.Bus(interface="virtual", channel=ch)
    try:
        for aid, data in (set_brd_cfg(10, 0, 50, 235), set_triang_cfg(10, 0, 4, 2, True, 0x2200),
                          set_txmode(10, True)):
            host.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False,
                                  timestamp=0.0))
        for k in range(n_cycles):
            emu.pump(0.05 * k)
        with can.Logger(path) as log:
            while (msg := tap.recv(0.0)) is not None:
                log(msg)
    finally:
        host.shutdown()
        tap.shutdown()
        emu.close()
    return src


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_recorded_traffic_replays_to_the_same_taxels(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"skin{suffix}"
    _record(path)
    frames = list(replay_frames(path, CFG))
    # triangles 0, 1, 4 enabled of slots 0..4: 2, 3 are streamed but not in the rig -> ignored
    assert 18 <= len(frames) <= 20
    last = frames[-1]
    ids = last.taxel_ids
    pressed = (ids[:, 1] == 4) & np.isin(ids[:, 2], (2, 7))
    assert np.all(last.raw[pressed] == 145) and np.all(last.raw[~pressed] == 235)
    t = [f.stamp.t_device_s for f in frames]
    assert all(b > a for a, b in zip(t, t[1:], strict=False))
    assert [f.stamp.seq for f in frames] == list(range(len(frames)))
    assert sum(1 for _ in iter_updates(path, CFG)) == 3 * len(frames)  # every cycle complete


def test_missing_or_unknown_log_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        list(replay_frames(tmp_path / "nope.log", CFG))
    odd = tmp_path / "skin.xyz"
    odd.write_text("hello")
    with pytest.raises(ConfigError, match="unsupported"):
        list(replay_frames(odd, CFG))
