"""Control: touch mapping M, jerk-limited smoothing, safety, teleoperation and the TPC loop.

Modules (each with one job):

- :mod:`.sources`    the :class:`CorrectionSource` protocol (touchpads, skin, scripted)
- :mod:`.mapping`    touchpad matrix M (001/002 Sec 2.3) and skin class increments (003)
- :mod:`.smoothing`  ruckig wrapper: jerk-limited joint motion, reset from the measured state
- :mod:`.safety`     joint/Cartesian limits, contact speed cap, correction clamp, hold, e-stop
- :mod:`.loop`       :class:`TpcLoop`, Algorithm 1 of 002 on the device interfaces
- :mod:`.teleop`     :class:`TeleopLoop`, IMU teleoperation that records demonstrations
- :mod:`.rig_session` open a rig's devices by protocol on the rig's clock

Nothing is imported eagerly here so that ``tpc_hw.config`` can import the settings module
without pulling in pinocchio or ruckig.
"""
