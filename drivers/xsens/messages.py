"""XSens Xbus message identifiers, error codes, data identifiers and status bits.

Values from the public Xsens SDK headers ``xsxbusmessageid.h``, ``xsresultvalue.h``,
``xsdataidentifier.h``, ``xsstatusflag.h``, ``xsbaudcode.h`` as listed in
``shared/reference/xsens_xbus.md`` §2, §3, §5 (error meanings paraphrase the SDK's enum
comments). A reply carries the request's MID + 1.
"""

from __future__ import annotations

import enum

PREAMBLE = 0xFA
BID_MASTER = 0xFF
BID_BROADCAST = 0x00
BID_MT = 0x01
LENGTH_EXTENDER = 0xFF
MAX_SHORT_LENGTH = 254
MAX_EXTENDED_LENGTH = 2048
"""Longest payload accepted from an MTi (FMT1000 datasheet; XDA allows 8185)."""


class MID(enum.IntEnum):
    ReqDID = 0x00
    DeviceID = 0x01
    InitBus = 0x02
    InitBusResults = 0x03
    SetPeriod = 0x04
    SetPeriodAck = 0x05
    ReqDataLength = 0x0A
    DataLength = 0x0B
    ReqConfiguration = 0x0C
    Configuration = 0x0D
    RestoreFactoryDef = 0x0E
    RestoreFactoryDefAck = 0x0F
    GoToMeasurement = 0x10
    GoToMeasurementAck = 0x11
    ReqFWRev = 0x12
    FirmwareRev = 0x13
    SetBaudrate = 0x18
    SetBaudrateAck = 0x19
    ReqProductCode = 0x1C
    ProductCode = 0x1D
    ReqHardwareVersion = 0x1E
    HardwareVersion = 0x1F
    GoToConfig = 0x30
    GoToConfigAck = 0x31
    MTData = 0x32
    ReqData = 0x34
    ReqDataAck = 0x35
    MTData2 = 0x36
    WakeUp = 0x3E
    WakeUpAck = 0x3F
    Reset = 0x40
    ResetAck = 0x41
    Error = 0x42
    Warning = 0x43
    SetOptionFlags = 0x48
    SetOptionFlagsAck = 0x49
    SetFilterProfile = 0x64
    SetFilterProfileAck = 0x65
    ResetOrientation = 0xA4
    ResetOrientationAck = 0xA5
    SetOutputConfiguration = 0xC0
    SetOutputConfigurationAck = 0xC1
    SetOutputMode = 0xD0
    SetOutputModeAck = 0xD1
    SetOutputSettings = 0xD2
    SetOutputSettingsAck = 0xD3
    SetOutputSkipFactor = 0xD4
    SetOutputSkipFactorAck = 0xD5
    SetErrorMode = 0xDA
    SetErrorModeAck = 0xDB
    SetAlignmentRotation = 0xEC
    SetAlignmentRotationAck = 0xED


def ack_of(mid: int) -> int:
    """The MID of the reply to ``mid``."""
    return (mid + 1) & 0xFF


ERROR_CODES: dict[int, tuple[str, str]] = {
    0: ("XRV_OK", "no error"),
    1: ("XRV_NOBUS", "no bus communication possible"),
    2: ("XRV_BUSNOTREADY", "InitBus and/or SetBID are not issued"),
    3: ("XRV_INVALIDPERIOD", "period sent is invalid"),
    4: ("XRV_INVALIDMSG", "message is invalid or not implemented"),
    16: ("XRV_INITBUSFAIL1", "a slave did not respond to WaitForSetBID"),
    17: ("XRV_INITBUSFAIL2", "an incorrect answer received after WaitForSetBID"),
    18: ("XRV_INITBUSFAIL3", "after four bus scans still undetected Motion Trackers"),
    20: ("XRV_SETBIDFAIL1", "no reply to SetBID message during SetBID procedure"),
    21: ("XRV_SETBIDFAIL2", "other than SetBIDAck received"),
    24: ("XRV_MEASUREMENTFAIL1", "timer overflow - period too short to collect all data"),
    25: ("XRV_MEASUREMENTFAIL2", "Motion Tracker responds with other than SlaveData"),
    26: ("XRV_MEASUREMENTFAIL3", "MT data incl. sample counter exceeds 255 bytes"),
    27: ("XRV_MEASUREMENTFAIL4", "timer overflows during measurement"),
    28: ("XRV_MEASUREMENTFAIL5", "timer overflows during measurement"),
    29: ("XRV_MEASUREMENTFAIL6", "no correct response from Motion Tracker during measurement"),
    30: ("XRV_TIMEROVERFLOW", "timer overflows during measurement"),
    32: ("XRV_BAUDRATEINVALID", "baud rate requested is not supported"),
    33: ("XRV_INVALIDPARAM", "invalid parameter given"),
    35: ("XRV_MEASUREMENTFAIL7", "TX PC buffer is full"),
    36: ("XRV_MEASUREMENTFAIL8", "TX PC buffer overflow, cannot fit full message"),
    37: ("XRV_WIRELESSFAIL", "wireless subsystem failed"),
    40: ("XRV_DEVICEERROR", "the device generated an error, try updating the firmware"),
    41: ("XRV_DATAOVERFLOW", "more data than the bus can carry (baud rate may be too low)"),
    42: ("XRV_BUFFEROVERFLOW", "sample buffer full during a communication outage"),
    43: ("XRV_EXTTRIGGERERROR", "the external trigger is not behaving as configured"),
    44: ("XRV_SAMPLESTREAMERROR", "error in the ordering of sample data"),
    45: ("XRV_POWER_DIP", "a dip in the power supply was detected and recovered from"),
    46: ("XRV_POWER_OVERCURRENT", "an over current condition was detected while operating"),
    47: ("XRV_OVERHEATING", "a device is overheating"),
    48: ("XRV_BATTERYLOW", "the battery level reached the lower limit"),
    49: ("XRV_INVALIDFILTERPROFILE", "filter profile not available on the device"),
    50: ("XRV_INVALIDSTOREDSETTINGS", "settings stored in non-volatile memory are invalid"),
    51: ("XRV_ACCESSDENIED", "request for control of the device was denied"),
    52: ("XRV_FILEERROR", "failure reading, writing, opening or closing a file"),
    53: ("XRV_OUTPUTCONFIGERROR", "bad output configuration, cannot go to measurement"),
    54: ("XRV_FILE_SYSTEM_CORRUPT", "the device file system is corrupt"),
}

DEVICE_ERROR_TYPES: dict[int, str] = {1: "XERR_ImcuTimeout", 8: "XERR_DspSettingsInvalid"}
"""Detail of error 0x28 (XRV_DEVICEERROR), 4 extra bytes (``FA FF 42 05 28 XXXXXXXX CS``)."""

ERRORMODE_IGNORE = 0
ERRORMODE_INCCOUNT = 1
ERRORMODE_INCCOUNT_SEND = 2
ERRORMODE_SEND_CONFIG = 3


def describe_error(data: bytes) -> tuple[int, str]:
    """(code, "NAME: meaning") of an Error (0x42) payload."""
    if not data:
        return -1, "empty Error message"
    code = data[0]
    name, meaning = ERROR_CODES.get(code, (f"code {code}", "unknown error code"))
    text = f"{name}: {meaning}"
    if code == 40 and len(data) >= 5:
        detail = int.from_bytes(data[1:5], "big")
        text += f" ({DEVICE_ERROR_TYPES.get(detail, f'device error type {detail}')})"
    return code, text


# -- MTData2 data identifiers (xsdataidentifier.h) ----------------------------------------------
XDI_TYPE_MASK = 0xFFF0
XDI_SUBFORMAT_MASK = 0x0003
XDI_COORDSYS_MASK = 0x000C
SUBFORMAT_FLOAT = 0x0
SUBFORMAT_FP1220 = 0x1
SUBFORMAT_FP1632 = 0x2
SUBFORMAT_DOUBLE = 0x3
COORDSYS_ENU = 0x0
COORDSYS_NED = 0x4
COORDSYS_NWU = 0x8

XDI_NONE = 0x0000
XDI_TEMPERATURE = 0x0810
XDI_UTC_TIME = 0x1010
XDI_PACKET_COUNTER = 0x1020
XDI_SAMPLE_TIME_FINE = 0x1060
XDI_SAMPLE_TIME_COARSE = 0x1070
XDI_QUATERNION = 0x2010
XDI_ROTATION_MATRIX = 0x2020
XDI_EULER_ANGLES = 0x2030
XDI_ACCELERATION = 0x4020
XDI_FREE_ACCELERATION = 0x4030
XDI_RATE_OF_TURN = 0x8020
XDI_DELTA_Q = 0x8030
XDI_MAGNETIC_FIELD = 0xC020
XDI_STATUS_BYTE = 0xE010
XDI_STATUS_WORD = 0xE020
FREQ_MAX = 0xFFFF
SAMPLE_TIME_FINE_HZ = 10_000

# -- status word (xsstatusflag.h) -----------------------------------------------------------------
XSF_SELF_TEST_OK = 0x01
XSF_ORIENTATION_VALID = 0x02
XSF_GPS_VALID = 0x04
XSF_NO_ROTATION_MASK = 0x18
XSF_CLIPPING_DETECTED = 0x80000

# -- legacy output mode / settings (MTData 0x32) ----------------------------------------------
OUTPUTMODE_TEMP = 0x0001
OUTPUTMODE_CALIB = 0x0002
OUTPUTMODE_ORIENT = 0x0004
OUTPUTMODE_AUX = 0x0008
OUTPUTMODE_POSITION = 0x0010
OUTPUTMODE_VELOCITY = 0x0020
OUTPUTMODE_STATUS = 0x0800
OUTPUTMODE_RAWGPS = 0x1000
OUTPUTMODE_RAW = 0x4000
OUTPUTSETTINGS_TIMESTAMP_COUNTER = 0x00000001
OUTPUTSETTINGS_TIMESTAMP_UTC = 0x00000002
OUTPUTSETTINGS_ORIENT_QUATERNION = 0x00000000
OUTPUTSETTINGS_ORIENT_EULER = 0x00000004
OUTPUTSETTINGS_ORIENT_MATRIX = 0x00000008
OUTPUTSETTINGS_CALIB_ACC_OFF = 0x00000010
OUTPUTSETTINGS_CALIB_GYR_OFF = 0x00000020
OUTPUTSETTINGS_CALIB_MAG_OFF = 0x00000040
OUTPUTSETTINGS_FORMAT_MASK = 0x00000300
OUTPUTSETTINGS_FORMAT_FLOAT = 0x00000000
OUTPUTSETTINGS_FORMAT_FP1220 = 0x00000100
OUTPUTSETTINGS_FORMAT_FP1632 = 0x00000200
OUTPUTSETTINGS_FORMAT_DOUBLE = 0x00000300
OUTPUTSETTINGS_AIN1_OFF = 0x00000400
OUTPUTSETTINGS_AIN2_OFF = 0x00000800
OUTPUTSETTINGS_COORD_NED = 0x80000000

BAUD_CODES: dict[int, int] = {
    4800: 0x0B, 9600: 0x09, 14400: 0x08, 19200: 0x07, 28800: 0x06, 38400: 0x05, 57600: 0x04,
    76800: 0x03, 115200: 0x02, 230400: 0x01, 460800: 0x00, 921600: 0x0A, 2000000: 0x0C,
    3500000: 0x0E, 4000000: 0x0D,
}
