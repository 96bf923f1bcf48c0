"""Labelled recordings: append-and-flush, crash tolerance, labels, redo/skip statuses."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from tpc_hw.store import StoreError
from tpc_hw.tactile.classifier import CLASS_NAMES
from tpc_hw.tactile.dataset import NULL, RecordingWriter, load_recording


def _frame(k: int) -> np.ndarray:
    return np.full(360, 240 - k % 7, dtype=np.uint8)


def test_round_trip_with_statuses_labels_and_valid_masks(tmp_path):
    p = tmp_path / "r.jsonl"
    valid = np.ones(360, bool)
    valid[[5, 300]] = False
    with RecordingWriter(p, 360, CLASS_NAMES) as w:
        w.begin_episode(3, 0)
        for k, c in enumerate([0, 0, 1, 1, 0, 1, 0, 0]):
            w.frame(k, _frame(k), bool(c), valid)
        w.end_episode("accepted", 9)
        w.begin_episode(4, 10)
        w.frame(11, _frame(1), True)
        w.end_episode("redo", 12)
    rec = load_recording(p)
    e0, e1 = rec.episodes
    assert (e0.cls, e0.status, e1.status) == (3, "accepted", "redo")
    np.testing.assert_array_equal(e0.raw[2], _frame(2))
    assert not e0.valid[0, 5] and e0.valid[0, 6]
    # class from the first to the last contact (a brief lift inside stays the class), null around
    assert list(e0.labels()) == [NULL, NULL, 3, 3, 3, 3, NULL, NULL]
    assert [e.index for e in rec.usable()] == [0]
    assert rec.counts() == {3: 1}


def test_appending_a_second_session_continues_the_episode_numbers(tmp_path):
    p = tmp_path / "r.jsonl"
    for _ in range(2):
        with RecordingWriter(p, 360, CLASS_NAMES) as w:
            w.begin_episode(0, 0)
            w.frame(1, _frame(0), True)
            w.end_episode("accepted", 2)
    assert [e.index for e in load_recording(p).episodes] == [0, 1]
    with pytest.raises(StoreError):
        RecordingWriter(p, 100, CLASS_NAMES)


def test_a_killed_writer_loses_no_recorded_frame_and_a_torn_line_is_ignored(tmp_path):
    p = tmp_path / "r.jsonl"
    code = textwrap.dedent(f"""
        import os, numpy as np
        from tpc_hw.tactile.dataset import RecordingWriter
        w = RecordingWriter({str(p)!r}, 360, ["a"])
        w.begin_episode(1, 0)
        for k in range(25):
            w.frame(k, np.full(360, 200, np.uint8), k > 5)
        w._f.write('{{"ep": 0, "t": 99, "c": 1, "raw": "ffff')  # torn by the crash
        w._f.flush()
        os._exit(9)  # no close, no end line
    """)
    r = subprocess.run([sys.executable, "-c", code], timeout=60)
    assert r.returncode == 9
    rec = load_recording(p)
    (e,) = rec.episodes
    assert e.status == "incomplete" and len(e.t_ns) == 25 and rec.n_torn == 1
    assert [x.index for x in rec.usable()] == [0]
    with RecordingWriter(p, 360, ["a"]) as w:  # appending after a crash repairs the tail
        w.begin_episode(2, 0)
        w.frame(0, _frame(0), True)
        w.end_episode("accepted", 1)
    assert [x.status for x in load_recording(p).episodes] == ["incomplete", "accepted"]


def test_corruption_before_the_end_is_an_error_naming_the_line(tmp_path):
    p = tmp_path / "r.jsonl"
    with RecordingWriter(p, 360, CLASS_NAMES) as w:
        w.begin_episode(0, 0)
        for k in range(3):
            w.frame(k, _frame(k), True)
    lines = p.read_text().splitlines()
    lines[3] = lines[3].replace('"raw":"', '"raw":"zz')
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(StoreError, match=":4:"):
        load_recording(p)
    (tmp_path / "x.jsonl").write_text("hello\n")
    with pytest.raises(StoreError):
        load_recording(tmp_path / "x.jsonl")
