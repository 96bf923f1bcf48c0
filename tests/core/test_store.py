"""Atomic writes as a lab relies on them: no temporary file left behind, the file's mode kept
(issue 12, finding 9)."""

from __future__ import annotations

import os
import select
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tpc_hw.store import StoreError, atomic_write_bytes

REPO = Path(__file__).resolve().parents[2]

# The writer stops inside the atomic write (after the data, before the rename), says so, and
# waits there to be signalled: the worst moment for the temporary file.
STUCK_WRITER = """
import os, sys, time
from tpc_hw import store
from tpc_hw.cli import signals
if sys.argv[2] == "cli":
    signals.install()            # what `tpc-hw ...` does for every command
real_fsync = os.fsync
def fsync_then_wait(fd):
    real_fsync(fd)
    if os.path.basename(os.readlink(f"/proc/self/fd/{fd}")).endswith(".tmp"):
        print("in the write", flush=True)
        time.sleep(60)
store.os.fsync = fsync_then_wait
try:
    store.atomic_write_bytes(sys.argv[1], b"new" * 100000)
except KeyboardInterrupt as exc:  # as tpc_hw.cli.main does
    sys.exit(signals.exit_code(exc))
"""


def _stuck_writer(target: Path, mode: str) -> subprocess.Popen[str]:
    child = subprocess.Popen([sys.executable, "-c", STUCK_WRITER, str(target), mode],
                             stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert child.stdout is not None
    r, _, _ = select.select([child.stdout], [], [], 60)
    assert r and child.stdout.readline().strip() == "in the write"
    return child


def _tmp_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_sigterm_mid_write_leaves_no_temporary_file_and_the_old_content(tmp_path: Path) -> None:
    target = tmp_path / "policy.npz"
    target.write_bytes(b"old")
    child = _stuck_writer(target, "cli")
    assert len(_tmp_files(tmp_path)) == 1  # the write is under way
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=30) == 128 + signal.SIGTERM
    assert _tmp_files(tmp_path) == []
    assert target.read_bytes() == b"old"


def test_the_next_write_removes_what_a_kill_9_left(tmp_path: Path) -> None:
    target = tmp_path / "data.npz"
    child = _stuck_writer(target, "plain")
    child.kill()
    child.wait(timeout=30)
    assert len(_tmp_files(tmp_path)) == 1  # nobody can clean up after SIGKILL itself...
    atomic_write_bytes(target, b"fresh")
    assert _tmp_files(tmp_path) == []  # ...the next writer of that file does
    assert target.read_bytes() == b"fresh"


def test_a_temporary_file_of_a_live_writer_is_left_alone(tmp_path: Path) -> None:
    target = tmp_path / "data.npz"
    child = _stuck_writer(target, "plain")
    try:
        atomic_write_bytes(target, b"mine")
        assert len(_tmp_files(tmp_path)) == 1
    finally:
        child.kill()
        child.wait(timeout=30)


def test_an_exception_mid_write_removes_the_temporary_file(tmp_path: Path, monkeypatch) -> None:
    import tpc_hw.store as store

    def interrupted(*_a: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(store.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(tmp_path / "x.npz", b"data")
    assert list(tmp_path.iterdir()) == []


def test_a_new_file_honours_the_umask_and_a_rewrite_keeps_the_mode(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "new.npz", b"a")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.npz").stat().st_mode) == 0o640
    shared = tmp_path / "shared.npz"
    shared.write_bytes(b"x")
    shared.chmod(0o664)
    atomic_write_bytes(shared, b"y")
    assert stat.S_IMODE(shared.stat().st_mode) == 0o664 and shared.read_bytes() == b"y"


def test_writing_over_a_directory_is_a_store_error(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="is a directory"):
        atomic_write_bytes(tmp_path, b"x")
