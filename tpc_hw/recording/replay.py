"""ReplayDevice (backend ``replay``): a recording played back through the device interfaces.

::

    [devices.skin]
    backend = "replay"
    protocol = "skin"
    path = "runs/2026-12-13.mcap"
    device = "skin"          # the recorded device name (topic tpc/<rig>/<device>/state)
    rig = ""                 # the recorded rig name ("" : the only rig in the file)
    speed = 1.0              # playback speed factor
    loop = false

Playback runs on the injected clock: the recording's first sample becomes visible at
``open()``, each later one when ``speed * (now - t_open)`` reaches its offset (taken from the
MCAP ``log_time``, the recorder's single clock). ``read()`` returns the newest sample due, with
``t_host_ns`` set to the moment it became due on this clock; after the end, the last sample
stays (and goes stale by age) unless ``loop``. The replay is generic over the kinds of
:mod:`tpc_hw.kinds`: the kind gives the sample type, the empty sample, the merge rule (touchpad
``du``/``dv`` are summed over every frame played since the previous read, as from the live
device) and the properties (taken from the first recorded sample, e.g. the skin's
``taxel_ids``, else the property's empty value, e.g. a zero FT offset: the recorded samples
have it applied). A replayed kind's extra methods (calibrations) do nothing and return None:
the recording holds their effect. A replayed arm reads only: a command gets the one arm check
(:func:`tpc_hw.kinds.arm.checked_command`, infinite limits) and then LifecycleError.
``freeze_now()`` and ``inject_fault()`` are test knobs.
"""

from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.errors import DeviceIOError, LifecycleError
from tpc_hw.interfaces import AnyProtocolDevice
from tpc_hw.kinds import check_protocol, get_kind
from tpc_hw.kinds.arm import checked_command
from tpc_hw.recording.reader import RecordingReader
from tpc_hw.samples import JointLimits, JointState, Stamp, Status
from tpc_hw.transport import keys


@dataclass(frozen=True)
class ReplayConfig:
    protocol: str
    """A device kind of :mod:`tpc_hw.kinds` (``touchpads``, ``skin``, ``imu``, ``arm``, ...)."""
    path: str
    device: str
    rig: str = ""
    speed: float = ranged(1.0, 1e-3, 1e4, "playback speed factor")
    loop: bool = False

    def __post_init__(self) -> None:
        check_protocol(self.protocol)


class ReplayDevice(AnyProtocolDevice):
    """Base of the replay backends; ``ReplayDevice(config)`` picks the protocol's subclass."""

    config_class: ClassVar[type] = ReplayConfig
    protocol: ClassVar[str] = ""

    def __init__(self, config: ReplayConfig, *, clock: Any = None, name: str = "",
                 seed: int = 0) -> None:
        super().__init__(config, clock=clock, name=name or config.device, seed=seed)
        self._kind = get_kind(self.protocol)
        self._pending = False  # samples played since the last read are merged in _latest
        self._offsets: list[int] = []
        self._samples: list[Any] = []
        self._t_open_ns = 0
        self._next = 0  # index of the next sample not yet played
        self._frozen_at: int | None = None
        self._fault = False
        self.truncated = False
        self._latest: Any = None
        self._seq_span = 1

    def _on_open(self) -> None:
        cfg = self.config
        reader = RecordingReader(Path(cfg.path))
        want = self._kind.sample_type
        topic_rig: str | None = cfg.rig or None
        offsets, samples = [], []
        t0: int | None = None
        for m in reader.messages():
            try:
                rig, device, stream = keys.parse_stream_key(m.topic)
            except Exception:
                continue
            if stream != "state" or device != cfg.device or not isinstance(m.message, want):
                continue
            if topic_rig is None:
                topic_rig = rig
            if rig != topic_rig:
                continue
            t0 = m.log_time_ns if t0 is None else t0
            offsets.append(max(0, m.log_time_ns - t0))
            samples.append(m.message)
        if not samples:
            raise DeviceIOError(f"{self.name}: {cfg.path} has no {want.__name__} samples of "
                                f"device {cfg.device!r}")
        for i in range(1, len(offsets)):  # the recorder clock never goes back for playback
            offsets[i] = max(offsets[i], offsets[i - 1])
        self._offsets, self._samples = offsets, samples
        self._seq_span = max(1, samples[-1].stamp.seq - samples[0].stamp.seq + 1)
        self.truncated = reader.truncated
        self._restart()

    def _restart(self) -> None:
        self._t_open_ns = self.clock.now_ns()
        self._next = 0
        self._latest = None
        self._frozen_at = None

    def _on_recover(self) -> None:
        self._fault = False

    @property
    def duration_s(self) -> float:
        return self._offsets[-1] * 1e-9 if self._offsets else 0.0

    def freeze_now(self) -> None:
        """Test knob: no sample after now becomes visible (a hung device)."""
        self._frozen_at = self.clock.now_ns()

    def inject_fault(self) -> None:
        """Test knob: the next read raises DeviceIOError."""
        self._fault = True

    def _due_ns(self, i: int, lap: int) -> int:
        span = self._offsets[-1] + 1
        return self._t_open_ns + round((self._offsets[i] + lap * span) / self.config.speed)

    def _play(self, now: int) -> None:
        """Play every sample due by ``now`` (wrapping if ``loop``)."""
        if self._frozen_at is not None:
            now = min(now, self._frozen_at)
        elapsed = (now - self._t_open_ns) * self.config.speed
        n = len(self._offsets)
        span = self._offsets[-1] + 1
        lap = 0
        if self.config.loop:
            lap, elapsed = divmod(elapsed, span)
            lap = int(lap)
        last = bisect.bisect_right(self._offsets, elapsed)  # samples [0, last) are due this lap
        total_due = lap * n + last
        if not self.config.loop:
            total_due = min(total_due, n)
        start = max(self._next, total_due - n)  # at most one lap is replayed per read
        for k in range(start, total_due):
            i, lp = k % n, k // n
            s = self._samples[i]
            stamp = Stamp(s.stamp.seq + lp * self._seq_span, self._due_ns(i, lp),
                          s.stamp.t_device_s, s.stamp.status)
            self._accept(dataclasses.replace(s, stamp=stamp))
        self._next = max(self._next, total_due)

    def _accept(self, sample: Any) -> None:
        prev = self._latest if self._pending else None
        if prev is not None:
            sample = self._kind.merge_samples(prev, sample)
        self._latest = sample
        self._pending = True

    def _take(self) -> Any:
        out = self._latest
        if out is not None and self._pending:
            self._pending = False
            self._latest = self._kind.consumed(out)
        return out

    def _kind_property(self, name: str) -> Any:
        if self._samples and hasattr(self._samples[0], name):
            value = getattr(self._samples[0], name)
            return value.copy() if isinstance(value, np.ndarray) else value
        return self._kind.properties[name].empty_value(self._kind.default_sizes)

    def _kind_method(self, name: str, args: dict[str, Any]) -> None:
        """No-op: the recording holds the effect of the calibrations made when it was made."""
        self._require_open(name)

    def _read(self) -> Any:
        if self._fault:
            self._fault = False
            raise DeviceIOError(f"{self.name}: injected fault (test)")
        self._play(self.clock.now_ns())
        sample = self._take()
        if sample is None:
            return self._empty(Stamp(-1, self.clock.now_ns(), None, Status.WAITING_FOR_FIRST_READ))
        return sample

    def _empty(self, stamp: Stamp) -> Any:
        return self._kind.empty_like(stamp, {p: self._kind_property(p)
                                             for p in self._kind.properties})


class ReplayArm(ReplayDevice):
    """A recorded arm: reads only. Limits are unknown to a recording (infinite)."""

    protocol = "arm"

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self._samples[0].names) if self._samples else ()

    @property
    def limits(self) -> JointLimits:
        n = len(self._samples[0].q) if self._samples else 0
        inf = np.full(n, np.inf)
        return JointLimits(self.joint_names, -inf, inf, inf, inf, inf, ("unknown: replay",) * n)

    @property
    def watchdog_s(self) -> float:
        return float("inf")

    def send_velocity(self, dq: np.ndarray) -> None:
        self._command("velocity", dq)

    def send_position(self, q: np.ndarray) -> None:
        self._command("position", q)

    def _command(self, kind: str, values: np.ndarray) -> None:
        self._require_active(f"send_{kind}")
        checked_command(self, kind, values)
        raise LifecycleError(f"{self.name}: a replayed arm cannot be commanded")

    def stop(self) -> None:
        self._require_open("stop")

    def _empty(self, stamp: Stamp) -> JointState:
        return self._kind.empty_like(stamp, {"names": self.joint_names})
