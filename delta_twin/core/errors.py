"""delta_twin's own exception types.

The core raises these with the offending file, key, topic or sample in the message; the CLI
turns them into ``ERROR: ...`` and exit code 1, the nodes log them and keep running.
"""


class DeltaTwinError(Exception):
    """Root of every error delta_twin raises on purpose."""


class ConfigError(DeltaTwinError):
    """A configuration file or value is wrong (unknown key, missing value, out of range)."""


class KinematicsError(DeltaTwinError):
    """A pose or motor command the robot cannot reach."""


class SimulationError(DeltaTwinError):
    """The plant could not integrate (divergence, constraint failure); says where and why."""


class BagError(DeltaTwinError):
    """A bag directory that is not a readable rosbag2 bag, or a bag that cannot be written."""


class OutputError(DeltaTwinError):
    """An output location that cannot be written (a file where a folder is asked, no permission)."""


class MeasurementError(DeltaTwinError):
    """A measurement file that breaks the contract (shared/measurement-format.md)."""
