"""One error hierarchy for every device, codec and configuration problem.

Modelled on python-can's ``CanError`` tree: callers catch :class:`DeviceError` for anything a
device can do wrong, or a subclass when they care which. Configuration problems are not device
errors: :class:`ConfigError` names the file, the key and what was expected.
"""

from __future__ import annotations


class TpcHwError(Exception):
    """Root of every exception raised on purpose by tpc-hw."""


class DeviceError(TpcHwError):
    """Anything a device (real, simulated or remote) can do wrong."""


class NotConnectedError(DeviceError):
    """The device is not open (never opened, or closed)."""


class LifecycleError(DeviceError):
    """The operation is not allowed in the device's current lifecycle state.

    The usual case: a motion command while the device is not ACTIVE.
    """


class DeviceTimeoutError(DeviceError, TimeoutError):
    """The device did not answer within the allowed time."""


class StaleDataError(DeviceError):
    """The newest sample is older than the caller accepts, or there is none yet."""


class ProtocolError(DeviceError):
    """Bytes or frames on the wire do not follow the protocol (bad checksum, bad length, ...)."""


class LimitViolationError(DeviceError, ValueError):
    """A command would exceed a position, velocity, acceleration or jerk limit, or is not a
    finite vector of the arm's joint count (a ValueError too: the value is wrong)."""


class DeviceIOError(DeviceError):
    """The transport to the device failed (device vanished, read failed, injected fault)."""


class DeviceFaultError(DeviceError):
    """The device reported a fault of its own (e.g. an Xbus Error message)."""


class ConfigError(TpcHwError, ValueError):
    """A rig or backend configuration is invalid.

    The message always names where (file and key) and what was expected.
    """

    def __init__(self, message: str, *, source: str = "", key: str = "") -> None:
        self.source = source
        self.key = key
        prefix = ""
        if source:
            prefix += f"{source}: "
        if key:
            prefix += f"key '{key}': "
        super().__init__(prefix + message)
