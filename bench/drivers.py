"""``./run bench drivers``: every wire codec and driver, beside its underlying library's rate.

Runs :mod:`drivers_skin_xsens` (ROBOSKIN CAN decode vs python-can virtual-bus receive, Xbus
MTData2 parse vs pyserial pty read) and :mod:`drivers_touchpad_yarp` (evdev and serial pad
decode vs pty/pyserial read, YARP velocity commands to the emulator vs raw socket sends).
Pass ``--quick`` for smaller workloads.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import drivers_skin_xsens  # noqa: E402
import drivers_touchpad_yarp  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rc = drivers_skin_xsens.main(argv)
    print()
    return rc or drivers_touchpad_yarp.main(argv)


if __name__ == "__main__":
    sys.exit(main())
