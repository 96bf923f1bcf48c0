"""iCub arm kinematics (pinocchio + icub-models), joint limits with sources, and the IK controller.

``kinematics.ArmModel`` (fk, Jacobian, frame orientations), ``limits.icub_arm_limits``,
``ik.IkController`` (damped least squares with joint-limit avoidance), ``models.RobotModel``
(the robot model a rig names per arm) and ``models.arm_model_for`` (an arm device's
kinematics with the device's own limits).
"""
