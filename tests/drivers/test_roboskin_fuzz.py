"""Property-based fuzzing of the skin frame decoder: random frames, truncations, bit flips,
interleavings. Only ProtocolError may escape; decoding never mixes two cycles; after garbage
the next complete triangle decodes."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.drivers.roboskin.codec import SkinDecoder, TriangleUpdate, skin_id
from tpc_hw.errors import ProtocolError

FUZZ = settings(max_examples=300, deadline=None)

frames = st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))


def _feed(dec: SkinDecoder, aid: int, data: bytes, t: float) -> TriangleUpdate | None:
    try:
        return dec.feed(aid, data, t)
    except ProtocolError:
        return None


def _pair(board: int, tri: int, value: int) -> list[tuple[int, bytes]]:
    aid = skin_id(board, tri)
    return [(aid, bytes([0x40] + [value] * 7)), (aid, bytes([0xC0] + [value] * 5 + [0, 0]))]


@FUZZ
@given(st.lists(frames, max_size=60))
def test_random_frames_raise_only_protocol_error_then_a_triangle_decodes(garbage: list) -> None:
    dec = SkinDecoder({8: range(16), 9: range(16)}, max_pair_gap=0.01)
    for aid, data in garbage:
        u = _feed(dec, aid, data, 0.0)
        if u is not None:
            assert len(u.values) == 12 and 0 <= u.error <= 15
    # a later cycle of a real triangle decodes whatever came before
    out = [dec.feed(aid, data, 1.0) for aid, data in _pair(8, 3, 77)]
    assert out[0] is None and out[1] is not None and set(out[1].values) == {77}


@FUZZ
@given(st.integers(0, 7), st.integers(0, 63), st.integers(0, 10))
def test_bit_flips_and_truncations_raise_only_protocol_error(half: int, bit: int, cut: int) -> None:
    dec = SkinDecoder()
    aid, data = _pair(8, 1, 200)[half % 2]
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    for d in (bytes(flipped), data[:cut]):
        _feed(dec, aid, d, 0.0)
        _feed(dec, aid ^ (1 << (bit % 11)), d, 0.0)


@FUZZ
@given(
    st.lists(st.tuples(st.integers(8, 9), st.integers(0, 15)), min_size=1, max_size=6, unique=True),
    st.integers(1, 6),
    st.randoms(use_true_random=False),
    st.floats(0.0, 0.4),
    st.floats(0.0, 0.3),
)
def test_interleaved_lossy_duplicated_cycles_never_mix(
    tris: list, n_cycles: int, rnd, drop: float, dup: float
) -> None:
    """Halves of several triangles, shuffled within a cycle, some lost, some doubled: every
    update carries one cycle's bytes, of the triangle its ID names."""
    dec = SkinDecoder({8: range(16), 9: range(16)}, max_pair_gap=0.01)
    complete = 0
    for c in range(n_cycles):
        t = 0.05 * c
        wire = []
        for b, tri in tris:
            kept = 0
            for aid, data in _pair(b, tri, (b * 16 + tri + 40 * c) % 256):
                if rnd.random() < drop:
                    continue
                kept += 1
                wire.append((aid, data))
                if rnd.random() < dup:
                    wire.append((aid, data))
            complete += kept == 2
        rnd.shuffle(wire)
        for aid, data in wire:
            u = dec.feed(aid, data, t)
            if u is not None:
                assert set(u.values) == {(u.board * 16 + u.triangle + 40 * c) % 256}
    # every triangle cycle whose two halves both arrived gives exactly one update
    assert dec.stats.updates == complete
