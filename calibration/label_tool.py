"""``tpc-hw label``: the interactive touch-labelling procedure of seed 003 §3.1.

For each movement class the robot moves briefly in that direction (:class:`ArmMover`), the tool
measures the untouched baseline, prompts the teacher to touch the way that would have caused
that movement, records the swipe with a live view of the active taxels, and ends the example
``release_s`` after the contact stops. Frames before the first and after the last contact are
labelled null (:meth:`tpc_hw.tactile.dataset.Episode.labels`). Every frame is appended to the
recording and flushed as it comes (:class:`~tpc_hw.tactile.dataset.RecordingWriter`), so Ctrl-C or
a crash loses nothing recorded.

Keys (single keystrokes, no Enter needed; the terminal is in cbreak mode, which keeps Ctrl-C):
``Enter``/``space`` keep the example, ``r`` redo (discard it and record again), ``s`` skip the
rest of this class, ``n`` keep and go to the next class, ``q`` quit (the example just recorded is
kept). ``r``, ``s`` and ``q`` also work while recording. Ctrl-C (or SIGTERM) at the keep/redo
prompt keeps the example just recorded, marked ``incomplete`` (not reviewed), exactly as a
``kill -9`` at that point leaves it; Ctrl-C while recording ends the example ``aborted``.

Output is plain text with a few ANSI sequences (clear, home, erase line, reverse video): it works
in any terminal, over SSH, without curses. With ``ansi=False`` (output not a terminal) the
screen becomes a plain log. In scripted mode the keys come from a list and the touches from a sim
teacher (:mod:`tpc_hw.sim_backends.skin_teacher`), on the simulated clock: as fast as the
computation allows, for tests and the demo.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import IO, Any, Protocol

import numpy as np

from tpc_hw.errors import DeviceTimeoutError
from tpc_hw.interfaces import TactileSkin
from tpc_hw.tactile.classifier import CLASS_NAMES
from tpc_hw.tactile.dataset import RecordingWriter

SHADES = " .:-=+*#%@"


@dataclass(frozen=True)
class LabelConfig:
    """Timing (s, on the skin device's clock) and contact detection of the procedure."""

    classes: tuple[int, ...] = tuple(range(8))
    examples: int = 5
    """Examples per class (the teacher may stop a class early with ``n`` or ``s``)."""
    baseline_s: float = 0.5
    contact_threshold: float = 12.0
    """Contact = some taxel's activation above its baseline by more than this (raw units)."""
    release_s: float = 0.6
    wait_touch_s: float = 20.0
    max_example_s: float = 10.0
    review: bool = True
    """Ask keep/redo after each example (scripted mode takes the next scripted key)."""


class Keys(Protocol):
    def poll(self, timeout_s: float) -> str | None:
        """One keystroke, waiting at most ``timeout_s`` (0: just look), or None."""
        ...


class ScriptedKeys:
    """Keys from a list; once it is used up, every poll answers ``default``."""

    def __init__(self, keys: Iterable[str] = (), default: str | None = "\n") -> None:
        self._keys = list(keys)
        self.default = default

    def poll(self, timeout_s: float) -> str | None:
        if timeout_s <= 0:
            return None  # scripted keys only answer questions, never interrupt a recording
        return self._keys.pop(0) if self._keys else self.default


class TerminalKeys:
    """Single keystrokes from a terminal in cbreak mode (restored on exit). Ctrl-C still works."""

    def __init__(self, fd: int | None = None) -> None:
        self.fd = sys.stdin.fileno() if fd is None else fd
        self._saved: Any = None

    def __enter__(self) -> TerminalKeys:
        if os.isatty(self.fd):
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def poll(self, timeout_s: float) -> str | None:
        r, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        if not r:
            return None
        data = os.read(self.fd, 1)
        if not data:
            return "q"  # end of input: behave as quit
        ch = data.decode("latin-1")
        if ch == "\x03":
            raise KeyboardInterrupt
        return "\n" if ch == "\r" else ch


class Screen:
    """Status lines plus a live taxel view; ANSI redraw, or a plain log when ``ansi`` is False."""

    def __init__(self, out: IO[str], ansi: bool) -> None:
        self.out = out
        self.ansi = ansi
        self._last_status = ""

    def show(self, title: str, lines: list[str], view: str = "", live: bool = False) -> None:
        """Redraw (ANSI) or log the status; ``live`` updates are not logged in plain mode."""
        if not self.ansi and live:
            return
        if self.ansi:
            body = [f"\x1b[7m {title} \x1b[0m", *lines, "", *view.splitlines()]
            self.out.write("\x1b[H" + "".join(line + "\x1b[K\r\n" for line in body) + "\x1b[J")
        else:
            status = "\n".join([f"== {title}", *lines])
            if status != self._last_status:
                self.out.write(status + "\n")
                self._last_status = status
        self.out.flush()

    def clear(self) -> None:
        if self.ansi:
            self.out.write("\x1b[2J\x1b[H")
            self.out.flush()


def taxel_view(activation: np.ndarray, per_row: int = 10, group: int = 12) -> str:
    """Text picture of the skin: one 12-character group per triangle, shaded by activation."""
    a = np.clip(np.nan_to_num(activation) / 100.0, 0.0, 1.0)
    chars = [SHADES[int(round(x * (len(SHADES) - 1)))] for x in a]
    groups = ["".join(chars[i:i + group]) for i in range(0, len(chars), group)]
    rows = [" ".join(f"[{g}]" for g in groups[i:i + per_row])
            for i in range(0, len(groups), per_row)]
    return "\n".join(rows)


class Teacher(Protocol):
    def reaction_s(self) -> float:
        """Delay between the prompt and the start of the touch (s)."""
        ...

    def perform(self, cls: int) -> None:
        """Start the touch of class ``cls`` now (a sim teacher scripts the sim skin)."""
        ...


class Mover(Protocol):
    def demonstrate(self, cls: int) -> None:
        """Move the robot briefly in the direction of class ``cls`` (and back)."""
        ...


@dataclass
class LabelSummary:
    accepted: dict[int, int]
    discarded: int
    quit: bool

    def describe(self) -> str:
        per = ", ".join(f"{CLASS_NAMES[c]} {n}" for c, n in sorted(self.accepted.items()))
        return (f"{sum(self.accepted.values())} examples kept ({per or 'none'}), "
                f"{self.discarded} discarded{', quit early' if self.quit else ''}")


class _Quit(Exception):
    pass


class Labeller:
    """Runs the procedure on an open skin; writes every frame to ``writer``."""

    def __init__(self, skin: TactileSkin, writer: RecordingWriter, keys: Keys, screen: Screen,
                 config: LabelConfig = LabelConfig(), *, teacher: Teacher | None = None,
                 mover: Mover | None = None, rate_hz: float = 10.0,
                 on_frame: Callable[[int], None] | None = None) -> None:
        self.skin = skin
        self.writer = writer
        self.keys = keys
        self.screen = screen
        self.config = config
        self.teacher = teacher
        self.mover = mover
        self.period_ns = round(1e9 / rate_hz)
        self.on_frame = on_frame
        self._clock = skin.clock  # type: ignore[attr-defined]
        self._next_ns = self._clock.now_ns()
        self._seq = -1
        self.accepted: dict[int, int] = {}
        self.discarded = 0

    # -- frames ------------------------------------------------------------------------------
    def _next_frame(self) -> Any:
        """Wait for the next skin period and return a new OK frame (bounded: 10 periods)."""
        for _ in range(10):
            # re-anchor after anything else used the clock (robot motion, a slow prompt)
            self._next_ns = max(self._next_ns + self.period_ns, self._clock.now_ns())
            self._clock.sleep_until(self._next_ns)
            f = self.skin.read()
            if f.stamp.ok and f.stamp.seq != self._seq:
                self._seq = f.stamp.seq
                if self.on_frame is not None:
                    self.on_frame(self._next_ns)
                return f
        raise DeviceTimeoutError("skin produced no new frame for 10 periods")

    def _baseline(self) -> np.ndarray:
        n = max(1, round(self.config.baseline_s * 1e9 / self.period_ns))
        frames = [self._next_frame().raw.astype(np.float64) for _ in range(n)]
        return np.median(np.stack(frames), axis=0)

    # -- procedure ---------------------------------------------------------------------------
    def run(self) -> LabelSummary:
        self.screen.clear()
        quit_ = False
        try:
            for k, cls in enumerate(self.config.classes):
                self._run_class(k, cls)
        except _Quit:
            quit_ = True
        finally:
            self.writer.sync()
        return LabelSummary(dict(self.accepted), self.discarded, quit_)

    def _title(self, k: int, cls: int) -> str:
        return (f"class {k + 1}/{len(self.config.classes)}: {CLASS_NAMES[cls].upper()}  "
                f"({self.accepted.get(cls, 0)}/{self.config.examples} kept)")

    def _run_class(self, k: int, cls: int) -> None:
        name = CLASS_NAMES[cls].upper()
        if self.mover is not None:
            self.screen.show(self._title(k, cls), [f"Watch: the robot moves {name}."])
            self.mover.demonstrate(cls)
        while self.accepted.get(cls, 0) < self.config.examples:
            outcome = self._example(k, cls)
            if outcome == "skip":
                return
            if outcome == "next":
                return

    def _example(self, k: int, cls: int) -> str:
        c = self.config
        title = self._title(k, cls)
        self.screen.show(title, ["Hands off the skin: measuring the baseline..."])
        base = self._baseline()
        t0 = self._clock.now_ns()
        self.writer.begin_episode(cls, t0)
        self.screen.show(title, [f"TOUCH NOW: touch the arm the way that would move it "
                                 f"{CLASS_NAMES[cls].upper()}.",
                                 "keys: r redo, s skip class, q quit"])
        delay_ns = round(self.teacher.reaction_s() * 1e9) if self.teacher is not None else 0
        performed = self.teacher is None
        first = last = None
        n = 0
        while True:
            if not performed and self._clock.now_ns() - t0 >= delay_ns:
                self.teacher.perform(cls)  # type: ignore[union-attr]
                performed = True
            f = self._next_frame()
            t = self._clock.now_ns()
            act = base - f.raw.astype(np.float64)
            act[~np.asarray(f.valid, dtype=bool)] = 0.0
            contact = bool(act.max(initial=0.0) > c.contact_threshold)
            self.writer.frame(t, f.raw, contact, f.valid)
            n += 1
            if contact:
                first = t if first is None else first
                last = t
            state = ("contact" if contact else "released" if first is not None else "waiting")
            self.screen.show(title, [f"recording: {n} frames, {state}   "
                                     "keys: r redo, s skip class, q quit"], taxel_view(act),
                             live=True)
            key = self.keys.poll(0.0)
            if key in ("r", "s", "q"):
                self.writer.end_episode({"r": "redo", "s": "skipped", "q": "aborted"}[key], t)
                self.discarded += 1
                if key == "q":
                    raise _Quit
                return "skip" if key == "s" else "redo"
            if first is None and t - t0 > c.wait_touch_s * 1e9:
                self.writer.end_episode("skipped", t)
                self.discarded += 1
                return self._ask(title, ["No touch detected."], retry=True)
            if last is not None and (t - last > c.release_s * 1e9
                                     or t - first > c.max_example_s * 1e9):
                break
        dur = (last - first) * 1e-9
        lines = [f"Recorded {n} frames, contact {dur:.1f} s."]
        if not c.review:
            self.writer.end_episode("accepted", t)
            self.accepted[cls] = self.accepted.get(cls, 0) + 1
            return "keep"
        return self._ask(title, lines, retry=False, t=t, cls=cls)

    def _ask(self, title: str, lines: list[str], *, retry: bool, t: int = 0, cls: int = -1) -> str:
        prompt = ("Enter: try again   s: skip class   q: quit" if retry else
                  "Enter/space: keep   r: redo   n: keep, next class   s: skip class   "
                  "q: keep, quit")
        self.screen.show(title, [*lines, prompt])
        for _ in range(100_000):  # bounded: a teacher can leave the prompt open for many hours
            try:
                key = self.keys.poll(1.0)
            except KeyboardInterrupt:
                if not retry:  # Ctrl-C at keep/redo: keep it unreviewed, as a kill -9 does
                    self.writer.end_episode("incomplete", t)
                raise
            if key is None:
                continue
            if retry:
                if key in ("\n", " ", "r"):
                    return "redo"
                if key == "s":
                    return "skip"
                if key == "q":
                    raise _Quit
                continue
            if key in ("\n", " ", "n", "q"):
                self.writer.end_episode("accepted", t)
                self.accepted[cls] = self.accepted.get(cls, 0) + 1
                if key == "q":
                    raise _Quit
                return "next" if key == "n" else "keep"
            if key in ("r", "s"):
                self.writer.end_episode("redo" if key == "r" else "skipped", t)
                self.discarded += 1
                return "redo" if key == "r" else "skip"
        raise _Quit


def run_scripted(out: str, *, examples: int = 10, seed: int = 0,
                 classes: tuple[int, ...] = tuple(range(8)), keys: Iterable[str] = (),
                 rate_hz: float = 10.0, skin: Any = None, log: IO[str] | None = None,
                 ) -> LabelSummary:
    """A whole scripted labelling session on a fresh ``sim.skin`` (SimClock) with the sim
    teacher: for tests and the demo. ``skin``: use this opened sim skin instead."""
    import io

    from tpc_hw.clock import SimClock
    from tpc_hw.sim_backends.skin import SimSkin
    from tpc_hw.sim_backends.skin_teacher import SkinTeacher

    own = skin is None
    if own:
        skin = SimSkin(clock=SimClock(), seed=seed).open()
    try:
        with RecordingWriter(out, len(skin.taxel_ids), CLASS_NAMES,
                             {"teacher": "sim", "seed": seed}, layout=skin.layout) as writer:
            lab = Labeller(skin, writer, ScriptedKeys(keys), Screen(log or io.StringIO(), False),
                           LabelConfig(classes=classes, examples=examples),
                           teacher=SkinTeacher(skin, seed=seed), rate_hz=rate_hz)
            return lab.run()
    finally:
        if own:
            skin.close()
