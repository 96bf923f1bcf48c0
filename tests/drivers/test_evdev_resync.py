"""Resynchronisation of the evdev framer and decoder on garbage, bytes fed directly (no threads).

A misaligned 24-byte window must never be taken for an event: the framer re-locks only on an
alignment validated up to a SYN_REPORT, counts what it skipped, and after the re-lock every
valid record comes out, in order, with its exact timestamp. Frames follow the kernel's
SYN_DROPPED rule (Documentation/input/event-codes.rst): events up to and including the next
SYN_REPORT are ignored.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.drivers.touchpad import evdev as e

T0 = 1_700_000_000
GARBAGE = b"\x13garbage that is not an input_event \xff\xff\x7f"  # 39 bytes
Rec = tuple[int, int, int, int, int]


def pack(rec: Rec) -> bytes:
    return e.EVENT.pack(*rec)


def frame(sec: int, usec: int, *evs: tuple[int, int, int]) -> list[Rec]:
    body = [*evs, (e.EV_MSC, e.MSC_TIMESTAMP, 5), (e.EV_SYN, e.SYN_REPORT, 0)]
    return [(sec, usec, t, c, v) for t, c, v in body]


def raw(recs: list[Rec]) -> bytes:
    return b"".join(pack(r) for r in recs)


def test_garbage_then_syn_dropped_relocks_on_the_true_alignment() -> None:
    """The reproducer of the wrong re-lock (timestamps ~6e18 s, REL_X 7 lost, in sync)."""
    dec = e.EvdevDecoder()
    dropped = pack((T0, 0, e.EV_SYN, e.SYN_DROPPED, 0))
    assert [r.t_s for r in dec.feed(raw(frame(T0, 0)))] == [T0]
    assert dec.feed(GARBAGE + dropped) == [] and not dec.in_sync
    assert dec.n_errors == 1 and dec.n_skipped_bytes == len(GARBAGE)
    assert dec.feed(raw(frame(T0, 10_000))) == []  # the SYN_REPORT that ends the drop
    assert dec.in_sync
    moved = dec.feed(raw(frame(T0, 20_000, (e.EV_REL, e.REL_X, 7))))
    after = dec.feed(raw(frame(T0, 30_000)))
    assert [(r.t_s, r.rel_x) for r in moved + after] == [(T0 + 0.02, 7), (T0 + 0.03, 0)]
    assert dec.n_errors == 1 and dec.n_dropped_frames == 1 and dec.pending_bytes == 0


def test_zeroed_bytes_are_not_frames_at_time_zero() -> None:
    """A hole of zeros in a capture parses as SYN_REPORTs at t=0: they are garbage here."""
    dec = e.EvdevDecoder()
    stream = raw(frame(T0, 0)) + bytes(24 * 4) + raw(frame(T0, 500) + frame(T0 + 1, 0))
    assert [r.t_s for r in dec.feed(stream)] == [T0, T0 + 1]
    assert dec.n_errors == 1 and dec.n_skipped_bytes == 24 * 4


def test_a_stream_cut_mid_event_locks_on_the_first_whole_frame() -> None:
    recs = frame(T0, 0, (e.EV_REL, e.REL_X, 1)) + frame(T0, 10, (e.EV_REL, e.REL_X, 2))
    dec = e.EvdevDecoder()
    assert not dec.in_sync  # nothing validated yet
    out = dec.feed(raw(recs)[5:])  # a read that started 5 bytes into a record
    assert [(r.rel_x, r.t_s) for r in out] == [(2, T0 + 1e-5)]
    # re-locked on the torn frame's next record; that frame is dropped, as after SYN_DROPPED
    assert dec.n_errors == 1 and dec.n_skipped_bytes == 24 - 5 and dec.in_sync


def test_a_clock_step_loses_no_record() -> None:
    """A realtime clock set forward by years mid-stream (an RTC-less board meeting NTP) is
    not garbage: the same alignment validates over several frames, nothing is skipped."""
    t1 = T0 + 20 * 365 * 86_400
    recs = (frame(T0, 0, (e.EV_REL, e.REL_X, 1)) + frame(t1, 0, (e.EV_REL, e.REL_X, 2))
            + frame(t1, 10, (e.EV_REL, e.REL_X, 3)) + frame(t1, 20, (e.EV_REL, e.REL_X, 4)))
    framer = e.EvdevFramer()
    assert framer.feed(raw(recs)) == recs
    assert framer.n_errors == 0 and framer.n_skipped_bytes == 0


def test_records_wait_for_their_frame_to_validate() -> None:
    """Nothing from an alignment is emitted before it is validated, whatever the chunking."""
    framer = e.EvdevFramer()
    recs = frame(T0, 0, (e.EV_REL, e.REL_X, 1))
    data = raw(recs)
    assert framer.feed(data[:-1]) == [] and not framer.locked
    assert framer.feed(data[-1:]) == recs and framer.locked


# Property: random valid streams, random garbage between records.

kinds = st.sampled_from([(e.EV_REL, e.REL_X), (e.EV_REL, e.REL_Y), (e.EV_ABS, e.ABS_X),
                         (e.EV_ABS, e.ABS_MT_SLOT), (e.EV_KEY, e.BTN_TOUCH),
                         (e.EV_MSC, e.MSC_TIMESTAMP), (e.EV_SYN, e.SYN_DROPPED)])
bodies = st.lists(st.lists(st.tuples(kinds, st.integers(-(1 << 31), (1 << 31) - 1)),
                           max_size=6), min_size=1, max_size=12)


def stream_of(body_list: list[list[tuple[tuple[int, int], int]]], steps: list[int]) -> list[Rec]:
    """Frames (each closed by SYN_REPORT), one timestamp per frame, strictly increasing."""
    recs: list[Rec] = []
    t_us = T0 * 1_000_000
    for body, step in zip(body_list, steps, strict=False):
        t_us += step
        sec, usec = divmod(t_us, 1_000_000)
        for (t, c), v in body:
            value = v % 3 if t == e.EV_KEY else 0 if t == e.EV_SYN else v
            recs.append((sec, usec, t, c, value))
        recs.append((sec, usec, e.EV_SYN, e.SYN_REPORT, 0))
    return recs


def expected(recs: list[Rec], cuts: set[int]) -> list[Rec | None]:
    """What the framer must emit: garbage before record ``i`` for ``i`` in ``cuts``. Each
    stretch between garbage re-locks on its first record if a SYN_REPORT closes a frame in
    it (of two records at least, when there is no good timestamp to check the first against
    and the stretch is not the start of the stream), then every record of it is emitted; a
    lost stretch of bytes is one ``None``."""
    out: list[Rec | None] = []
    bounds = sorted({0, *cuts, len(recs)})
    skipping = False
    for a, b in zip(bounds, bounds[1:], strict=False):
        if a in cuts and not skipping:
            out.append(None)
            skipping = True
        seg = recs[a:b]
        least = 1 if any(r is not None for r in out) or not out else 2
        if any(r[2:4] == (e.EV_SYN, e.SYN_REPORT) and j + 1 >= least for j, r in enumerate(seg)):
            out.extend(seg)
            skipping = False
        elif not skipping:
            out.append(None)
            skipping = True
    return out


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]


@settings(max_examples=300, deadline=None)
@given(bodies, st.lists(st.integers(1, 3_000_000), min_size=12, max_size=12),
       st.dictionaries(st.integers(0, 90), st.binary(min_size=1, max_size=60), max_size=4),
       st.lists(st.integers(0, 5000), max_size=6))
def test_after_garbage_every_record_is_decoded_exactly_and_none_invented(
    body_list: list[list[tuple[tuple[int, int], int]]], steps: list[int],
    garbage: dict[int, bytes], cuts: list[int],
) -> None:
    recs = stream_of(body_list, steps)
    before = {i % len(recs): g for i, g in garbage.items()}
    data = b"".join(before.get(i, b"") + pack(r) for i, r in enumerate(recs))
    framer = e.EvdevFramer()
    got = [r for piece in chunked(data, cuts) for r in framer.feed(piece)]
    want = expected(recs, set(before))
    assert got == want  # in order, exact (tv_sec, tv_usec), nothing invented
    assert framer.n_errors == want.count(None)
    if want[-1] is not None:  # re-locked on the last stretch: nothing left over
        assert framer.pending_bytes == 0 and framer.locked
    else:  # a lone SYN_REPORT after garbage, no clock to check it: waits for more
        assert framer.pending_bytes <= 24 and not framer.locked
    lost = len(data) - 24 * sum(1 for r in want if r is not None)
    assert framer.n_skipped_bytes + framer.pending_bytes == lost


@settings(max_examples=200, deadline=None)
@given(bodies, st.lists(st.integers(1, 3_000_000), min_size=12, max_size=12),
       st.dictionaries(st.integers(0, 90), st.binary(min_size=1, max_size=60), max_size=4))
def test_decoded_frames_are_frames_of_the_stream(
    body_list: list[list[tuple[tuple[int, int], int]]], steps: list[int],
    garbage: dict[int, bytes],
) -> None:
    """Decoder level: every report is a real frame (its SYN_REPORT's exact time, its REL sums),
    in order, and frames after the first whole frame past the last garbage all come out."""
    recs = stream_of(body_list, steps)
    before = {i % len(recs): g for i, g in garbage.items()}
    data = b"".join(before.get(i, b"") + pack(r) for i, r in enumerate(recs))
    frames: list[tuple[float, int, int]] = []
    ends: list[int] = []
    rx = ry = 0
    for i, (sec, usec, t, c, v) in enumerate(recs):
        rx += v if (t, c) == (e.EV_REL, e.REL_X) else 0
        ry += v if (t, c) == (e.EV_REL, e.REL_Y) else 0
        if (t, c) == (e.EV_SYN, e.SYN_REPORT):
            frames.append((sec + usec * 1e-6, rx, ry))
            ends.append(i)
            rx = ry = 0
    got = [(r.t_s, r.rel_x, r.rel_y) for r in e.EvdevDecoder().feed(data)]
    it = iter(frames)
    assert all(g in it for g in got)  # a subsequence of the stream's frames
    # from the last garbage or SYN_DROPPED, one frame is dropped (kernel rule), the rest arrive
    marks = [i for i in before] + [i for i, r in enumerate(recs)
                                   if r[2:4] == (e.EV_SYN, e.SYN_DROPPED)]
    last = max(marks, default=-1)
    first_clean = next(k for k, end in enumerate(ends) if end >= last) + 1 if marks else 0
    tail = frames[first_clean:]
    assert got[len(got) - len(tail):] == tail


def test_a_frame_that_never_ends_is_not_buffered_without_bound() -> None:
    """After garbage, records that no SYN_REPORT closes are never validated nor kept forever."""
    framer = e.EvdevFramer()
    assert framer.feed(raw(frame(T0, 0))) == frame(T0, 0)
    assert framer.feed(GARBAGE) == [None]
    endless = raw([(T0, 1, e.EV_REL, e.REL_X, 1)] * 1000)
    for i in range(0, len(endless), 500):
        assert framer.feed(endless[i : i + 500]) == [] and not framer.locked
        assert framer.pending_bytes < e.EVENT_SIZE * e.RESYNC_WINDOW
    assert framer.n_skipped_bytes + framer.pending_bytes == len(GARBAGE) + len(endless)
    assert framer.n_skipped_bytes > len(endless) - e.EVENT_SIZE * e.RESYNC_WINDOW
