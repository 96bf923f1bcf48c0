"""The I/O threads of the drivers: started on open, stopped and joined on close.

A driver's reader threads loop until their ``stop`` event is set; :func:`stop_threads` sets it
and joins each thread (bounded by ``JOIN_TIMEOUT_S``), except the calling one (a reader that
closes its own device on a fatal error must not join itself).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

JOIN_TIMEOUT_S = 2.0
"""Longest wait for one I/O thread to end on close (s)."""


def start_thread(stop: threading.Event, target: Callable[[], None], name: str
                 ) -> threading.Thread:
    """Clear ``stop`` and start ``target`` on a daemon thread called ``name``."""
    stop.clear()
    thread = threading.Thread(target=target, name=name, daemon=True)
    thread.start()
    return thread


def stop_threads(stop: threading.Event, threads: Iterable[threading.Thread | None]) -> None:
    """Set ``stop`` and join every thread but the caller's (``None`` entries are skipped)."""
    stop.set()
    for t in threads:
        if t is not None and t is not threading.current_thread():
            t.join(JOIN_TIMEOUT_S)
