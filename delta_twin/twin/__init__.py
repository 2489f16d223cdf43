"""The twin loop: residuals between a measurement and the model, ``compare``, ``diagnose``,
and the monitor's streaming logic. Knows no ROS (no rclpy)."""
