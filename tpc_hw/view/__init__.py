"""The live lab view: a web page (loopback) showing a session as it runs.

``tpc-hw view`` shows a rig's devices; ``--view`` on ``execute``, ``teach`` and ``up`` shows
their session with its control loop: the iCub in 3D from the icub-models URDF and meshes, the
measured and commanded hand pose, the GMR mean path and its 2-sigma envelope, tau, delta and
each correction as an arrow where it happened, the skin taxel map with the classified touch,
the five touchpads, the three IMU segment frames during teleoperation, loop health and the
Pause / Resume / E-stop buttons (the loop's own ``pause``/``resume``/``estop``).

Modules: :mod:`~tpc_hw.view.probe` (what is observed, how, without changing the session),
:mod:`~tpc_hw.view.robot` (URDF meshes placed by pinocchio), :mod:`~tpc_hw.view.maps`
(taxel and touchpad rasters), :mod:`~tpc_hw.view.app` (the page), :mod:`~tpc_hw.view.attach`
(the ``--view`` flag of the session commands).

Why viser (measured on this project's machine, 2 shared cores, December 2026):

============================  ===============  ==========================================
candidate                     wheel download   serves this need
============================  ===============  ==========================================
viser 1.1.1                   3.6 MB           yes: the web client ships in the wheel and is
                              (+ ~40 MB deps)  served by the Python process on loopback,
                                               offline; 3-D meshes, frames, lines, arrows,
                                               point clouds; GUI panels, images and buttons
                                               whose clicks call Python. No web code here.
rerun-sdk 0.46.1              185.7 MB         viewer is read-only: no button can call back
                                               into the loop, so pause / e-stop would need
                                               a hand-written page beside it.
foxglove-sdk 0.30.3           19.1 MB          a websocket server for the Foxglove app, which
                                               is neither on PyPI nor Debian: not offline
                                               from a fresh clone.
============================  ===============  ==========================================

viser figures (``./run bench view``, two runs on a machine at load average 10 to 15):
``import viser`` 0.6 to 0.9 s, the page answering HTTP 0.5 to 0.6 s after, the iCub's 39 visual
meshes (16 on the arms, 81 k triangles after :func:`~tpc_hw.view.robot.simplify`) parsed and
sent in 6.4 to 8.6 s (pinocchio's URDF geometry + trimesh STL loading, in a background thread:
the panels work at once; ``--view`` waits for it before the loop starts), arm updates 73 to
124/s through :class:`~tpc_hw.view.robot.RobotScene` where viser's own ``ViserUrdf.update_cfg``
managed 6/s for the 32-joint iCub (measured with yourdfpy installed, which the project does not
need). The view redraws at 20 Hz.

The loop's own streams come through its ``on_event`` hook (:mod:`tpc_hw.control.loop`), so
a MultiArmLoop shows every arm; a recording is shown with a timeline to scrub
(:mod:`~tpc_hw.view.timeline`, ``tpc-hw view --recording FILE.mcap``).
"""

from __future__ import annotations

__all__ = ["LabView", "LiveState"]


def __getattr__(name: str) -> object:  # viser is imported only when a view is made
    if name == "LabView":
        from tpc_hw.view.app import LabView

        return LabView
    if name == "LiveState":
        from tpc_hw.view.probe import LiveState

        return LiveState
    raise AttributeError(name)
