"""SIGINT and SIGTERM for the commands that move an arm: stop it, then exit 128 + signal.

:func:`tpc_hw.cli.main` calls :func:`install` for every command: from then on both signals
raise :class:`Interrupted` (a ``KeyboardInterrupt``) in the main thread, so the ``finally``
blocks of the control loops and of :class:`~tpc_hw.control.rig_session.RigSession` stop the arm
on the way out, exactly as Ctrl-C does, and ``main`` exits 130 (SIGINT) or 143 (SIGTERM). Only
the first signal raises: a second one while the stop path runs is counted and ignored, so an
impatient double Ctrl-C cannot cut the stop short. Daemons (``serve``, ``up`` while it only
serves) switch to :func:`daemon_mode`: the signal only sets ``latch.event``, which their wait
loop polls before stopping the arms itself; :func:`raising_mode` switches back (``up`` when the
TPC execution starts, raising at once if a signal came meanwhile).

A raise that CPython swallows is raised again. A Python signal handler runs at the next
bytecode of the main thread, which may be inside a ctypes callback (numba and llvmlite call back
into Python while compiling a loop kernel) or a ``__del__``; an exception there cannot cross the
C frame, so CPython only hands it to ``sys.unraisablehook`` and the C call goes on. The latch
installs a hook that recognises its own :class:`Interrupted` and marks it ``pending``; the hook
notes the Python frame below the C call and sets a profile function (``sys.setprofile``, main
thread only) that raises the interrupt at that frame's next event (its next builtin call or its
return), that is, once the C call has returned; callbacks meanwhile run untouched. Loops may
also call :func:`check` every cycle and after long calls, which raises a pending interrupt at
once. A pending raise is not a second signal: the double-Ctrl-C guard still holds.

The Python ``signal`` module does the work; this module only fixes the policy (one raise, exit
code from the signal number) in one place for every command.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by SIGINT or SIGTERM; ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def exit_code(exc: BaseException) -> int:
    """128 + the signal number of an interrupt (plain Ctrl-C/KeyboardInterrupt: 130)."""
    return getattr(exc, "exit_code", 128 + signal.SIGINT)


class SignalLatch:
    """Signal handlers that record the first SIGINT/SIGTERM and optionally raise it once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.ignored = 0
        self.event = threading.Event()
        self.raising = True
        self.pending = False
        """The raise of ``signum`` was swallowed by CPython and is still to be delivered."""
        self.swallowed = 0
        """How many times a raise of this latch was swallowed (and raised again)."""
        self._last = 0
        """``id`` of the interrupt raised last (an id, so its traceback is not kept alive)."""

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        if self.signum is not None and not self.pending:
            self.ignored += 1
            return
        if self.signum is None:
            self.signum = int(signum)
            self.event.set()
        self.pending = False
        if self.raising:
            raise self._raised()

    def was_swallowed(self, exc: BaseException | None) -> bool:
        """Called with an exception CPython could not raise: True, and the interrupt marked
        pending, if it is this latch's."""
        if not isinstance(exc, Interrupted) or id(exc) != self._last or not self.raising:
            return False
        self._last = 0  # one swallow per raise
        self.pending = True
        self.swallowed += 1
        return True

    def check(self) -> None:
        """Raise a pending (swallowed) interrupt now; a no-op otherwise."""
        if self.pending and self.raising and self.signum is not None:
            self.pending = False
            raise self._raised()

    def _raised(self) -> Interrupted:
        """The interrupt to raise now, remembered so a swallow of it is recognised."""
        exc = Interrupted(self.signum or signal.SIGINT)
        self._last = id(exc)
        return exc

    @property
    def exit_code(self) -> int | None:
        return None if self.signum is None else 128 + self.signum

    def install(self) -> SignalLatch:
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                signal.signal(s, self)
        return self


_LATCH: SignalLatch | None = None
_SAVED: dict[int, object] = {}
_SAVED_HOOK: list[Any] = []


def _unraisable(unraisable: Any) -> None:
    """``sys.unraisablehook`` while the latch is installed: our swallowed interrupt is raised
    again below the C call (module docstring), anything else goes to the hook found by
    :func:`install`."""
    latch = _LATCH
    if latch is not None and latch.was_swallowed(unraisable.exc_value):
        _raise_at(sys._getframe(1), latch)
        return
    (_SAVED_HOOK[0] if _SAVED_HOOK else sys.__unraisablehook__)(unraisable)


def _raise_at(target: FrameType, latch: SignalLatch) -> None:
    """Raise the latch's pending interrupt at ``target``'s next profile event (main thread).

    ``target`` is the frame that made the C call (a callback's frame is gone by the time the
    hook runs); events of other frames, the callbacks', pass. Someone else's profiler is left
    alone: then only :func:`check` delivers."""
    if threading.current_thread() is not threading.main_thread() or sys.getprofile() is not None:
        return

    def profile(frame: FrameType, _event: str, _arg: object) -> None:
        if frame is target:
            sys.setprofile(None)
            latch.check()

    sys.setprofile(profile)


def install() -> SignalLatch:
    """Install the process-wide latch (raising) once; :func:`tpc_hw.cli.main` does this."""
    global _LATCH
    if _LATCH is None:
        if threading.current_thread() is threading.main_thread():
            _SAVED.update({s: signal.getsignal(s) for s in SIGNALS})
        _SAVED_HOOK[:] = [sys.unraisablehook]
        sys.unraisablehook = _unraisable
        _LATCH = SignalLatch()
    _LATCH.raising = True
    return _LATCH.install()


def uninstall() -> None:
    """Put back the handlers found by :func:`install` (main() in a test process, say)."""
    global _LATCH
    if threading.current_thread() is threading.main_thread():
        for s, h in _SAVED.items():
            signal.signal(s, h)  # type: ignore[arg-type]
    _SAVED.clear()
    if _SAVED_HOOK and sys.unraisablehook is _unraisable:
        sys.unraisablehook = _SAVED_HOOK[0]
    _SAVED_HOOK.clear()
    _LATCH = None


def check() -> None:
    """Raise a pending interrupt (one CPython swallowed) now: for loops, every cycle and after
    a long call (a kernel compile, say). A no-op without the latch or without a pending one."""
    if _LATCH is not None:
        _LATCH.check()


def daemon_mode() -> SignalLatch:
    """Daemons poll ``latch.event`` instead of being interrupted: handlers only record."""
    latch = install()
    latch.raising = False
    return latch


def raising_mode() -> SignalLatch:
    """From here a SIGINT/SIGTERM raises :class:`Interrupted` (once); if one already arrived
    while in daemon mode, raise it now."""
    latch = install()
    if latch.signum is not None:
        latch.raising = False
        raise Interrupted(latch.signum)
    return latch


def report_stop(command: str, session: object, exc: BaseException) -> None:
    """After an interrupt inside a :class:`~tpc_hw.control.rig_session.RigSession`: stop every
    arm, wait until it is still (bounded) and say so on stderr, one line per arm."""
    name = str(exc) or "SIGINT"
    for stop in session.stop_arms():  # type: ignore[attr-defined]
        print(
            f"tpc-hw {command}: {name}: arm stopped: {stop.describe()}", file=sys.stderr, flush=True
        )
