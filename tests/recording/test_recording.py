"""Recordings: exact round trips, crash tolerance (a real kill -9), replay through interfaces."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.procs import kill_9, reaped
from tests.recording.helpers import record_sim
from tpc_hw.clock import SimClock
from tpc_hw.config import build_device, parse_rig
from tpc_hw.errors import LifecycleError
from tpc_hw.recording.reader import RecordingReader
from tpc_hw.recording.replay import ReplayConfig, ReplayDevice
from tpc_hw.recording.writer import Recorder, RecordingError
from tpc_hw.samples import Status
from tpc_hw.transport import codec

REPO = Path(__file__).resolve().parents[2]


def test_recording_reads_back_every_sample_exactly(tmp_path: Path) -> None:
    path = tmp_path / "skin.mcap"
    written = record_sim(path, "skin", seconds=1.0)
    reader = RecordingReader(path)
    got = [m.message for m in reader.messages()]
    assert not reader.truncated
    assert len(got) == len(written) > 10
    for a, b in zip(written, got, strict=True):
        assert a.stamp == b.stamp
        assert np.array_equal(a.raw, b.raw) and np.array_equal(a.pressure, b.pressure)
    assert reader.topics() == {"tpc/rec/skin/state": len(written)}


def test_recorder_never_overwrites_and_rejects_bad_payloads(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    with Recorder(path) as rec:
        assert not rec.write_payload("tpc/r/x/state", b"garbage")
        assert rec.rejected.total == 1
    with pytest.raises(RecordingError, match="exists"):
        Recorder(path)
    (tmp_path / "not.mcap").write_bytes(b"hello world, not mcap")
    with pytest.raises(RecordingError, match="not an MCAP"):
        list(RecordingReader(tmp_path / "not.mcap").messages())


def test_a_file_cut_anywhere_reads_as_a_prefix(tmp_path: Path) -> None:
    path = tmp_path / "imu.mcap"
    written = record_sim(path, "imu", seconds=0.3)
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    previous = 0
    for cut in range(8, len(data), max(1, len(data) // 97)):
        cut_path.write_bytes(data[:cut])
        got = [m.message.stamp.seq for m in RecordingReader(cut_path).messages()]
        assert got == [s.stamp.seq for s in written[: len(got)]]
        assert len(got) >= previous
        previous = len(got)
    assert previous >= len(written) - 1


WRITER = """
import sys, time, numpy as np
from tpc_hw.recording.writer import Recorder
from tpc_hw.samples import JointState, Stamp
rec = Recorder(sys.argv[1])
for i in range(100000):
    rec.write_sample("tpc/crash/arm/state", JointState(Stamp(i, time.monotonic_ns()),
                     np.full(7, i * 1e-3), np.zeros(7)))
    print(i, flush=True)
    time.sleep(0.005)
"""


def test_kill_9_loses_at_most_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    last = -1
    with reaped(subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                                 stdout=subprocess.PIPE, text=True, cwd=REPO)) as child:
        assert child.stdout is not None
        for line in child.stdout:  # bounded: the child writes every 5 ms
            last = int(line)
            if last >= 300:
                break
        kill_9(child)
    reader = RecordingReader(path)
    seqs = [m.message.stamp.seq for m in reader.messages()]
    assert reader.truncated  # no summary: the process never finished the file
    assert seqs == list(range(len(seqs)))  # a clean prefix
    rate_per_s = 1 / 0.005
    assert seqs[-1] >= last - rate_per_s, f"lost {last - seqs[-1]} messages"
    assert _stock_seqs(path) == seqs  # the stock mcap reader reads the same


def _stock_seqs(path: Path) -> list[int]:
    """Sequence numbers as the stock ``mcap`` reader sees them (no tpc-hw code involved), on
    the codec channels (their Foxglove twins are decimated)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.sequence for _, ch, m in make_reader(f).iter_messages()
                if ch.metadata.get("codec")]


FLUSH_THEN_HANG = """
import sys, time, numpy as np
from tpc_hw.recording.writer import Recorder
from tpc_hw.samples import JointState, Stamp
rec = Recorder(sys.argv[1], flush_s=3600.0)   # only the explicit flush below
def put(i):
    rec.write_sample("tpc/crash/arm/state", JointState(Stamp(i, time.monotonic_ns()),
                     np.full(7, i * 1e-3), np.zeros(7)))
for i in range(300):
    put(i)
rec.flush()
for i in range(300, 350):  # written after the last flush: may be lost, must not break the file
    put(i)
print("flushed 300", flush=True)
time.sleep(60)
"""


def test_a_recording_cut_by_kill_9_is_read_by_the_stock_mcap_reader(tmp_path: Path) -> None:
    """Everything flushed before the kill is there, in order, for any MCAP tool."""
    path = tmp_path / "cut.mcap"
    with reaped(subprocess.Popen([sys.executable, "-c", FLUSH_THEN_HANG, str(path)],
                                 stdout=subprocess.PIPE, text=True, cwd=REPO)) as child:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "flushed 300"  # bounded: the child sleeps 60 s
        kill_9(child)
    assert _stock_seqs(path) == list(range(300))
    reader = RecordingReader(path)
    assert [m.message.stamp.seq for m in reader.messages()] == list(range(300))
    assert reader.truncated  # the project's reader says the recorder never closed it


def test_a_closed_recording_has_a_summary_the_stock_reader_uses(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "arm.mcap"
    written = record_sim(path, "arm", seconds=0.5)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        codec_ch = next(c.id for c in summary.channels.values() if c.metadata.get("codec"))
        counts = summary.statistics.channel_message_counts
        assert counts[codec_ch] == len(written) and summary.chunk_indexes
        assert [m.sequence for _, ch, m in reader.iter_messages() if ch.id == codec_ch] == [
            w.stamp.seq % (1 << 32) for w in written]
    assert not RecordingReader(path).truncated


def test_replay_plays_the_recording_on_the_injected_clock(tmp_path: Path) -> None:
    path = tmp_path / "imu.mcap"
    written = record_sim(path, "imu", seconds=1.0)
    clock = SimClock()
    dev = ReplayDevice(ReplayConfig(protocol="imu", path=str(path), device="imu"), clock=clock)
    with dev:
        first = dev.read()
        assert first.stamp.status is Status.OK and first.stamp.seq == written[0].stamp.seq
        t0 = written[0].stamp.t_host_ns
        for k in (5, 20, len(written) - 1):
            clock.advance(written[k].stamp.t_host_ns - t0 - (clock.now_ns() - dev._t_open_ns))
            s = dev.read()
            assert s.stamp.seq == written[k].stamp.seq
            assert np.array_equal(s.quat, written[k].quat)
        clock.advance_s(5.0)
        assert dev.read().stamp.seq == written[-1].stamp.seq  # ends on the last sample


def test_replayed_touchpads_lose_no_motion(tmp_path: Path) -> None:
    path = tmp_path / "pads.mcap"
    written = record_sim(path, "touchpads", seconds=1.0)
    total = np.sum([s.du for s in written], axis=0)
    clock = SimClock()
    with ReplayDevice(ReplayConfig(protocol="touchpads", path=str(path), device="touchpads"),
                      clock=clock) as dev:
        acc = np.zeros_like(total)
        for _ in range(30):  # reads slower than the recording's rate
            acc += dev.read().du
            clock.advance_s(0.05)
        assert np.allclose(acc, total)


def test_replay_backend_from_a_rig_and_a_read_only_arm(tmp_path: Path) -> None:
    path = tmp_path / "arm.mcap"
    record_sim(path, "arm", seconds=0.2)
    rig = parse_rig({"devices": {"arm": {"backend": "replay", "protocol": "arm",
                                         "path": str(path), "device": "arm"}}})
    assert rig.devices["arm"].protocol == "arm"
    with build_device(rig.devices["arm"], SimClock()) as arm:
        assert len(arm.read().q) == 7 and len(arm.joint_names) == 7
        arm.activate()
        with pytest.raises(LifecycleError, match="cannot be commanded"):
            arm.send_velocity(np.zeros(7))
        arm.stop()


def test_codec_payloads_are_recorded_unchanged(tmp_path: Path) -> None:
    from tpc_hw.samples import JointState, Stamp

    s = JointState(Stamp(7, 123, 0.5), np.arange(7.0), np.ones(7), tuple("abcdefg"))
    path = tmp_path / "one.mcap"
    with Recorder(path) as rec:
        assert rec.write_payload("tpc/r/arm/state", codec.encode(s), log_time_ns=5)
    (m,) = list(RecordingReader(path).messages())
    assert m.topic == "tpc/r/arm/state" and m.log_time_ns == 5 and m.publish_time_ns == 123
    assert codec.encode(m.message) == codec.encode(s)
