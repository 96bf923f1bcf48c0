"""Small fakes for the control tests: a velocity-integrating arm, linear kinematics, a policy.

They stand in for ``sim_backends.arm``, ``tpc_hw.robot`` and ``tpc_hw.policy`` so that the
control layer is tested on its own; the integration tests use the real modules.
"""

from __future__ import annotations

import numpy as np

from tpc_hw.errors import DeviceIOError, LimitViolationError
from tpc_hw.interfaces import Device
from tpc_hw.samples import JointLimits, JointState, Stamp, TouchFrame

NAMES = tuple(f"j{i}" for i in range(7))


def limits(v: float = 1.0, a: float = 10.0, j: float = 200.0, q: float = 2.0) -> JointLimits:
    n = 7
    return JointLimits(
        NAMES, np.full(n, -q), np.full(n, q), np.full(n, v), np.full(n, a), np.full(n, j)
    )


class FakeArm(Device[JointState]):
    """Integrates the commanded joint velocity on its clock; records every command."""

    protocol = "arm"

    def __init__(self, clock, q0=None, lim: JointLimits | None = None, name="fake_arm") -> None:
        super().__init__(None, clock=clock, name=name)
        self.q = np.zeros(7) if q0 is None else np.array(q0, float)
        self.dq = np.zeros(7)
        self._t = clock.now_ns()
        self._limits = lim or limits()
        self.commands: list[np.ndarray] = []
        self.stops = 0
        self.fail_reads: set[int] = set()
        self.reads = 0

    @property
    def joint_names(self):
        return NAMES

    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def watchdog_s(self) -> float:
        return 0.5

    def _advance(self) -> None:
        now = self.clock.now_ns()
        self.q = self.q + self.dq * (now - self._t) * 1e-9
        self._t = now

    def _read(self) -> JointState:
        self.reads += 1
        if self.reads in self.fail_reads:
            raise DeviceIOError(f"{self.name}: injected read failure")
        self._advance()
        return JointState(
            Stamp(self.reads, self.clock.now_ns()), self.q.copy(), self.dq.copy(), NAMES
        )

    def send_velocity(self, dq) -> None:
        self._require_active("send_velocity")
        dq = np.asarray(dq, float)
        if np.any(np.abs(dq) > self._limits.dq_max * (1 + 1e-9)):
            raise LimitViolationError("velocity beyond the limit")
        self._advance()
        self.dq = dq.copy()
        self.commands.append(dq.copy())

    def send_position(self, q) -> None:
        self._require_active("send_position")
        self._advance()
        self.q = np.asarray(q, float).copy()

    def stop(self) -> None:
        self._advance()
        self.dq = np.zeros(7)
        self.stops += 1


A = np.array(
    [
        [0.10, 0.00, 0.05, 0.20, 0.00, 0.01, 0.00],
        [0.00, 0.15, 0.00, 0.00, 0.10, 0.00, 0.01],
        [0.05, 0.00, 0.12, 0.00, 0.00, 0.02, 0.02],
    ]
)
P0 = np.array([-0.25, 0.20, 0.05])


class LinearModel:
    """Position ``P0 + A q``, constant orientation (identity), Jacobian ``[A; 0]``."""

    def __init__(self, R: np.ndarray | None = None) -> None:
        self.R = np.eye(3) if R is None else np.asarray(R, float)

    def fk(self, q):
        return np.concatenate([P0 + A @ np.asarray(q, float), [1.0, 0.0, 0.0, 0.0]])

    def jacobian(self, q):
        return np.vstack([A, np.zeros((3, 7))])

    def wrist_rotation(self, q):
        return self.R

    def forearm_rotation(self, q):
        return self.R


class PositionIk:
    """``dq = gain * pinv(A) (target_p - p)``: enough IK for the linear model."""

    def __init__(self, model: LinearModel, gain: float = 5.0) -> None:
        self.model = model
        self.gain = gain
        self.pinv = np.linalg.pinv(A)

    def velocity(self, q, target_pose, dt):
        err = np.asarray(target_pose[:3]) - self.model.fk(q)[:3]
        return self.gain * self.pinv @ err


class LinePolicy:
    """Mean pose moving linearly from ``start`` to ``end`` (positions) over ``duration_s``."""

    def __init__(self, start, end, duration_s: float = 2.0, sigma: float = 1e-4) -> None:
        self.start = np.asarray(start, float)
        self.end = np.asarray(end, float)
        self.duration_s = duration_s
        self.sigma = np.eye(7) * sigma

    def predict(self, tau: float):
        s = min(max(tau / self.duration_s, 0.0), 1.0)
        p = self.start + s * (self.end - self.start)
        return np.concatenate([p, [1.0, 0.0, 0.0, 0.0]]), self.sigma

    def predict_batch(self, taus):
        out = [self.predict(t) for t in taus]
        return np.array([m for m, _ in out]), np.array([s for _, s in out])


def zero_delta_lambda(mu, sigma, z, lambda_max):
    return np.zeros(7)


class FakeTouchpads(Device[TouchFrame]):
    """Touchpads whose next frames are queued by the test; stale while ``frozen``."""

    protocol = "touchpads"

    def __init__(self, clock, name="fake_touchpads") -> None:
        super().__init__(None, clock=clock, name=name)
        self.queue: list[tuple[np.ndarray, np.ndarray]] = []
        self.frozen = False
        self._seq = 0
        self._last_t = clock.now_ns()

    def slide(self, du, dv) -> None:
        self.queue.append((np.asarray(du, float), np.asarray(dv, float)))

    def _read(self) -> TouchFrame:
        if not self.frozen:
            self._last_t = self.clock.now_ns()
        self._seq += 1
        if self.queue and not self.frozen:
            du, dv = self.queue.pop(0)
        else:
            du, dv = np.zeros(5), np.zeros(5)
        contact = (np.abs(du) + np.abs(dv)) > 0
        return TouchFrame(Stamp(self._seq, self._last_t), du, dv, contact)
