"""``roboskin.can`` at the streaming periods a rig uses (5, 10, 20, 50 ms): every triangle
cycle the boards send is one update, whether or not the taxels changed; lost halves, bus
duplicates and bad markers cost only their own cycle and are counted. The real driver on a
python-can virtual bus against the emulated boards (``roboskin_board``), which record what
they put on the bus so the expected counts come from the frames actually sent."""

from __future__ import annotations

import contextlib
import itertools
import os
import time
from collections.abc import Iterator
from typing import Any

import pytest

from tpc_hw.clock import MonotonicClock
from tpc_hw.drivers.roboskin import BoardConfig, CompensationConfig, RoboskinCan, RoboskinCanConfig
from tpc_hw.sim_backends.emulators.roboskin_board import SkinBoardEmulator

_n = itertools.count()
PERIODS_MS = (5, 10, 20, 50)


@contextlib.contextmanager
def rig(period_ms: int, **emu_kw: Any) -> Iterator[tuple[RoboskinCan, SkinBoardEmulator]]:
    ch = f"test-skin-periods-{os.getpid()}-{next(_n)}"
    emu = SkinBoardEmulator(ch, {8: range(16), 9: range(16)}, record=True, **emu_kw)
    boards = (BoardConfig(address=8, triangles=(0, 1, 2), period_ms=period_ms),
              BoardConfig(address=9, triangles=(3, 5), period_ms=period_ms, skin_type=2))
    cfg = RoboskinCanConfig(channel=ch, boards=boards,
                            compensation=CompensationConfig(calibration_s=0.2))
    dev = RoboskinCan(cfg, clock=MonotonicClock())
    try:
        dev.open()
        yield dev, emu
    finally:
        dev.close()
        emu.close()


def run(dev: RoboskinCan, emu: SkinBoardEmulator, seconds: float) -> None:
    """Emulated bus time advanced in 50 ms pumps (each emits every cycle due, stamped with its
    own cycle time); waits until the driver has taken every frame sent."""
    t = 1.0
    for _ in range(round(seconds / 0.05)):
        t += 0.05
        stats = dev.decoder.stats
        target = stats.frames + emu.pump(t)
        deadline = time.monotonic() + 10.0
        while stats.frames < target and time.monotonic() < deadline:
            time.sleep(0.0005)
        assert stats.frames == target, "the driver did not receive every frame"


def skin_frames(emu: SkinBoardEmulator) -> list[tuple[int, bytes, float]]:
    assert emu.sent_frames is not None
    return [f for f in emu.sent_frames if f[0] >> 8 == 4]


@pytest.mark.parametrize("period_ms", PERIODS_MS)
def test_an_untouched_skin_delivers_every_cycle(period_ms: int) -> None:
    with rig(period_ms) as (dev, emu):
        run(dev, emu, 1.0)
        frames = skin_frames(emu)
        cycles = len(frames) // 2
        assert cycles >= 5 * (900 // period_ms)  # 5 triangles, about 0.95 s of cycles
        s = dev.decoder.stats
        assert s.updates == cycles
        assert s.duplicates == 0 and s.lost_halves == 0
        assert len({d for _, d, _ in frames}) == 2  # one head and one tail, never changing


def head_changes_tail_does_not(period_ms: int) -> Any:
    """Taxels 0-6 alternate every cycle (a moving contact), 7-11 stay at rest."""

    def source(board: int, tri: int, t: float) -> list[int]:
        return [100 if round(t * 1000 / period_ms) % 2 else 160] * 7 + [240] * 5

    return source


def applied_updates(dev: Any) -> list[Any]:
    """The list every update the device applies to its taxel patch is appended to, in order."""
    updates: list[Any] = []
    original = dev._patch.apply

    def spy(u: Any) -> None:
        updates.append(u)
        original(u)

    dev._patch.apply = spy
    return updates


@pytest.mark.parametrize("period_ms", PERIODS_MS)
def test_a_changing_head_with_an_unchanged_tail_is_delivered_every_cycle(period_ms: int) -> None:
    src = head_changes_tail_does_not(period_ms)
    with rig(period_ms, source=src) as (dev, emu):
        updates = applied_updates(dev)
        run(dev, emu, 1.0)
        frames = skin_frames(emu)
        assert len(updates) == len(frames) // 2 == dev.decoder.stats.updates
        assert len({u.values[0] for u in updates}) == 2
        for u in updates:  # each head is the one sent in the cycle the update belongs to
            assert u.values[:7] == bytes(src(0, 0, u.t)[:7])
            assert u.values[7:] == bytes([240] * 5)


def expected_counts(frames: list[tuple[int, bytes, float]]) -> tuple[int, int]:
    """(updates, lost halves) the sent frames allow: per (id, cycle) the distinct valid
    halves; a cycle with both is an update, a cycle with one is a lost half once any later
    valid half arrives on that id."""
    kinds: dict[tuple[int, float], set[int]] = {}
    for aid, data, t in frames:
        kinds.setdefault((aid, t), set())
        if data[0] in (0x40, 0xC0):
            kinds[(aid, t)].add(data[0])
    updates = lost = 0
    by_id: dict[int, list[set[int]]] = {}
    for (aid, _t), k in sorted(kinds.items()):
        by_id.setdefault(aid, []).append(k)
    for cycles in by_id.values():
        valid = [k for k in cycles if k]
        for i, k in enumerate(valid):
            if len(k) == 2:
                updates += 1
            elif i + 1 < len(valid):
                lost += 1
    return updates, lost


def _cycle_number(board: int, tri: int, t: float) -> list[int]:
    return [round(t * 1000) % 200 + 20] * 12


@pytest.mark.parametrize("period_ms", [5, 20])
def test_lost_halves_duplicates_and_bad_markers_cost_only_their_cycle(period_ms: int) -> None:
    """A lossy bus: each dropped half or bad marker costs one update, the decoder
    resynchronises on the next cycle, and no update mixes halves of two cycles."""
    with rig(period_ms, source=_cycle_number, seed=3, drop_prob=0.05, dup_prob=0.05,
             swap_prob=0.3, bad_marker_prob=0.05) as (dev, emu):
        updates = applied_updates(dev)
        run(dev, emu, 1.0)
        frames = skin_frames(emu)
        want_updates, want_lost = expected_counts(frames)
        s = dev.decoder.stats
        assert s.bad_markers == sum(d[0] not in (0x40, 0xC0) for _, d, _ in frames) > 0
        assert s.updates == want_updates == len(updates)
        assert s.lost_halves == want_lost > 0
        assert s.duplicates > 0
        for u in updates:
            assert set(u.values) == {round(u.t * 1000) % 200 + 20}
