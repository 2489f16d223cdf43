"""The topic contract, defined once: topic names, message types, frame, motor names, channels, units.

Every module, node and test takes these names from here (shared/measurement-format.md is the
user-facing form of the same contract). Units are SI throughout.

Topics (relative to a prefix: the twin publishes them at '', a played measurement under
``MEASURED_PREFIX``)::

    /clock                          rosgraph_msgs/msg/Clock             sim time
    /joint_states                   sensor_msgs/msg/JointState          motor_a/b/c: position [rad],
                                                                        velocity [rad/s], effort = driving torque [N m]
    /delta/ee_position              geometry_msgs/msg/PointStamped      P in frame `base` [m]
    /delta/ee_velocity              geometry_msgs/msg/Vector3Stamped    [m/s]
    /delta/ee_acceleration          geometry_msgs/msg/Vector3Stamped    [m/s^2]
    /delta/joint_reference          trajectory_msgs/msg/JointTrajectory the command (latched)
    /delta/joint_reference_stream   sensor_msgs/msg/JointState          the command, sample by sample
    /delta/deviation                std_msgs/msg/Float64MultiArray      the monitor's residuals
    /diagnostics                    diagnostic_msgs/msg/DiagnosticArray the monitor's verdicts
    /delta/robot_markers            visualization_msgs/msg/MarkerArray  the robot in 3D (frame `base`)
    /delta/diagnosis                std_msgs/msg/String                 the last motion's diagnosis.json

Channels: the paper's six (``PAPER_CHANNELS``: r_P, v_P, a_P, TA, TB, TC) and, for measurements,
the motor angles before them (``CHANNELS``: q_a, q_b, q_c, then the paper's six). r_P, v_P, a_P
are vectors (x, y, z in `base`); the others scalars.
"""
from __future__ import annotations

#: the world frame every vector is expressed in (the base of the robot, z up)
FRAME = "base"
#: joint names of the three motors, in the order A, B, C
MOTOR_NAMES = ("motor_a", "motor_b", "motor_c")
#: the motors' short labels (channel suffixes q_a.., CSV columns tau_a..)
JOINTS = ("a", "b", "c")

# -- topics -----------------------------------------------------------------------------------
CLOCK = "/clock"
JOINT_STATES = "/joint_states"
EE_POSITION = "/delta/ee_position"
EE_VELOCITY = "/delta/ee_velocity"
EE_ACCELERATION = "/delta/ee_acceleration"
JOINT_REFERENCE = "/delta/joint_reference"
JOINT_REFERENCE_STREAM = "/delta/joint_reference_stream"
DEVIATION = "/delta/deviation"
DIAGNOSTICS = "/diagnostics"
ROBOT_MARKERS = "/delta/robot_markers"
DIAGNOSIS = "/delta/diagnosis"
#: where a played measurement appears (the live twin loop)
MEASURED_PREFIX = "/measured"

#: topic -> ROS 2 message type
TOPIC_TYPES = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    EE_POSITION: "geometry_msgs/msg/PointStamped",
    EE_VELOCITY: "geometry_msgs/msg/Vector3Stamped",
    EE_ACCELERATION: "geometry_msgs/msg/Vector3Stamped",
    JOINT_REFERENCE: "trajectory_msgs/msg/JointTrajectory",
    JOINT_REFERENCE_STREAM: "sensor_msgs/msg/JointState",
    DEVIATION: "std_msgs/msg/Float64MultiArray",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    ROBOT_MARKERS: "visualization_msgs/msg/MarkerArray",
    DIAGNOSIS: "std_msgs/msg/String",
}
#: the topics a run (simulated or measured) is recorded on, in bag order
RUN_TOPICS = (JOINT_STATES, EE_POSITION, EE_VELOCITY, EE_ACCELERATION, JOINT_REFERENCE, CLOCK)
#: the status name of the diagnosis on /diagnostics
DIAGNOSIS_STATUS = "delta_twin/diagnosis"
PLANT_STATUS = "delta_twin/plant"          # the plant node's status on /diagnostics


def relative(topic: str) -> str:
    """A topic name without its leading '/': resolved in the node's namespace (``-r __ns:=/cell1``
    puts it under /cell1; without a namespace it is the absolute name again)."""
    return topic.lstrip("/")


#: the command is latched (transient local); everything else is a reliable stream
LATCHED_TOPICS = (JOINT_REFERENCE,)

# -- channels ---------------------------------------------------------------------------------
#: the paper's channels X (summary.json, the study's e_X, the monitor's rows)
PAPER_CHANNELS = ("r_P", "v_P", "a_P", "TA", "TB", "TC")
#: the motors' measured angles, one per motor in MOTOR_NAMES order (judged where the command is recorded)
#: the channels compare, diagnose and the monitor judge, in report order
ANGLE_CHANNELS = ("q_a", "q_b", "q_c")
CHANNELS = ANGLE_CHANNELS + PAPER_CHANNELS
VECTOR_CHANNELS = ("r_P", "v_P", "a_P")
AXES = ("x", "y", "z")
UNITS = {"q_a": "rad", "q_b": "rad", "q_c": "rad", "dq_a": "rad/s", "dq_b": "rad/s", "dq_c": "rad/s",
         "r_P": "m", "v_P": "m/s", "a_P": "m/s^2", "TA": "N m", "TB": "N m", "TC": "N m"}
#: channel -> the topic that carries it
CHANNEL_TOPICS = {"q_a": JOINT_STATES, "q_b": JOINT_STATES, "q_c": JOINT_STATES,
                  "r_P": EE_POSITION, "v_P": EE_VELOCITY, "a_P": EE_ACCELERATION,
                  "TA": JOINT_STATES, "TB": JOINT_STATES, "TC": JOINT_STATES}
#: CSV form of a measurement (shared/measurement-format.md)
CSV_COLUMNS = ("t", "q_a", "q_b", "q_c", "dq_a", "dq_b", "dq_c", "tau_a", "tau_b", "tau_c", "x", "y", "z")
