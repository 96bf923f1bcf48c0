"""Device lifecycle; the capability protocols live in their kind modules (DESIGN.md §2).

Lifecycle (ros2_control's states, python-can's ergonomics)::

    CLOSED --open()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE ; any --close()--> CLOSED (idempotent)
    any open state --fault--> ERROR --recover()--> INACTIVE

INACTIVE devices are connected and readable but never move; only ACTIVE devices accept
commands. :class:`Device` implements the state machine once; a backend overrides the ``_on_*``
hooks and ``_read``. The protocols (``TouchpadArray``, ``TactileSkin``, ``ImuArray``,
``ArmJoints``, ``ForceTorque``, ...) are defined by their kinds (:mod:`tpc_hw.kinds`) and
importable from here as before. ``read()`` never blocks; ``read_latest(max_age_s)`` raises
:class:`~tpc_hw.errors.StaleDataError` for samples that are missing, not OK or too old.
"""

from __future__ import annotations

import contextlib
import enum
import threading
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, Generic, Protocol, TypeVar, runtime_checkable

from tpc_hw._lazy import lazy_attributes
from tpc_hw.clock import Clock, MonotonicClock
from tpc_hw.errors import (
    ConfigError,
    DeviceError,
    DeviceIOError,
    LifecycleError,
    NotConnectedError,
    StaleDataError,
)
from tpc_hw.samples import Status

S = TypeVar("S")


class State(enum.Enum):
    CLOSED = "closed"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"


class Device(Generic[S]):
    """Base of every backend: lifecycle, state checks, stale detection, context manager.

    Subclasses set ``protocol`` (a kind of :mod:`tpc_hw.kinds`: ``"touchpads"``, ``"skin"``,
    ``"imu"``, ``"arm"``, ``"ft"``, ...) and
    ``config_class`` (a frozen dataclass), and implement ``_read`` plus the hooks they need.
    """

    protocol: ClassVar[str] = ""
    config_class: ClassVar[type | None] = None

    def __init__(
        self, config: Any = None, *, clock: Clock | None = None, name: str = "", seed: int = 0
    ) -> None:
        if config is None and self.config_class is not None:
            config = self.config_class()
        self.config = config
        self.seed = seed
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.name = name or type(self).__name__
        self._state = State.CLOSED
        self._error: BaseException | None = None
        self._lock = threading.RLock()

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    @property
    def last_error(self) -> BaseException | None:
        """The fault that put the device into ERROR, if any."""
        return self._error

    def open(self) -> Device[S]:
        with self._lock:
            if self._state is not State.CLOSED:
                return self
            self._on_open()
            self._state = State.INACTIVE
            return self

    def activate(self) -> None:
        with self._lock:
            self._require_open("activate")
            if self._state is State.ERROR:
                raise LifecycleError(f"{self.name}: in ERROR ({self._error}); call recover() first")
            if self._state is State.ACTIVE:
                return
            self._on_activate()
            self._state = State.ACTIVE

    def deactivate(self) -> None:
        with self._lock:
            if self._state is State.ACTIVE:
                try:
                    self._on_deactivate()
                finally:
                    self._state = State.INACTIVE

    def close(self) -> None:
        with self._lock:
            if self._state is State.CLOSED:
                return
            try:
                if self._state is State.ACTIVE:
                    self._on_deactivate()
            finally:
                try:
                    self._on_close()
                finally:
                    self._state = State.CLOSED

    def recover(self) -> None:
        with self._lock:
            if self._state is not State.ERROR:
                return
            self._on_recover()
            self._error = None
            self._state = State.INACTIVE

    def fail(self, error: BaseException) -> None:
        """Put the device into ERROR (called by backends on a transport or device fault)."""
        with self._lock:
            if self._state is State.CLOSED:
                return
            was_active = self._state is State.ACTIVE
            self._error = error
            self._state = State.ERROR
            if was_active:
                with contextlib.suppress(DeviceError):
                    self._on_deactivate()

    def __enter__(self) -> Device[S]:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading -----------------------------------------------------------------------------
    def read(self) -> S:
        """The newest sample; never blocks. Raises if closed or in ERROR."""
        with self._lock:
            self._require_open("read")
            if self._state is State.ERROR:
                raise DeviceIOError(f"{self.name}: in ERROR: {self._error}")
            try:
                return self._read()
            except DeviceError as exc:
                self.fail(exc)
                raise

    def read_latest(self, max_age_s: float) -> S:
        """The newest sample if it is OK and at most ``max_age_s`` old, else StaleDataError."""
        sample = self.read()
        stamp = sample.stamp  # type: ignore[attr-defined]
        if stamp.status is not Status.OK:
            raise StaleDataError(f"{self.name}: newest sample has status {stamp.status.name}")
        age_s = (self.clock.now_ns() - stamp.t_host_ns) * 1e-9
        if age_s > max_age_s:
            raise StaleDataError(
                f"{self.name}: newest sample is {age_s:.3f} s old (max {max_age_s} s)"
            )
        return sample

    # -- helpers for subclasses --------------------------------------------------------------
    def _require_open(self, what: str) -> None:
        if self._state is State.CLOSED:
            raise NotConnectedError(f"{self.name}: {what}() on a closed device; call open() first")

    def _require_active(self, what: str) -> None:
        self._require_open(what)
        if self._state is State.ERROR:
            raise LifecycleError(f"{self.name}: {what}() refused: device in ERROR ({self._error})")
        if self._state is not State.ACTIVE:
            raise LifecycleError(
                f"{self.name}: {what}() refused: device is {self._state.value}, not active"
            )

    # -- hooks -------------------------------------------------------------------------------
    def _on_open(self) -> None:
        pass

    def _on_activate(self) -> None:
        pass

    def _on_deactivate(self) -> None:
        pass

    def _on_close(self) -> None:
        pass

    def _on_recover(self) -> None:
        pass

    def _read(self) -> S:
        raise NotImplementedError(f"{type(self).__name__} must implement _read")


class AnyProtocolDevice(Device[Any]):
    """A backend family that serves whichever protocol its config names (``remote``, ``replay``).

    The family's base class (``protocol`` empty) keeps a table of its protocol subclasses;
    ``Base(config)`` builds the subclass for ``config.protocol``, and the rig parser asks
    :meth:`protocol_for` which protocol a rig entry implements.
    """

    _by_protocol: ClassVar[dict[str, type]] = {}

    def __new__(cls, config: Any = None, *args: Any, **kwargs: Any) -> AnyProtocolDevice:
        if not cls.protocol:
            protocol = getattr(config, "protocol", None)
            if protocol not in cls._by_protocol and not cls._kind_subclass(protocol):
                from tpc_hw.kinds import all_kinds

                raise ConfigError(
                    f"{cls.__name__} needs a config naming one of the protocols "
                    f"{sorted(set(cls._by_protocol) | set(all_kinds()))}, got {protocol!r}"
                )
            cls = cls._by_protocol[protocol]
        return super().__new__(cls)

    @classmethod
    def _kind_subclass(cls, protocol: Any) -> type | None:
        """Build (once) the family's generic subclass for a registered kind with no subclass
        of its own: the kind's properties read :meth:`_kind_property`, its extra methods call
        :meth:`_kind_method` with keyword arguments (so a new kind needs no code here)."""
        from tpc_hw.kinds import all_kinds

        kind = all_kinds().get(protocol) if isinstance(protocol, str) else None
        if kind is None:
            return None
        ns: dict[str, Any] = {"protocol": kind.name, "__module__": cls.__module__,
                              "__doc__": f"{cls.__name__} of a {kind.name} device ({kind.doc})"}
        for prop in kind.properties:
            ns[prop] = property(lambda self, _p=prop: self._kind_property(_p))
        for method in kind.methods:
            ns[method] = _forwarder(kind.name, method, kind.method_args(method))
        family = cls.__name__.removesuffix("Device")  # RemoteDevice -> RemoteSkin, RemoteFt
        return type(family + kind.name.title().replace("_", ""), (cls,), ns)

    def _kind_property(self, name: str) -> Any:
        raise NotImplementedError

    def _kind_method(self, name: str, args: dict[str, Any]) -> Any:
        raise NotImplementedError

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if not cls.protocol and "_by_protocol" not in cls.__dict__:
            cls._by_protocol = {}  # a new family base
        if cls.protocol:
            cls._by_protocol[cls.protocol] = cls

    @classmethod
    def protocol_for(cls, config: Any) -> str:
        """The protocol a rig entry of this backend implements (read from its config)."""
        return str(config.protocol)


def _forwarder(kind: str, method: str, arg_names: tuple[str, ...]) -> Any:
    def call(self: AnyProtocolDevice, *args: Any, **kwargs: Any) -> Any:
        if len(args) > len(arg_names):
            raise TypeError(f"{method}() takes at most {len(arg_names)} arguments")
        kwargs.update(zip(arg_names, args, strict=False))
        unknown = set(kwargs) - set(arg_names)
        if unknown:
            raise TypeError(f"{method}() got unexpected arguments {sorted(unknown)}")
        return self._kind_method(method, kwargs)

    call.__name__ = method
    call.__doc__ = f"The {kind} kind's {method}{arg_names} (see tpc_hw.kinds)."
    return call


# -- capability protocols ---------------------------------------------------------------------
@runtime_checkable
class Lifecycle(Protocol):
    @property
    def state(self) -> State: ...

    def open(self) -> Any: ...

    def activate(self) -> None: ...

    def deactivate(self) -> None: ...

    def close(self) -> None: ...

    def recover(self) -> None: ...


S_co = TypeVar("S_co", covariant=True)


@runtime_checkable
class Sensor(Lifecycle, Protocol[S_co]):
    """A device whose ``read()`` returns its kind's sample type (never blocks) and whose
    ``read_latest(max_age_s)`` raises StaleDataError for a missing, not OK or old sample."""

    def read(self) -> S_co: ...

    def read_latest(self, max_age_s: float) -> S_co: ...


class _Protocols(Mapping[str, type]):
    """Kind name -> its protocol class, read from :data:`tpc_hw.kinds.KINDS`."""

    def __getitem__(self, name: str) -> type:
        from tpc_hw.kinds import all_kinds  # the kind modules import this one

        kind = all_kinds().get(name)
        if kind is None:
            raise KeyError(name)
        return kind.protocol

    def __iter__(self) -> Iterator[str]:
        from tpc_hw.kinds import all_kinds

        return iter(all_kinds())

    def __len__(self) -> int:
        from tpc_hw.kinds import all_kinds

        return len(all_kinds())


PROTOCOLS: Mapping[str, type] = _Protocols()
"""Every kind's protocol by kind name (``PROTOCOLS["skin"]`` is :class:`TactileSkin`)."""

__getattr__ = lazy_attributes(__name__, {
    "TouchpadArray": "tpc_hw.kinds.touchpads", "TactileSkin": "tpc_hw.kinds.skin",
    "ImuArray": "tpc_hw.kinds.imu", "ArmJoints": "tpc_hw.kinds.arm"})
"""Protocols defined by their kind module (:mod:`tpc_hw.kinds`), importable from here."""
