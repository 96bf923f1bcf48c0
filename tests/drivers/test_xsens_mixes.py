"""XSens MTi message mixes that real devices send (reference ``xsens_xbus.md`` §3): GNSS-only
and barometer-only MTData2 between the IMU messages, Euler-only or rotation-matrix-only
orientation, no acceleration / rate of turn, the status byte without the status word, sample
times out of order. Messages are built here from the reference (packet ids, layouts), fed to
one :class:`MtiLink` and to the ``xsens.xbus`` device without serial ports; then the same
mixes end to end from emulated MTi devices left on stored settings."""

from __future__ import annotations

import contextlib
import math
import os
import struct
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.drivers.xsens import XsensXbus, XsensXbusConfig
from tpc_hw.drivers.xsens.codec import XbusMessage
from tpc_hw.drivers.xsens.device import MtiLink
from tpc_hw.errors import StaleDataError
from tpc_hw.samples import Status
from tpc_hw.sim_backends.emulators.xsens_mti import MtiEmulator, spin_source

MTDATA2 = 0x36
PACKET_COUNTER, SAMPLE_TIME_FINE = 0x1020, 0x1060
QUATERNION, ROTATION_MATRIX, EULER = 0x2010, 0x2020, 0x2030
BARO, ACC, GYRO = 0x3010, 0x4020, 0x8020
GNSS_PVT = 0x7010
STATUS_BYTE, STATUS_WORD = 0xE010, 0xE020
NED, NWU = 0x4, 0x8


def packet(did: int, content: bytes) -> bytes:
    return struct.pack(">HB", did, len(content)) + content


def f32(*values: float) -> bytes:
    return struct.pack(f">{len(values)}f", *values)


def imu_message(counter: int, t_s: float, orientation: bytes, *, acc: bool = True,
                gyro: bool = True, status: bytes | None = None) -> XbusMessage:
    body = (packet(PACKET_COUNTER, struct.pack(">H", counter & 0xFFFF))
            + packet(SAMPLE_TIME_FINE, struct.pack(">I", round(t_s * 10_000) & 0xFFFFFFFF))
            + orientation)
    if acc:
        body += packet(ACC, f32(0.1, -0.2, 9.81))
    if gyro:
        body += packet(GYRO, f32(0.0, 0.0, 0.5))
    body += packet(STATUS_WORD, struct.pack(">I", 3)) if status is None else status
    return XbusMessage(MTDATA2, body)


def gnss_only(counter: int, t_s: float) -> XbusMessage:
    """A GNSSPVTData message (94 bytes, §3.1 example ``faff367c70105e``), 45 ms older."""
    return XbusMessage(MTDATA2, packet(PACKET_COUNTER, struct.pack(">H", counter))
                       + packet(SAMPLE_TIME_FINE, struct.pack(">I", round((t_s - 0.045) * 1e4)))
                       + packet(GNSS_PVT, bytes(range(94))))


def baro_only(counter: int, t_s: float) -> XbusMessage:
    return XbusMessage(MTDATA2, packet(PACKET_COUNTER, struct.pack(">H", counter))
                       + packet(SAMPLE_TIME_FINE, struct.pack(">I", round(t_s * 1e4)))
                       + packet(BARO, struct.pack(">I", 101_325)))


def quat_packet(q: Any, frame: int = 0) -> bytes:
    return packet(QUATERNION | frame, f32(*q))


def same_rotation(a: Any, b: Any, atol: float = 2e-6) -> bool:
    """Unit quaternions a, b (wxyz) describe the same rotation (q and -q alike)."""
    return abs(abs(float(np.dot(a, b))) - 1.0) < atol


def wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def link() -> MtiLink:
    return MtiLink("unused", clock=SimClock(), name="mti")


# -- messages without orientation ---------------------------------------------------------------
def test_gnss_and_baro_messages_never_replace_the_imu_sample() -> None:
    """A device left on stored settings with GNSS output: GNSSPVT-only messages (older sample
    time) and barometer-only messages between the IMU messages update their own fields."""
    mti = link()
    q = (math.cos(0.2), 0.0, 0.0, math.sin(0.2))
    t_dev = []
    for k in range(40):
        t = 10.0 + 0.01 * k
        mti.handle(imu_message(k, t, quat_packet(q)))
        s = mti.latest
        assert s is not None and s.counter == k
        if k % 4 == 0:
            mti.handle(gnss_only(k, t))
        if k % 5 == 0:
            mti.handle(baro_only(k, t))
        assert mti.latest is s  # untouched by GNSS / baro
        t_dev.append(s.t_device_s)
    assert mti.samples == 40
    assert mti.other_messages == 10 + 8
    assert mti.latest_other is not None and mti.latest_other.sample_time_fine is not None
    assert all(b > a for a, b in zip(t_dev, t_dev[1:], strict=False))


def test_a_sample_time_going_backwards_never_reaches_the_sample() -> None:
    """An IMU message older than the previous one (misordered or retransmitted) is dropped
    and counted; SampleTimeFine's 32-bit wrap is not mistaken for it."""
    mti = link()
    q = quat_packet((1.0, 0.0, 0.0, 0.0))
    mti.handle(imu_message(1, 100.0, q))
    mti.handle(imu_message(2, 99.95, q))
    assert mti.latest is not None and mti.latest.counter == 1 and mti.out_of_order == 1
    wrap_s = 2**32 / 10_000
    mti.handle(imu_message(3, wrap_s - 0.01, q))
    mti.handle(imu_message(4, wrap_s + 0.01, q))  # the tick counter wrapped to 100
    s = mti.latest
    assert s is not None and s.counter == 4
    assert s.t_device_s == pytest.approx(wrap_s + 0.01, abs=1e-4)
    assert mti.out_of_order == 1


# -- orientation forms ----------------------------------------------------------------------------
ROTATIONS = [Rotation.from_euler("ZYX", a, degrees=True) for a in
             ((30, 20, 10), (-170, 5, 175), (90, 89, -45), (0, -60, 0), (135, 0, -179))]


@pytest.mark.parametrize("r", ROTATIONS, ids=lambda r: str(np.round(r.as_euler("ZYX", True))))
def test_euler_only_output_gives_the_quaternion(r: Rotation) -> None:
    """Euler angles are roll, pitch, yaw (degrees) of the Z-Y'-X'' sequence (§3.3)."""
    yaw, pitch, roll = r.as_euler("ZYX", degrees=True)
    mti = link()
    mti.handle(imu_message(0, 1.0, packet(EULER, f32(roll, pitch, yaw))))
    s = mti.latest
    assert s is not None and s.quat is not None
    assert np.linalg.norm(s.quat) == pytest.approx(1.0, abs=1e-9)
    assert same_rotation(s.quat, wxyz(r), atol=1e-6)


def xsens_euler_deg(q: Any) -> tuple[float, float, float]:
    """Roll, pitch, yaw as the device computes them from q (``xseuler.c
    XsEuler_fromQuaternion``, reference §3.3)."""
    w, x, y, z = q
    roll = math.atan2(2 * (y * z + w * x), 2 * (w * w + z * z) - 1)
    pitch = -math.asin(max(-1.0, min(1.0, 2 * (x * z - w * y))))
    yaw = math.atan2(2 * (x * y + w * z), 2 * (w * w + x * x) - 1)
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


@pytest.mark.parametrize("r", ROTATIONS, ids=lambda r: str(np.round(r.as_euler("ZYX", True))))
def test_euler_angles_computed_as_the_device_does_give_back_its_quaternion(r: Rotation) -> None:
    mti = link()
    mti.handle(imu_message(0, 1.0, packet(EULER, f32(*xsens_euler_deg(wxyz(r))))))
    assert mti.latest is not None and same_rotation(mti.latest.quat, wxyz(r), atol=1e-6)


@pytest.mark.parametrize("r", ROTATIONS, ids=lambda r: str(np.round(r.as_euler("ZYX", True))))
def test_rotation_matrix_only_output_gives_the_quaternion(r: Rotation) -> None:
    """The matrix is R_LS with the 9 wire values filling it column by column (§3.3)."""
    m = r.as_matrix()
    mti = link()
    mti.handle(imu_message(0, 1.0, packet(ROTATION_MATRIX, f32(*m.T.ravel()))))
    s = mti.latest
    assert s is not None and s.quat is not None
    assert s.quat[0] >= 0.0
    assert same_rotation(s.quat, wxyz(r), atol=1e-6)


@pytest.mark.parametrize("frame", [NED, NWU])
def test_every_orientation_form_is_turned_into_enu_alike(frame: int) -> None:
    """The same device orientation sent as quaternion, Euler angles or matrix in NED / NWU
    gives one ENU quaternion."""
    r = ROTATIONS[0]
    yaw, pitch, roll = r.as_euler("ZYX", degrees=True)
    forms = [quat_packet(wxyz(r), frame), packet(EULER | frame, f32(roll, pitch, yaw)),
             packet(ROTATION_MATRIX | frame, f32(*r.as_matrix().T.ravel()))]
    quats = []
    for body in forms:
        mti = link()
        mti.handle(imu_message(0, 1.0, body))
        assert mti.latest is not None
        quats.append(mti.latest.quat)
    assert same_rotation(quats[0], quats[1], 1e-6) and same_rotation(quats[0], quats[2], 1e-6)
    # and it is not the local-frame quaternion itself
    assert not same_rotation(quats[0], wxyz(r), 1e-3)


# -- status ---------------------------------------------------------------------------------------
def test_the_status_byte_is_used_when_the_status_word_is_absent() -> None:
    mti = link()
    q = quat_packet((1.0, 0.0, 0.0, 0.0))
    mti.handle(imu_message(0, 1.0, q, status=packet(STATUS_BYTE, bytes([0x03]))))
    assert mti.latest is not None and mti.latest.status == 0x03
    mti.handle(imu_message(1, 1.01, q, status=b""))
    assert mti.latest is not None and mti.latest.status is None
    both = packet(STATUS_BYTE, bytes([0x01])) + packet(STATUS_WORD, struct.pack(">I", 0x80003))
    mti.handle(imu_message(2, 1.02, q, status=both))
    assert mti.latest is not None and mti.latest.status == 0x80003


# -- whole device -----------------------------------------------------------------------------
class OfflineXbus(XsensXbus):
    """``xsens.xbus`` with its three links but no serial ports: messages are fed by hand."""

    def _connect(self) -> None:
        self.links = self._make_links()

    def _disconnect(self) -> None:
        self.links = []


def device() -> OfflineXbus:
    cfg = XsensXbusConfig(ports=("a", "b", "c"))
    return OfflineXbus(cfg, clock=SimClock(), name="imu")


def test_frame_with_gnss_messages_interleaved_stays_ok_and_monotonic() -> None:
    with device() as dev:
        last_t = -1.0
        for k in range(30):
            t = 5.0 + 0.01 * k
            for i, mti in enumerate(dev.links):
                mti.handle(imu_message(k, t, quat_packet((1.0, 0.0, 0.0, 0.0))))
                if (k + i) % 3 == 0:
                    mti.handle(gnss_only(k, t))
            f = dev.read()
            assert f.stamp.status is Status.OK
            assert not np.isnan(f.quat).any() and not np.isnan(f.acc).any()
            assert not np.isnan(f.gyro).any()
            assert f.stamp.t_device_s is not None and f.stamp.t_device_s > last_t
            last_t = f.stamp.t_device_s


@pytest.mark.parametrize("missing", ["acc", "gyro", "both"])
def test_a_device_without_acc_or_gyro_output_is_partial_never_ok(missing: str) -> None:
    with device() as dev:
        for i, mti in enumerate(dev.links):
            skip = i == 1  # the forearm MTi was configured without them
            mti.handle(imu_message(0, 1.0, quat_packet((1.0, 0.0, 0.0, 0.0)),
                                   acc=not (skip and missing in ("acc", "both")),
                                   gyro=not (skip and missing in ("gyro", "both"))))
        f = dev.read()
        assert f.stamp.status is Status.PARTIAL and not f.stamp.ok
        assert np.isnan(f.acc[1]).all() == (missing in ("acc", "both"))
        assert np.isnan(f.gyro[1]).all() == (missing in ("gyro", "both"))
        assert not np.isnan(f.quat).any()  # the orientation is still there
        assert not np.isnan(f.acc[[0, 2]]).any() and not np.isnan(f.gyro[[0, 2]]).any()


def test_a_frame_with_euler_and_matrix_devices_is_ok() -> None:
    r = ROTATIONS[1]
    yaw, pitch, roll = r.as_euler("ZYX", degrees=True)
    bodies = [quat_packet(wxyz(r)), packet(EULER, f32(roll, pitch, yaw)),
              packet(ROTATION_MATRIX, f32(*r.as_matrix().T.ravel()))]
    with device() as dev:
        for mti, body in zip(dev.links, bodies, strict=True):
            mti.handle(imu_message(0, 1.0, body))
        f = dev.read()
        assert f.stamp.status is Status.OK
        for q in f.quat:
            assert same_rotation(q, wxyz(r), atol=1e-6)


# -- end to end: emulated MTi on stored settings --------------------------------------------------
@contextlib.contextmanager
def stored_settings(config: tuple[tuple[int, int], ...]) -> Iterator[XsensXbus]:
    """Three emulated MTi measuring with ``config`` stored (no handshake), read by the driver
    over its serial ports."""
    with tempfile.TemporaryDirectory(prefix="tpc-xsens-mix-") as tmp:
        emus = [MtiEmulator(os.path.join(tmp, f"mti{i}"), device_id=0x03880300 + i,
                            wakeup_window_s=0.05) for i in range(3)]
        for e in emus:
            e.output_config = config
        try:
            for e in emus:
                e.start()
            cfg = XsensXbusConfig(ports=tuple(e.port for e in emus), configure=False)
            with XsensXbus(cfg, clock=MonotonicClock(), name="imu") as dev:
                yield dev
        finally:
            for e in emus:
                e.close()


def wait_for(cond: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


BASE = ((PACKET_COUNTER, 0xFFFF), (SAMPLE_TIME_FINE, 0xFFFF))
IMU = ((ACC, 100), (GYRO, 100), (STATUS_WORD, 0xFFFF))


def test_stored_gnss_output_never_blanks_a_frame() -> None:
    """GNSS PVT at 10 Hz and barometer at 25 Hz in messages of their own: every frame read
    while they stream is OK, without NaN, its device time never going back."""
    with stored_settings(BASE + ((QUATERNION, 100),) + IMU + ((GNSS_PVT, 10), (BARO, 25))) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        last = -1.0
        deadline = time.monotonic() + 0.8
        while time.monotonic() < deadline:
            f = dev.read()
            assert f.stamp.status is Status.OK
            assert not (np.isnan(f.quat).any() or np.isnan(f.acc).any()
                        or np.isnan(f.gyro).any())
            assert f.stamp.t_device_s is not None and f.stamp.t_device_s >= last
            last = f.stamp.t_device_s
            time.sleep(0.002)
        assert all(link.other_messages >= 5 for link in dev.links)
        assert all(link.out_of_order == 0 for link in dev.links)


@pytest.mark.parametrize("orientation", [EULER, ROTATION_MATRIX])
def test_stored_euler_or_matrix_output_gives_the_device_orientation(orientation: int) -> None:
    with stored_settings(BASE + ((orientation, 100),) + IMU) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        for link in dev.links:
            s = link.latest
            assert s is not None and s.t_device_s is not None
            want_q, _, _ = spin_source()(s.t_device_s)
            assert same_rotation(s.quat, want_q, atol=1e-6)


def test_stored_settings_without_acc_and_gyro_give_partial_frames() -> None:
    with stored_settings(BASE + ((QUATERNION, 100), (STATUS_BYTE, 0xFFFF))) as dev:
        wait_for(lambda: dev.read().stamp.status is not Status.WAITING_FOR_FIRST_READ)
        time.sleep(0.05)
        f = dev.read()
        assert f.stamp.status is Status.PARTIAL
        assert np.isnan(f.acc).all() and np.isnan(f.gyro).all()
        assert not np.isnan(f.quat).any()
        assert all(link.latest is not None and link.latest.status == 0x03 for link in dev.links)
        with pytest.raises(StaleDataError):
            dev.read_latest(1.0)
