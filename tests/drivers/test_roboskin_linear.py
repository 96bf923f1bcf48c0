"""The skin frame decoder takes time linear in its input: 1 MB of CAN frame data (8-byte
frames, fed one by one: lossy, duplicated, swapped, bad markers, foreign IDs) costs about four
times what 256 KB of the same traffic costs, measured in the same test (CPU time, best of 3);
a decoder whose per-frame cost grew with what it has seen would take far longer."""

from __future__ import annotations

import random

from tests.drivers.linearity import assert_linear
from tpc_hw.drivers.roboskin.codec import SkinDecoder, skin_id

PERIOD_S = 0.005


def traffic(n_bytes: int, seed: int = 2) -> tuple[list[tuple[int, bytes, float]], int]:
    """Frames of 2 boards x 16 triangles every 5 ms, untouched skin (the same bytes every
    cycle); returns the frames and how many cycles arrived complete."""
    rnd = random.Random(seed)
    frames: list[tuple[int, bytes, float]] = []
    size = 0
    complete = 0
    cycle = 0
    head = bytes([0x40] + [240] * 7)
    tail = bytes([0xC0] + [240] * 5 + [0, 0])
    while size < n_bytes:
        t = cycle * PERIOD_S
        for board in (8, 9):
            for tri in range(16):
                aid = skin_id(board, tri)
                halves = [head, tail] if rnd.random() < 0.7 else [tail, head]
                kept = 0
                for h in halves:
                    r = rnd.random()
                    if r < 0.03:
                        continue  # lost
                    if r < 0.05:
                        frames.append((aid, bytes([0x41]) + h[1:], t))  # bad marker
                        size += 8
                        continue
                    frames.append((aid, h, t))
                    kept += 1
                    if r < 0.08:
                        frames.append((aid, h, t))  # bus duplicate
                    size += 8
                complete += kept == 2
                if rnd.random() < 0.05:
                    frames.append((0x581, bytes(6), t))  # inertial class: ignored
        cycle += 1
    return frames, complete


def decode(frames: list[tuple[int, bytes, float]]) -> int:
    """Feed every frame; the number of triangle updates delivered."""
    dec = SkinDecoder({8: range(16), 9: range(16)}, max_pair_gap=PERIOD_S / 2)
    feed = dec.feed
    for aid, data, t in frames:
        feed(aid, data, t)  # nothing here is malformed: no ProtocolError
    return dec.stats.updates


def test_decoding_time_grows_linearly_with_the_input() -> None:
    small, c_small = traffic(256 * 1024)
    big, c_big = traffic(1024 * 1024)
    assert decode(small) == c_small  # every complete cycle, nothing else
    assert decode(big) == c_big
    assert_linear(lambda: decode(small), lambda: decode(big))
