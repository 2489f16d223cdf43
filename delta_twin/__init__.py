"""delta_twin: a digital twin of a Delta parallel robot.

The core (robot model, trajectory, effects, plant, deviations, bag I/O) knows nothing of ROS;
``delta_twin.ros.common`` holds the thin ROS 2 nodes over it.
"""
__version__ = "0.1.0"
