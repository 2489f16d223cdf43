"""The bottom layer: what the robot is and what it is told to do, with no ROS and no files.

``contract`` (topic names, message types, frame, motor and channel names, units), ``robot``
(the robot's numbers), ``kinematics`` (closed-form inverse/forward kinematics), ``trajectory``
(quintic motor profiles, sampled commands), ``results`` (a plant run as arrays), ``errors``.
"""
