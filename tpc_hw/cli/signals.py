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

The Python ``signal`` module does the work; this module only fixes the policy (one raise, exit
code from the signal number) in one place for every command.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType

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

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        if self.signum is not None:
            self.ignored += 1
            return
        self.signum = int(signum)
        self.event.set()
        if self.raising:
            raise Interrupted(signum)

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


def install() -> SignalLatch:
    """Install the process-wide latch (raising) once; :func:`tpc_hw.cli.main` does this."""
    global _LATCH
    if _LATCH is None:
        if threading.current_thread() is threading.main_thread():
            _SAVED.update({s: signal.getsignal(s) for s in SIGNALS})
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
    _LATCH = None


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
