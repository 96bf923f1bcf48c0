"""ROBOSKIN wire codec: configuration commands and skin frame decoding (reference
``roboskin_can.md`` §2-3, byte vectors from the IIT protocol document and the production
test scripts)."""

from __future__ import annotations

import pytest

from tpc_hw.drivers.roboskin.codec import (
    ERROR_NOTCONNECTED,
    SkinDecoder,
    skin_id,
)
from tpc_hw.drivers.roboskin.config import (
    BoardConfig,
    set_brd_cfg,
    set_triang_cfg,
    set_txmode,
    startup_commands,
)
from tpc_hw.errors import ProtocolError

HEAD = bytes([0x40, 1, 2, 3, 4, 5, 6, 7])
# taxels 8..12; out of range: taxel 0 (bit 4) and taxel 11 (bit 15); error 2 (not connected)
CODE = (1 << 4) | (1 << 15) | ERROR_NOTCONNECTED
TAIL = bytes([0xC0, 8, 9, 10, 11, 12, CODE >> 8, CODE & 0xFF])


def test_commands_match_the_protocol_document_example() -> None:
    # docx §7.7, board at address 1
    assert set_brd_cfg(1, 0, 50, 0xF5) == (0x201, bytes.fromhex("4D0032F5"))
    assert set_triang_cfg(1, 0, 15, 2, False, 0x2200) == (0x201, bytes.fromhex("50000F02000022"))
    assert set_triang_cfg(1, 0, 1, 2, True, 0x2200) == (0x201, bytes.fromhex("50000102010022"))
    assert set_txmode(1, True) == (0x201, bytes.fromhex("0700"))
    assert set_txmode(1, False) == (0x201, bytes.fromhex("0701"))


def test_commands_match_the_production_test_script() -> None:
    # icub-tech-iit/test-skin-patches reset_tax.sh: `20a#4d0164f0`, `20a#0700`
    assert set_brd_cfg(10, 1, 100, 240) == (0x20A, bytes.fromhex("4d0164f0"))
    assert set_txmode(10, True) == (0x20A, bytes.fromhex("0700"))


def test_command_arguments_are_checked() -> None:
    with pytest.raises(ValueError):
        set_triang_cfg(1, 5, 4, 2, True, 0x2200)
    with pytest.raises(ValueError):
        set_triang_cfg(1, 0, 16, 2, True, 0x2200)
    with pytest.raises(ValueError):
        set_brd_cfg(1, 0, 300, 240)


def test_startup_enables_each_contiguous_range_after_the_board_config() -> None:
    cmds = startup_commands((BoardConfig(address=3, triangles=(0, 1, 2, 7, 9, 10)),))
    assert cmds[0][1][0] == 0x4D  # board config first: it disables every triangle
    ranges = [(d[1], d[2]) for _, d in cmds[1:]]
    assert ranges == [(0, 2), (7, 7), (9, 10)]
    assert all(d[4] == 1 for _, d in cmds[1:])


def test_head_and_tail_give_values_and_diagnostics() -> None:
    dec = SkinDecoder()
    aid = skin_id(1, 0)
    assert aid == 0x410  # docx §7.7: board 1 streams TRG00 on 0x410
    assert dec.feed(aid, HEAD, 0.0) is None
    u = dec.feed(aid, TAIL, 0.001)
    assert u is not None
    assert (u.board, u.triangle) == (1, 0)
    assert list(u.values) == list(range(1, 13))
    assert u.out_of_range == (1 << 0) | (1 << 11)
    assert u.error == ERROR_NOTCONNECTED and not u.connected


@pytest.mark.parametrize("order", ["head_first", "tail_first"])
def test_halves_pair_in_either_order(order: str) -> None:
    dec = SkinDecoder()
    aid = skin_id(9, 5)
    halves = [HEAD, TAIL] if order == "head_first" else [TAIL, HEAD]
    assert dec.feed(aid, halves[0], 0.0) is None
    u = dec.feed(aid, halves[1], 0.0)
    assert u is not None and list(u.values) == list(range(1, 13))


def test_short_tail_has_no_diagnostics() -> None:
    dec = SkinDecoder()
    dec.feed(0x4A3, HEAD, 0.0)
    u = dec.feed(0x4A3, TAIL[:6], 0.0)
    assert u is not None and u.out_of_range is None and u.connected


@pytest.mark.parametrize("marker", [0x00, 0x80, 0x41, 0xC1, 0x7F, 0xFF])
def test_markers_other_than_0x40_and_0xc0_are_refused_and_counted(marker: int) -> None:
    """CanBusSkin compares data[0] with 0x40 / 0xC0 exactly; a frame with another first byte is
    neither half, and does not disturb the pairing of the real halves around it."""
    dec = SkinDecoder()
    assert dec.feed(0x4A3, HEAD, 0.0) is None
    assert dec.feed(0x4A3, bytes([marker]) + TAIL[1:], 0.0) is None
    assert dec.stats.bad_markers == 1
    u = dec.feed(0x4A3, TAIL, 0.0)
    assert u is not None and list(u.values) == list(range(1, 13))
    assert dec.stats.lost_halves == 0 and dec.stats.updates == 1


def _cycle(value: int) -> tuple[bytes, bytes]:
    return bytes([0x40] + [value] * 7), bytes([0xC0] + [value] * 5 + [0, 0])


def test_a_lost_half_never_mixes_two_cycles() -> None:
    dec = SkinDecoder(max_pair_gap=0.01)
    h1, _t1 = _cycle(100)
    h2, t2 = _cycle(50)
    dec.feed(0x480, h1, 0.00)  # its tail is lost
    assert dec.feed(0x480, h2, 0.05) is None
    u = dec.feed(0x480, t2, 0.051)
    assert u is not None and set(u.values) == {50}
    assert dec.stats.lost_halves == 1


def test_a_half_older_than_the_gap_is_dropped() -> None:
    dec = SkinDecoder(max_pair_gap=0.01)
    h1, _ = _cycle(100)
    _, t2 = _cycle(50)
    dec.feed(0x480, h1, 0.0)
    assert dec.feed(0x480, t2, 0.05) is None  # tail of the next cycle, head lost
    assert dec.stats.lost_halves == 1


def test_duplicated_frames_are_dropped_and_rest_cycles_still_update() -> None:
    dec = SkinDecoder(max_pair_gap=0.01)
    h, t = _cycle(240)
    frames = [(h, 0.0), (h, 0.0), (t, 0.0), (t, 0.0005)]  # each half twice in a row
    updates = [dec.feed(0x480, f, ts) for f, ts in frames]
    assert sum(u is not None for u in updates) == 1
    assert dec.stats.duplicates == 2 and dec.stats.lost_halves == 0
    # the next cycle (50 ms later) carries the same bytes at rest: still an update
    assert dec.feed(0x480, h, 0.05) is None
    assert dec.feed(0x480, t, 0.05) is not None


@pytest.mark.parametrize("period", [0.005, 0.010, 0.020, 0.050])
@pytest.mark.parametrize("tail_first", [False, True])
def test_every_cycle_is_an_update_whether_or_not_taxels_changed(
        period: float, tail_first: bool) -> None:
    """Head changes, tail stays the same (and an untouched skin: both the same): each cycle is
    one update, with the pairing window the driver derives from the period."""
    dec = SkinDecoder(max_pair_gap=min(0.02, period / 2))
    n = 100
    got = []
    for k in range(n):
        ts = k * period
        head = bytes([0x40] + [(k % 2) * 100 + 20] * 7) if k < n // 2 else bytes([0x40] + [240] * 7)
        tail = bytes([0xC0] + [240] * 5 + [0, 0])
        for f in ((tail, head) if tail_first else (head, tail)):
            u = dec.feed(0x480, f, ts + 0.0002)
            if u is not None:
                got.append(u)
    assert len(got) == n
    assert [u.values[0] for u in got[: n // 2]] == [(k % 2) * 100 + 20 for k in range(n // 2)]
    assert dec.stats.duplicates == 0 and dec.stats.lost_halves == 0


@pytest.mark.parametrize("lost", ["head", "tail"])
def test_after_a_lost_half_the_next_cycle_pairs_and_the_loss_is_counted(lost: str) -> None:
    """One lost half costs one update and is counted; no later update mixes two cycles."""
    period = 0.005
    dec = SkinDecoder(max_pair_gap=period / 2)
    got = []
    for k in range(20):
        head = bytes([0x40] + [k] * 7)
        tail = bytes([0xC0] + [k] * 5 + [0, 0])
        frames = [head, tail]
        if k == 5:
            frames.remove(head if lost == "head" else tail)
        for f in frames:
            u = dec.feed(0x480, f, k * period)
            if u is not None:
                got.append(u)
    assert [u.values[0] for u in got] == [k for k in range(20) if k != 5]
    assert all(len(set(u.values)) == 1 for u in got)
    assert dec.stats.lost_halves == 1


def test_several_boards_and_triangles_interleaved() -> None:
    dec = SkinDecoder({8: range(16), 9: (0, 3)})
    frames = []
    for board, tri in [(8, 0), (8, 15), (9, 3)]:
        v = board * 16 + tri
        h, t = _cycle(v)
        frames.append((skin_id(board, tri), h))
        frames.append((skin_id(board, tri), t))
    order = [0, 2, 4, 3, 1, 5]
    got = {}
    for i in order:
        u = dec.feed(*frames[i], 0.0)
        if u is not None:
            got[(u.board, u.triangle)] = set(u.values)
    assert got == {(8, 0): {128}, (8, 15): {143}, (9, 3): {147}}


def test_foreign_frames_are_ignored() -> None:
    dec = SkinDecoder({8: (0,)})
    h, t = _cycle(1)
    for aid in (0x581, 0x100, 0x785, 0x208, skin_id(8, 1), skin_id(9, 0), skin_id(8, 0, cls=3)):
        assert dec.feed(aid, h, 0.0) is None
        assert dec.feed(aid, t, 0.0) is None
    assert dec.stats.updates == 0 and dec.stats.ignored == 14


def test_legacy_class_3_only_when_asked() -> None:
    dec = SkinDecoder({8: (0,)}, classes=(4, 3))
    h, t = _cycle(7)
    dec.feed(skin_id(8, 0, cls=3), h, 0.0)
    assert dec.feed(skin_id(8, 0, cls=3), t, 0.0) is not None


@pytest.mark.parametrize(
    "aid, data",
    [(0x480, b""), (0x480, HEAD[:7]), (0x480, TAIL[:5]), (0x480, HEAD + b"\x00"), (0x1480, HEAD)],
)
def test_malformed_skin_frames_raise_protocol_error_then_decoding_goes_on(
    aid: int, data: bytes
) -> None:
    dec = SkinDecoder()
    with pytest.raises(ProtocolError):
        dec.feed(aid, data, 0.0)
    assert dec.stats.protocol_errors == 1
    dec.feed(0x480, HEAD, 0.0)
    assert dec.feed(0x480, TAIL, 0.0) is not None


def test_extended_or_remote_frames_in_a_skin_class_are_protocol_errors() -> None:
    import can

    dec = SkinDecoder()
    with pytest.raises(ProtocolError):
        dec.feed_message(can.Message(arbitration_id=0x480, data=HEAD, is_extended_id=True))
    with pytest.raises(ProtocolError):
        dec.feed_message(can.Message(arbitration_id=0x480, is_remote_frame=True, dlc=8,
                                     is_extended_id=False))
    assert dec.feed_message(can.Message(arbitration_id=0x480, data=HEAD, is_extended_id=False,
                                        timestamp=1.0)) is None
    u = dec.feed_message(can.Message(arbitration_id=0x480, data=TAIL, is_extended_id=False,
                                     timestamp=1.001))
    assert u is not None and u.t == 1.001
