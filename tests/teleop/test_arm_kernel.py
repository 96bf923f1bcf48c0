"""The compiled teleoperation kernels give the very bits of the numpy code they replace.

The lab demo's findings move with the last bit, so the kernels of
:mod:`tpc_hw.teleop.arm_kernel` (the calibration's angles, the retargeting) must equal the
numpy paths (``NPoseCalibration._angles_numpy``, ``Retargeting`` with the kernel switched off)
exactly, signed zeros included, and refuse bad readings with the same errors.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.teleop import human_arm
from tpc_hw.teleop.arm_kernel import MATMUL_ORDER, mat_mul, mat_tmul
from tpc_hw.teleop.human_arm import HumanArm, NPoseCalibration, arm_kernel
from tpc_hw.teleop.retarget import Retargeting


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture
def numpy_only(monkeypatch: pytest.MonkeyPatch):  # noqa: ANN201
    """Switches the kernels off inside a ``with numpy_only():`` block."""
    import contextlib

    @contextlib.contextmanager
    def off():  # noqa: ANN202
        with monkeypatch.context() as patch:
            patch.setattr(human_arm, "_ARM_KERNEL", None)
            yield

    return off


def test_the_kernels_run_where_their_products_match_numpy() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 200, 3, 3))
    out = np.empty((3, 3))
    if MATMUL_ORDER is None:  # another BLAS: the numpy paths run instead
        assert arm_kernel() is None
        return
    assert arm_kernel() is not None
    fused = MATMUL_ORDER == "fma"
    for x, y, prod, tprod in zip(a, b, a @ b, np.swapaxes(a, 1, 2) @ b, strict=True):
        mat_mul(x, y, out, fused)
        assert _same_bits(out, prod)
        mat_tmul(x, y, out, fused)
        assert _same_bits(out, tprod)


def _calibrations(side: str, rng: np.random.Generator) -> list[NPoseCalibration]:
    out = []
    for k in range(6):
        cal = NPoseCalibration.from_npose(Rotation.random(3, random_state=k)
                                          .as_quat(scalar_first=True), side=side)
        yaw = np.zeros(3) if k == 0 else rng.normal(0.0, 0.2, 3)
        out.append(NPoseCalibration(cal.arm, cal.heading_rad, cal.sensor_to_segment, yaw))
    return out


@pytest.mark.parametrize("side", ["right", "left"])
def test_calibration_angles_are_bit_identical_to_numpy(side: str) -> None:
    rng = np.random.default_rng(2)
    arm = HumanArm(side)
    for cal in _calibrations(side, rng):
        readings = [Rotation.random(3, random_state=rng).as_quat(scalar_first=True)
                    for _ in range(150)]
        # readings of real arm poses through this calibration, slightly off unit norm
        for _ in range(50):
            a = rng.uniform(-1.5, 1.5, 7)
            seg = Rotation.from_matrix(arm.world_matrices(a, cal.heading_rad))
            r_gs = Rotation.concatenate([Rotation.from_euler("z", -cal.world_yaw[i]) * seg[i]
                                         * cal.sensor_to_segment[i].inv() for i in range(3)])
            readings.append(r_gs.as_quat(scalar_first=True) * rng.uniform(0.97, 1.03, (3, 1)))
        for q in readings:
            assert _same_bits(cal.angles(q), cal._angles_numpy(q))


def test_npose_angles_keep_numpys_signed_zeros() -> None:
    q = np.array([[1.0, 0.0, 0.0, 0.0]] * 3)
    for side in ("right", "left"):
        cal = NPoseCalibration.from_npose(q, side=side)
        fast, ref = cal.angles(q), cal._angles_numpy(q)
        assert np.all(fast == 0.0)
        assert _same_bits(fast, ref)  # -0.0 where numpy has -0.0


@pytest.mark.parametrize(
    "bad",
    [np.full((3, 4), np.nan), np.array([[1.0, 0, 0, 0]] * 2 + [[1.2, 0, 0, 0]]),
     np.array([[1.0, 0, 0, np.inf]] * 3), np.ones((2, 4)), np.ones(12)],
)
def test_bad_readings_get_the_numpy_paths_errors(bad: np.ndarray, numpy_only) -> None:
    cal = NPoseCalibration.from_npose(np.array([[1.0, 0.0, 0.0, 0.0]] * 3))
    with pytest.raises(ValueError) as fast:
        cal.angles(bad)
    with numpy_only(), pytest.raises(ValueError) as ref:
        cal.angles(bad)
    assert str(fast.value) == str(ref.value)


def _human_samples(rng: np.random.Generator) -> np.ndarray:
    h = rng.uniform(-2.5, 2.5, (600, 7))  # wide: many joints clamped
    h[::5, :3] = 0.0  # exact zeros: the shoulder rotation's signed zeros
    h[1::5] *= 0.1  # inside the limits
    return h


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("mode", ["absolute", "delta"])
@pytest.mark.parametrize("yaw", [None, 0.0, 0.3])
def test_retargeting_is_bit_identical_to_numpy(side: str, mode: str, yaw: float | None,
                                               numpy_only) -> None:
    fast = Retargeting(side=side, mode=mode, shoulder_frame_yaw_rad=yaw)
    ref = Retargeting(side=side, mode=mode, shoulder_frame_yaw_rad=yaw)
    for h in _human_samples(np.random.default_rng(3)):
        got = (fast(h), fast.last_clamped.copy(), fast.unclamped(h),
               fast.in_robot_shoulder_frame(h))
        with numpy_only():
            want = (ref(h), ref.last_clamped.copy(), ref.unclamped(h),
                    ref.in_robot_shoulder_frame(h))
        for g, w in zip(got, want, strict=True):
            assert _same_bits(g, w)
    assert fast.last_clamped.dtype == bool


def test_retargeting_follows_a_replaced_limit_set() -> None:
    rt = Retargeting()
    h = np.full(7, 0.4)
    before = rt(h)
    lim = rt.limits
    rt.limits = dataclasses.replace(lim, q_max=np.minimum(lim.q_max, 0.1))
    after = rt(h)
    assert np.all(after <= 0.1 - rt.margin_rad + 1e-15)
    assert np.any(after != before) and rt.last_clamped.any()


def test_retargeting_refuses_bad_angles_and_passes_nan_through_the_frame_change() -> None:
    rt = Retargeting()
    for bad in (np.full(7, np.nan), np.ones(6), np.r_[np.zeros(6), np.inf]):
        with pytest.raises(ValueError, match="finite human angles"):
            rt(bad)
        with pytest.raises(ValueError, match="finite human angles"):
            rt.unclamped(bad)
    h = np.zeros(7)
    h[0] = np.nan  # no check here (as before): NaN propagates into the shoulder angles
    assert np.isnan(rt.in_robot_shoulder_frame(h)[:3]).all()


@pytest.mark.parametrize("side", ["right", "left"])
def test_heading_drift_observer_is_bit_identical_to_numpy(side: str, numpy_only) -> None:
    from tpc_hw.clock import SimClock
    from tpc_hw.sim_backends.imu import SimImu, SimImuConfig
    from tpc_hw.teleop.drift import HeadingDriftObserver

    clock = SimClock()
    imu = SimImu(SimImuConfig(side=side, heading_drift_rad_s=0.02), clock=clock, seed=4)
    imu.open()
    imu.set_angles(np.zeros(7))
    clock.advance_s(0.05)
    cal = NPoseCalibration.from_npose(imu.read().quat, side=side)
    imu.set_trajectory(lambda t: np.deg2rad([40, 20, 10, 70, 30, 15, 5]) * np.sin(0.7 * t))
    fast = HeadingDriftObserver(cal, gain=0.05)
    ref = HeadingDriftObserver(cal, gain=0.05, min_sensitivity=0.3)
    for i in range(400):
        clock.advance_s(0.01)
        q = imu.read().quat
        got = fast.angles(q) if i % 2 else fast.update(q).world_yaw
        with numpy_only():
            want = ref.angles(q) if i % 2 else ref.update(q).world_yaw
        assert _same_bits(got, want)
        assert _same_bits(fast.residuals, ref.residuals)
        assert _same_bits(fast.world_yaw, ref.world_yaw)
    assert np.any(fast.world_yaw != 0.0)
    with pytest.raises(ValueError, match="finite quaternions"):
        fast.angles(np.full((3, 4), np.nan))
    assert _same_bits(fast.world_yaw, ref.world_yaw)  # a refused reading changes nothing
