"""The orientation quaternion of an MTData2 message, whichever form the device sends.

An MTi reports orientation as one of (reference ``xsens_xbus.md`` §3.3):

* ``XDI_Quaternion`` (0x2010): q_LS, w first, rotating sensor-frame vectors into the local
  frame L;
* ``XDI_EulerAngles`` (0x2030): roll, pitch, yaw in degrees, aerospace Z-Y'-X'' sequence, so
  ``R_LS = Rz(yaw) Ry(pitch) Rx(roll)`` (the inverse of Xsens' ``XsEuler_fromQuaternion``);
* ``XDI_RotationMatrix`` (0x2020): R_LS, the 9 wire values filling the matrix column by column.

L is ENU, NED or NWU as the packet's coordinate-system bits say; :func:`orientation_enu`
returns q_ENU,S (w, x, y, z; unit norm, for a matrix with w >= 0) or ``None`` when the message
carries no orientation. The conversions are written here (a few multiplications) because they
run once per sample in the reader thread, where a scipy ``Rotation`` costs tens of
microseconds; tests check them against scipy.
"""

from __future__ import annotations

import math

from tpc_hw.drivers.xsens.mtdata2 import MtData2

_SQRT_HALF = 0.7071067811865476
FRAME_TO_ENU: dict[int, tuple[float, float, float, float]] = {
    0x0: (1.0, 0.0, 0.0, 0.0),
    0x4: (0.0, _SQRT_HALF, _SQRT_HALF, 0.0),  # NED -> ENU
    0x8: (_SQRT_HALF, 0.0, 0.0, _SQRT_HALF),  # NWU -> ENU: +90 deg about up
}
"""q_ENU,frame: left-multiplied onto an orientation reported in NED or NWU."""

Quat = tuple[float, float, float, float]


def qmul(a: tuple[float, ...], b: tuple[float, ...]) -> Quat:
    """Hamilton product a * b of two w-first quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_from_euler_deg(roll: float, pitch: float, yaw: float) -> Quat:
    """q_LS of Xsens Euler angles (degrees, Z-Y'-X'': yaw, then pitch, then roll)."""
    hr, hp, hy = math.radians(roll) * 0.5, math.radians(pitch) * 0.5, math.radians(yaw) * 0.5
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    return (cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr)


def quat_from_matrix_colmajor(m: tuple[float, ...]) -> Quat:
    """q_LS (w >= 0, unit norm) of a rotation matrix sent column-major (``m[3*j + i] = R[i][j]``).

    Shepperd's method: the largest of w, x, y, z is taken from the diagonal, the others from
    the off-diagonal sums, so precision holds near 180 degrees too."""
    r00, r10, r20, r01, r11, r21, r02, r12, r22 = m
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1e-300, 1.0 + r00 - r11 - r22))
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1e-300, 1.0 + r11 - r00 - r22))
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(max(1e-300, 1.0 + r22 - r00 - r11))
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def orientation_enu(d: MtData2) -> Quat | tuple[float, ...] | None:
    """q_ENU,S of a decoded message (quaternion, else Euler angles, else rotation matrix), or
    ``None`` if it carries no orientation (a GNSS-only or barometer-only message, say)."""
    if d.quaternion is not None:
        q: tuple[float, ...] = d.quaternion
    elif d.euler_deg is not None:
        q = quat_from_euler_deg(*d.euler_deg)
    elif d.rotation_matrix is not None:
        q = quat_from_matrix_colmajor(d.rotation_matrix)
    else:
        return None
    frame = d.orientation_frame
    if frame:
        q = qmul(FRAME_TO_ENU.get(frame, FRAME_TO_ENU[0]), q)
    return q
