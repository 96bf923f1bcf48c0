"""Simulated touchpads with ``sample_thread``: reports are made on the device's own thread."""

from __future__ import annotations

import threading
import time

import numpy as np

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig


def test_sampler_thread_makes_the_reports_and_read_delivers_the_swipe():
    pads = SimTouchpads(
        SimTouchpadsConfig(rate_hz=500.0, noise_px=0.0, sample_thread=True),
        clock=MonotonicClock(),
        name="threaded_pads",
    )
    pads.open()
    try:
        th = pads._sampler
        assert th is not None and th.is_alive()
        pads.read()  # drop whatever was reported before the swipe
        pads.swipe(2, 0.0, 400.0, 0.2)  # 400 px/s along v on T2 for 0.2 s: 80 px in all
        deadline = time.monotonic() + 10.0  # bounded wait for the thread's reports
        total = 0.0
        while time.monotonic() < deadline:
            time.sleep(0.02)
            frame = pads.read()
            total += float(frame.dv[2])
            # done when the swipe is over and the thread has reported the finger lifted
            if not pads.swipes and total >= 79.0 and not frame.contact.any():
                break
        # every pixel of the swipe arrives (whole counts, at most one lost to rounding), on
        # that pad only, and it was counted by the thread, not by read()
        assert 79.0 <= total <= 80.0
        assert pads.sampler_steps > 0 and pads.sampler_cpu_ns > 0
        frame = pads.read()
        assert not np.any(frame.du) and not frame.contact.any()
    finally:
        pads.close()
    assert pads._sampler is None and not th.is_alive()
    assert not any(t.name == "threaded_pads-sampler" for t in threading.enumerate())


def test_sampler_option_is_ignored_on_a_simulated_clock():
    clock = SimClock()
    pads = SimTouchpads(SimTouchpadsConfig(sample_thread=True), clock=clock, name="lazy_pads")
    pads.open()
    try:
        assert pads._sampler is None
        pads.swipe(0, 100.0, 0.0, 0.1)
        clock.sleep_until(clock.now_ns() + 50_000_000)
        assert pads.read().du[0] != 0.0  # read() sampled lazily on the simulated clock
    finally:
        pads.close()
