"""Hold the arm on an unexpected force/torque: a pure decision on one :class:`WrenchFrame`.

:class:`FtGuard` says, for a reading of the upper-arm FT sensor (offset removed,
:mod:`tpc_hw.kinds.force_torque`) and whether contact is expected now (the teacher correcting,
the hand closing on the object), whether the arm must hold and why:

* a reading that is not OK or has a non-finite component holds (``missing``): no information
  is no evidence of safety;
* the external wrench is the reading minus ``expected`` (e.g. the gravity load of the arm below
  the sensor, :meth:`tpc_hw.robot.ft_load.FtLoadModel.gravity_wrench`, when the offset was
  calibrated in another posture; zeros by default);
* outside expected contact: ``|F| > force_n`` or ``|T| > torque_nm`` holds (``unexpected``);
* during expected contact the limits are ``contact_force_n`` / ``contact_torque_nm`` (higher:
  the teacher pushes on purpose), beyond which the arm holds anyway (``excessive``).

No state, no I/O: the safety supervisor calls :meth:`FtGuard.check` every cycle and acts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.kinds.force_torque import WrenchFrame
from tpc_hw.samples import Status


@dataclass(frozen=True)
class FtGuardConfig:
    force_n: float = ranged(8.0, 0.1, 500.0, "largest |F| outside expected contact (N)")
    torque_nm: float = ranged(1.0, 0.01, 100.0, "largest |T| outside expected contact (N.m)")
    contact_force_n: float = ranged(40.0, 0.1, 1000.0, "largest |F| during expected contact")
    contact_torque_nm: float = ranged(5.0, 0.01, 200.0, "largest |T| during expected contact")

    def __post_init__(self) -> None:
        if self.contact_force_n < self.force_n or self.contact_torque_nm < self.torque_nm:
            raise ValueError("the contact limits must not be below the no-contact limits")


@dataclass(frozen=True)
class FtVerdict:
    """``hold``: stop the arm; ``cause``: ``""``, ``"missing"``, ``"unexpected"`` or
    ``"excessive"``; ``reason``: a sentence for the log; ``force_n``/``torque_nm``: the norms."""

    hold: bool
    cause: str
    reason: str
    force_n: float
    torque_nm: float


class FtGuard:
    """Pure check of FT readings against :class:`FtGuardConfig` (module docstring)."""

    def __init__(self, config: FtGuardConfig | None = None) -> None:
        self.config = config or FtGuardConfig()

    def check(self, frame: WrenchFrame, expected_contact: bool,
              expected: np.ndarray | None = None) -> FtVerdict:
        c = self.config
        w = np.concatenate([np.asarray(frame.force, dtype=float).reshape(3),
                            np.asarray(frame.torque, dtype=float).reshape(3)])
        if expected is not None:
            w = w - np.asarray(expected, dtype=float).reshape(6)
        if frame.stamp.status is not Status.OK or not np.all(np.isfinite(w)):
            return FtVerdict(True, "missing", f"FT sensor {frame.frame or '?'}: no valid reading "
                             f"(status {frame.stamp.status.name})", float("nan"), float("nan"))
        f, t = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:]))
        f_max, t_max = ((c.contact_force_n, c.contact_torque_nm) if expected_contact
                        else (c.force_n, c.torque_nm))
        cause = "excessive" if expected_contact else "unexpected"
        where = "during expected contact" if expected_contact else "outside expected contact"
        if f > f_max:
            return FtVerdict(True, cause, f"FT sensor {frame.frame}: force {f:.1f} N > "
                             f"{f_max:g} N {where}", f, t)
        if t > t_max:
            return FtVerdict(True, cause, f"FT sensor {frame.frame}: torque {t:.2f} N.m > "
                             f"{t_max:g} N.m {where}", f, t)
        return FtVerdict(False, "", "", f, t)
