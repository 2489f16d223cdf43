"""delta_twin: a digital twin of a Delta parallel robot.

Layers, each a sub-package, imports running downward only (README, "Architecture"): ``core``
(contract, robot, settings, kinematics, trajectory), ``effects`` (one module per physical effect),
``plant`` (the Pinocchio model and the plant loop), ``io`` (config, bags, measurements), ``twin``
(residuals, compare, diagnose, monitor), ``testing``, ``study``, and on top ``cli`` and ``ros``
(the thin ROS 2 nodes, the only layer that imports rclpy).
"""
__version__ = "0.1.0"
