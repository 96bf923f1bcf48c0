"""Event sequences as the Linux kernel sends them for a real multi-touch touchpad.

Shapes from Documentation/input/multi-touch-protocol.rst (protocol B: ``ABS_MT_SLOT``,
``ABS_MT_TRACKING_ID``, ``ABS_MT_POSITION_X/Y``, only changed values sent) and ``input-mt.c``
(pointer emulation after the slots: ``BTN_TOUCH``, ``BTN_TOOL_FINGER``/``DOUBLETAP``, ``ABS_X/Y``
of the oldest contact, ``MSC_TIMESTAMP``, then ``SYN_REPORT``), and ``input_reset_device``
(held keys released, then ``SYN_REPORT`` with value 1).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.waits import wait_for
from tpc_hw.drivers.touchpad import evdev as e
from tpc_hw.drivers.touchpad.driver import EvdevTouchpads, EvdevTouchpadsConfig
from tpc_hw.samples import Status
from tpc_hw.sim_backends.emulators.touchpad_evdev import TouchpadEvdevEmulator

T0 = 1_700_000_000.0
Ev = tuple[int, int, int]


class Pad:
    """Builds the kernel's frames: each frame is a list of (type, code, value)."""

    def __init__(self) -> None:
        self.t = T0

    def frame(self, *events: Ev, syn_value: int = 0) -> bytes:
        self.t += 0.007
        ts = int((self.t - int(self.t)) * 1e6)
        evs = [*events, (e.EV_MSC, e.MSC_TIMESTAMP, ts), (e.EV_SYN, e.SYN_REPORT, syn_value)]
        return b"".join(e.encode_event(self.t, *ev) for ev in evs)


def _abs(code: int) -> Callable[[int], Ev]:
    """The ``EV_ABS`` event of ``code`` with a value."""

    def event(value: int) -> Ev:
        return (e.EV_ABS, code, value)

    return event


slot, tid = _abs(e.ABS_MT_SLOT), _abs(e.ABS_MT_TRACKING_ID)
mx, my = _abs(e.ABS_MT_POSITION_X), _abs(e.ABS_MT_POSITION_Y)
px, py = _abs(e.ABS_X), _abs(e.ABS_Y)


def key(code: int, v: int) -> Ev:
    return (e.EV_KEY, code, v)


def first_down(pad: Pad) -> bytes:
    """Finger 1 (tracking id 200) lands in slot 0 at (1000, 2000)."""
    return pad.frame(tid(200), mx(1000), my(2000), key(e.BTN_TOUCH, 1),
                     key(e.BTN_TOOL_FINGER, 1), px(1000), py(2000))


def second_down(pad: Pad, x: int = 1400, y: int = 2100) -> bytes:
    """Finger 2 (id 201) lands in slot 1; the emulated pointer stays on finger 1."""
    return pad.frame(slot(1), tid(201), mx(x), my(y), key(e.BTN_TOOL_FINGER, 0),
                     key(e.BTN_TOOL_DOUBLETAP, 1))


def motion(reports: list[e.PadReport]) -> tuple[int, int]:
    return sum(r.abs_dx for r in reports), sum(r.abs_dy for r in reports)


def test_second_finger_moving_while_the_first_rests_is_no_motion() -> None:
    pad, dec = Pad(), e.EvdevDecoder()
    reports = dec.feed(first_down(pad) + second_down(pad))
    for x in range(1410, 1500, 10):  # only slot 1 moves; slot stays selected, so no ABS_MT_SLOT
        reports += dec.feed(pad.frame(mx(x)))
    assert motion(reports) == (0, 0)
    assert all(r.contact and r.finger == 200 for r in reports)
    assert reports[-1].fingers == 2 and (reports[-1].abs_x, reports[-1].abs_y) == (1000, 2000)
    # the first finger moves: that is the pad's motion
    reports = dec.feed(pad.frame(slot(0), mx(1030), my(1990), px(1030), py(1990)))
    assert motion(reports) == (30, -10) and dec.n_errors == 0


def test_first_finger_lifts_the_second_takes_over_without_a_jump() -> None:
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(first_down(pad) + second_down(pad))
    lift = pad.frame(slot(0), tid(-1), key(e.BTN_TOOL_DOUBLETAP, 0), key(e.BTN_TOOL_FINGER, 1),
                     px(1400), py(2100))
    (r,) = dec.feed(lift)
    assert r.contact and r.finger == 201 and r.fingers == 1
    assert (r.abs_dx, r.abs_dy) == (0, 0)  # the pointer moved 400 counts; the pad did not
    reports = dec.feed(pad.frame(slot(1), mx(1405), px(1405)) + pad.frame(my(2093), py(2093)))
    assert motion(reports) == (5, -7)
    (r,) = dec.feed(pad.frame(tid(-1), key(e.BTN_TOUCH, 0), key(e.BTN_TOOL_FINGER, 0)))
    assert r.contact is False and r.finger is None and r.fingers == 0


def test_a_new_touch_keeps_the_slot_position_the_kernel_did_not_resend() -> None:
    """ABS values are sent only when they change: a finger landing on the same x as the last
    one in that slot sends no ABS_MT_POSITION_X, and the old x is its position."""
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(first_down(pad) + pad.frame(tid(-1), key(e.BTN_TOUCH, 0),
                                         key(e.BTN_TOOL_FINGER, 0)))
    (down,) = dec.feed(pad.frame(tid(202), my(2500), key(e.BTN_TOUCH, 1),
                                 key(e.BTN_TOOL_FINGER, 1), py(2500)))
    assert down.contact and (down.abs_x, down.abs_y) == (1000, 2500)
    assert (down.abs_dx, down.abs_dy) == (0, 0)  # touch-down is a baseline
    assert motion(dec.feed(pad.frame(mx(1012), px(1012)))) == (12, 0)


def test_a_finger_replacing_another_in_the_same_frame_is_a_new_baseline() -> None:
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(first_down(pad))
    (r,) = dec.feed(pad.frame(tid(203), mx(3000), my(500), px(3000), py(500)))
    assert r.finger == 203 and (r.abs_dx, r.abs_dy) == (0, 0) and r.contact


def test_a_click_with_the_finger_down_is_a_button_not_a_lift() -> None:
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(first_down(pad))
    (click,) = dec.feed(pad.frame(mx(1003), px(1003), key(e.BTN_LEFT, 1)))
    assert click.contact and click.buttons == {e.BTN_LEFT} and click.abs_dx == 3
    (release,) = dec.feed(pad.frame(key(e.BTN_LEFT, 0)))
    assert release.contact and release.buttons == frozenset()


def test_single_touch_click_keeps_btn_touch_contact() -> None:
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(pad.frame(key(e.BTN_TOUCH, 1), px(10), py(20)))
    (r,) = dec.feed(pad.frame(key(e.BTN_LEFT, 1), px(14)))
    assert r.contact and r.buttons == {e.BTN_LEFT} and (r.abs_dx, r.abs_dy) == (4, 0)


def test_syn_report_value_1_after_key_release_ends_a_frame() -> None:
    """``input_reset_device`` (resume, a grab): the held keys are released and the frame is
    closed by SYN_REPORT with value 1; that frame and the next are ordinary frames."""
    pad, dec = Pad(), e.EvdevDecoder()
    dec.feed(first_down(pad) + pad.frame(key(e.BTN_LEFT, 1)))
    reset = b"".join(e.encode_event(pad.t, *ev) for ev in (
        key(e.BTN_LEFT, 0), key(e.BTN_TOUCH, 0), key(e.BTN_TOOL_FINGER, 0),
        (e.EV_SYN, e.SYN_REPORT, 1)))
    after = first_down(pad)
    reports = dec.feed(reset + after + pad.frame(mx(1010), px(1010)))
    assert [(r.contact, r.buttons, r.abs_dx) for r in reports] == [
        (False, frozenset(), 0), (True, frozenset(), 0), (True, frozenset(), 10)]
    assert dec.n_errors == 0 and not any(r.resync for r in reports)


def test_the_rig_may_choose_the_finger_by_slot() -> None:
    pad, dec = Pad(), e.EvdevDecoder(finger_slot=1)
    reports = dec.feed(first_down(pad))
    assert reports[-1].contact is False  # slot 1 is empty
    reports = dec.feed(second_down(pad) + pad.frame(mx(1450)) + pad.frame(slot(0), mx(900)))
    assert motion(reports) == (50, 0) and reports[-1].finger == 201


@pytest.mark.parametrize("finger_slot", [-1, 1])
def test_backend_on_a_multitouch_stream(finger_slot: int) -> None:
    """The evdev backend reading those frames from a pty: the resting finger's pad reports no
    motion, a click keeps the contact; with ``finger_slot = 1`` the second finger drives."""
    with tempfile.TemporaryDirectory() as d, TouchpadEvdevEmulator(d) as emu:
        emu.freeze()  # only our frames
        cfg = EvdevTouchpadsConfig(paths=emu.paths, scale_px=(2.0,) * 5, finger_slot=finger_slot)
        with EvdevTouchpads(cfg) as dev:
            pad = Pad()
            for i in range(5):
                emu.write_raw(i, pad.frame(key(e.BTN_TOUCH, 0)))
            wait_for(lambda: dev.read().stamp.status is Status.OK)
            emu.write_raw(0, first_down(pad) + second_down(pad))
            emu.write_raw(0, pad.frame(mx(1420)) + pad.frame(key(e.BTN_LEFT, 1)))
            du = dv = 0.0

            def read_all_26() -> bool:  # every event written above decoded, motion summed
                nonlocal du, dv, f
                done = dev.decoders[0].n_events >= 26
                f = dev.read()
                du, dv = du + f.du[0], dv + f.dv[0]
                return done

            f = None
            wait_for(read_all_26)
            assert f is not None
            assert dev.decoders[0].n_errors == 0
            assert bool(f.contact[0]) is True
            assert (du, dv) == ((0.0, 0.0) if finger_slot == -1 else (40.0, 0.0))
            assert np.all(~f.contact[1:])


def test_backend_follows_the_first_finger_of_an_emulated_multitouch_pad() -> None:
    """The emulator's ``mt`` pads speak protocol B with pointer emulation, as a real touchpad:
    a second finger moving, a click, the first finger lifting: only the driving finger's own
    motion is the pad's motion, and contact holds while a finger is down."""
    with (tempfile.TemporaryDirectory() as d, TouchpadEvdevEmulator(d, ("mt",) * 5) as emu,
          EvdevTouchpads(EvdevTouchpadsConfig(paths=emu.paths)) as dev):
        du = np.zeros(5)
        contact = np.zeros(5, dtype=bool)

        def poll() -> None:
            nonlocal contact
            f = dev.read()
            if f.stamp.status is Status.OK:
                du[:] += f.du
                contact = f.contact

        def frames(n: int) -> None:  # let n frames of every pad go by, reading all along
            target = emu.frames_sent + 5 * n
            wait_for(lambda: (poll(), emu.frames_sent >= target)[1])
            time.sleep(0.05)
            poll()

        wait_for(lambda: dev.read().stamp.status is Status.OK)
        emu.set_touch(0, True)
        wait_for(lambda: (poll(), bool(contact[0]))[1])
        emu.set_second_finger(0, True, 300, -40)  # lands and moves; the first rests
        emu.click(0, True)
        frames(5)
        assert du[0] == 0 and contact[0]
        emu.move(0, 12, 0)
        wait_for(lambda: (poll(), du[0] == 12)[1])
        emu.click(0, False)
        emu.set_touch(0, False)  # the first finger lifts: the second takes over
        frames(5)
        assert du[0] == 12 and contact[0]
        emu.set_second_finger(0, True, -5, 0)
        wait_for(lambda: (poll(), du[0] == 7)[1])
        emu.set_second_finger(0, False)
        wait_for(lambda: (poll(), not contact[0])[1])
        assert du[0] == 7 and np.all(du[1:] == 0)
        assert all(dec.n_errors == 0 for dec in dev.decoders)


mt_events = st.lists(st.one_of(
    st.tuples(st.just(e.EV_ABS), st.just(e.ABS_MT_SLOT), st.integers(-1, 3)),
    st.tuples(st.just(e.EV_ABS), st.just(e.ABS_MT_TRACKING_ID), st.integers(-1, 5)),
    st.tuples(st.just(e.EV_ABS), st.sampled_from([e.ABS_MT_POSITION_X, e.ABS_MT_POSITION_Y,
                                                  e.ABS_X, e.ABS_Y]), st.integers(0, 4095)),
    st.tuples(st.just(e.EV_KEY), st.sampled_from([e.BTN_TOUCH, e.BTN_LEFT, e.BTN_RIGHT,
                                                  e.BTN_TOOL_FINGER]), st.integers(0, 2)),
    st.tuples(st.just(e.EV_SYN), st.just(e.SYN_REPORT), st.integers(0, 1)),
    st.tuples(st.just(e.EV_SYN), st.just(e.SYN_DROPPED), st.just(0)),
), max_size=80)


@settings(max_examples=150, deadline=None)
@given(mt_events, st.lists(st.integers(0, 2000), max_size=8), st.integers(-1, 2))
def test_any_multitouch_sequence_decodes_the_same_in_any_chunking(
    events: list[Ev], cuts: list[int], finger_slot: int
) -> None:
    data = b"".join(e.encode_event(T0 + i * 1e-3, *ev) for i, ev in enumerate(events))
    whole = e.EvdevDecoder(finger_slot=finger_slot).feed(data)
    dec = e.EvdevDecoder(finger_slot=finger_slot)
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    assert [r for p in pieces for r in dec.feed(p)] == whole
    frames, dropping = 0, False  # every SYN_REPORT ends a frame, except one ending a drop
    for t, c, _ in events:
        if (t, c) == (e.EV_SYN, e.SYN_DROPPED):
            dropping = True
        elif (t, c) == (e.EV_SYN, e.SYN_REPORT):
            frames += not dropping
            dropping = False
    assert dec.n_errors == 0 and len(whole) == frames
    for r in whole:  # no motion without a contact that stayed down
        assert (r.abs_dx, r.abs_dy) == (0, 0) or r.contact is not False
        assert r.fingers >= (1 if r.contact and r.finger is not None else 0)
