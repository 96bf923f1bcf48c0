"""Bounded waits on a condition, for tests that run beside real threads and processes.

A test waits for the event it needs (a sample arrived, a counter moved), polling every
``poll_s``, never for a fixed time; the bound only ends a wait that would otherwise hang. It is
generous (:data:`WAIT_S`) because CI runs the whole suite on two loaded cores: a product that
works merely arrives later there, while a broken one still fails, at the bound.
"""

from __future__ import annotations

import time
from collections.abc import Callable

WAIT_S = 30.0
"""Default bound of a wait (s): far above any healthy delay, even on a loaded machine."""


def until(pred: Callable[[], object], timeout_s: float = WAIT_S, poll_s: float = 0.01) -> bool:
    """True as soon as ``pred()`` is true; False if it is still false after ``timeout_s``.

    Exceptions from ``pred`` propagate (a test may wait for a read to raise)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def wait_for(cond: Callable[[], object], timeout_s: float = WAIT_S, poll_s: float = 0.01,
             what: str = "condition") -> None:
    """:func:`until`, failing the test with AssertionError when the bound is reached."""
    if not until(cond, timeout_s, poll_s):
        raise AssertionError(f"{what} not reached within {timeout_s} s")
