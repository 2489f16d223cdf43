"""The thin ROS 2 nodes over the core; the only layer that imports rclpy.

Executables (``ros2 run delta_twin <name>``; every one takes ``--ros-args --params-file``,
see ``config/nodes.yaml``):

- ``trajectory`` (:mod:`.trajectory_node`): the quintic command, latched on /delta/joint_reference;
- ``plant`` (:mod:`.plant_node`): runs the core plant over a received command and publishes
  /clock, /joint_states and /delta/ee_* tick by tick in sim time;
- ``monitor`` (:mod:`.monitor_node`): residuals measurement - twin on /delta/deviation and
  /diagnostics;
- ``recorder`` / ``player`` (:mod:`.recorder_node`, :mod:`.player_node`): rosbag2 (MCAP) bags.

:mod:`.common` holds what they share (QoS, parameters, worker, ``run_node``), :mod:`.msgconv`
the message conversions, :mod:`.env` the DDS environment (loopback by default; no rclpy).
This ``__init__`` imports nothing, so that ``delta_twin.ros.env`` can be used without rclpy.
"""
