"""Files in and out: configuration (YAML -> typed), rosbag2 bags, runs as topics, measurement
import (bag, CSV), atomic writes, figures, progress bars. Knows no ROS (no rclpy)."""
