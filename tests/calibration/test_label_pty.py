"""``tpc-hw label`` driven through a pseudo-terminal: keystrokes in, screen out.

The tool runs interactively (terminal keys, ANSI screen) on the default sim rig with the sim
teacher touching the sim skin; the test plays the teacher's keyboard: redo, keep, quit, Ctrl-C.
Every wait is bounded.
"""

from __future__ import annotations

import os
import pty
import select
import signal
import sys
import time

import pytest

from tpc_hw.tactile.dataset import load_recording

REVIEW = b"Enter/space: keep"


class Pty:
    def __init__(self, argv: list[str]) -> None:
        pid, fd = pty.fork()
        if pid == 0:  # child: the tool on the pty's slave side
            os.execv(sys.executable, [sys.executable, "-m", "tpc_hw", *argv])
        self.pid, self.fd = pid, fd
        self.screen = b""
        self.status: int | None = None

    def read_until(self, needle: bytes, count: int = 1, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.screen.count(needle) < count:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timeout waiting for {needle!r} x{count}; screen tail: "
                                     f"{self.screen[-600:]!r}")
            r, _, _ = select.select([self.fd], [], [], min(left, 0.5))
            if r:
                try:
                    data = os.read(self.fd, 65536)
                except OSError:  # child gone: the pty is closed
                    data = b""
                if not data:
                    raise AssertionError(f"tool exited before {needle!r}; screen tail: "
                                         f"{self.screen[-600:]!r}")
                self.screen += data

    def send(self, keys: bytes) -> None:
        os.write(self.fd, keys)

    def wait(self, timeout_s: float = 60.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.fd], [], [], 0.2)
            if r:
                try:
                    data = os.read(self.fd, 65536)
                except OSError:
                    data = b""
                self.screen += data
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                os.close(self.fd)
                return os.waitstatus_to_exitcode(status)
        os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)
        raise AssertionError("the tool did not exit")


@pytest.fixture
def out(tmp_path):
    return tmp_path / "touches.jsonl"


def test_redo_keep_and_quit_from_the_keyboard(out):
    t = Pty(["label", "--out", str(out), "--classes", "forward,up", "--examples", "2",
             "--sim-teacher", "--no-move", "--seed", "4"])
    t.read_until(REVIEW)  # first forward example recorded, tool asks keep/redo
    assert b"\x1b[H" in t.screen and b"FORWARD" in t.screen  # ANSI redraw, class shown
    assert b"TOUCH NOW" in t.screen and b"[" in t.screen  # prompt and live taxel view
    t.send(b"r")  # redo: discard it, record again
    t.read_until(REVIEW, 2)
    t.send(b"\r")  # keep
    t.read_until(REVIEW, 3)
    t.send(b"n")  # keep and go to the next class
    t.read_until(b"class 2/2: UP")
    t.read_until(REVIEW, 4)
    t.send(b"q")  # keep and quit
    assert t.wait() == 0
    assert b"3 examples kept (forward 2, up 1), 1 discarded" in t.screen
    rec = load_recording(out)
    assert [(e.cls, e.status) for e in rec.episodes] == [
        (0, "redo"), (0, "accepted"), (0, "accepted"), (2, "accepted")]
    assert all(e.contact.any() for e in rec.episodes)


def _interrupted_at_review(out, how):
    t = Pty(["label", "--out", str(out), "--classes", "in", "--examples", "3",
             "--sim-teacher", "--no-move", "--seed", "2"])
    t.read_until(REVIEW)
    if how == "ctrl-c":
        t.send(b"\x03")  # Ctrl-C at the review prompt (cbreak mode keeps signals)
    else:
        os.kill(t.pid, signal.SIGKILL)
    code = t.wait()
    (e,) = load_recording(out).episodes
    return code, e


def test_ctrl_c_at_review_keeps_the_example_as_a_kill_does(out, tmp_path):
    code, e = _interrupted_at_review(out, "ctrl-c")
    assert code == 130
    assert e.cls == 4 and e.contact.any() and len(e.t_ns) > 10
    killed_code, killed = _interrupted_at_review(tmp_path / "killed.jsonl", "kill")
    assert killed_code == -signal.SIGKILL
    assert e.status == killed.status == "incomplete"  # kept for training, marked unreviewed
    assert [u.index for u in load_recording(out).usable()] == [e.index]


def test_skip_key_during_review_moves_to_the_next_class(out):
    t = Pty(["label", "--out", str(out), "--classes", "down,out", "--examples", "3",
             "--sim-teacher", "--no-move"])
    t.read_until(REVIEW)
    t.send(b"s")  # discard this one and skip the class
    t.read_until(b"class 2/2: OUT")
    t.read_until(REVIEW, 2)
    t.send(b"q")
    assert t.wait() == 0
    assert [(e.cls, e.status) for e in load_recording(out).episodes] == [
        (3, "skipped"), (5, "accepted")]
