# Example parameters for the delta_twin nodes, every parameter with its default:
#   ros2 run delta_twin plant --ros-args --params-file config/nodes.yaml
# (or <prefix>/lib/delta_twin/plant ...). Each section is keyed by the node name; a second
# plant renamed with `-r __node:=plant_measured` reads the plant_measured section.
# Units: SI throughout (s, Hz, m, m/s, m/s^2, N m); angles in the config YAMLs are in degrees.
# Types are strict: write doubles with a decimal point (1000.0, not 1000).
# config_files: YAML overlays on the built-in robot (config/robot.yaml), applied in order;
# [] = the built-in robot as it is (e.g. ["config/scenarios/S1.yaml"] for a scenario).

trajectory:
  ros__parameters:
    config_files: []            # overlays; their `trajectory` section sets the quintic motion
    sample_rate_hz: 1000.0      # [Hz] command samples per second (0.2 s -> 201 points)
    stream: false               # also stream the reference as JointState on /delta/joint_reference_stream
    publish_rate_hz: 0.0        # [Hz] stream ticks per wall-clock second; 0 = as fast as acknowledged
    wait_for_subscribers: 0     # stream only once this many subscribers matched ...
    settle_s: 0.5               # [s] ... and this much later (start-up race)
    wait_timeout_s: 30.0        # [s] then stream anyway
    topic_prefix: ""            # prefix for /delta/joint_reference(_stream)

plant:
  ros__parameters:
    config_files: []            # scenario/overlay YAMLs on top of the built-in robot
    publish_rate_hz: 0.0        # [Hz] ticks per wall-clock second; 0 = as fast as acknowledged
    topic_prefix: ""            # e.g. "/measured" for a plant that plays the measurement
    publish_clock: true         # publish the sim time on <prefix>/clock
    wait_for_subscribers: 0     # publish a run only once this many /joint_states subscribers matched ...
    settle_s: 0.5               # [s] ... and this much later
    wait_timeout_s: 30.0        # [s] then publish anyway
    frame_id: "base"            # frame of /delta/ee_* (the measurement contract's `base`)
    reference_topic: "delta/joint_reference"    # where the command comes from; the live twin
                                                # loop: "/measured/delta/joint_reference" (the played measurement)
    diagnostics_rate_hz: 1.0    # [Hz] plant status (commands run, dropped, failed) on /diagnostics
    real_time_factor: 0.0       # sim time per wall-clock time of the ticks (1.0 = real time; the live
                                # twin beside a robot); 0 = as fast as possible (publish_rate_hz then applies)
    pace_clock_topic: ""        # pace the ticks by this Clock instead (the robot's or the player's, e.g.
                                # "/measured/clock"): stamp t goes out once it has reached t; "" = off
    pace_clock_quiet_s: 0.2     # [s] with pace_clock_topic: ticks go out without it once it was still this long
    overlay_files: []           # overlays after config_files, settable at run time (ros2 param set):
                                # learning live, from the next motion on
    auto_apply: false           # take the diagnosis on /diagnostics when its verdict is "explained"
    markers_rate_hz: 50.0       # [Hz of sim time] the robot in 3D on <prefix>/delta/robot_markers; 0 = none
    deformation_scale: 100.0    # rod bending and clearance offsets drawn this many times their size
    angles_topic: ""            # follow the measured motor angles on this JointState topic as they arrive
                                # (no recorded command), e.g. "/measured/joint_states"; "" = off
    follow_quiet_s: 0.2         # [s] a followed motion ends after this long without a sample
    follow_batch_s: 0.005      # [s] followed samples solved together at most this often (CHOSEN: twin.follow.FOLLOW_BATCH_S)
    compute_in_process: true    # compute each linearised or integrated run in a process of its own (no
                                # contention with the publishing thread for Python's lock); false: a thread

plant_measured:                 # the same plant as a stand-in measurement (remapped node name)
  ros__parameters:
    config_files: []
    publish_rate_hz: 0.0
    topic_prefix: "/measured"
    publish_clock: false        # one /clock is enough
    wait_for_subscribers: 0
    settle_s: 0.5
    wait_timeout_s: 30.0
    frame_id: "base"
    reference_topic: "delta/joint_reference"
    diagnostics_rate_hz: 1.0
    real_time_factor: 0.0
    pace_clock_topic: ""
    pace_clock_quiet_s: 0.2
    overlay_files: []
    auto_apply: false
    markers_rate_hz: 50.0
    deformation_scale: 100.0
    angles_topic: ""
    follow_quiet_s: 0.2
    follow_batch_s: 0.005      # [s] followed samples solved together at most this often (CHOSEN: twin.follow.FOLLOW_BATCH_S)
    compute_in_process: true

monitor:
  ros__parameters:
    twin_prefix: ""             # the twin's topics: /joint_states, /delta/ee_*, /delta/joint_reference
    measured_prefix: "/measured"   # the measurement's: /measured/joint_states, /measured/delta/ee_*, the command
    stamp_tolerance_s: 1.0e-6   # [s] stamps this close are the same sample
    match_window_s: 0.5         # [s] sim time after which a row missing channels goes out with NaN
                                # (live twin loop: at least the bag's duration; see monitor_node.py)
    quiet_flush_s: 1.0          # [s] wall clock without input after which rows missing channels go out with NaN (CHOSEN:
                                # the input has stopped; longer on a machine whose publishers may stall)
    # levels from RMS / noise floor (1 = noise only): OK below warn (and below 1 + 4 / sqrt(n) for
    # n samples), WARN from warn, ERROR from error; one number for every channel or nine, order
    # q_a, q_b, q_c, r_P, v_P, a_P, TA, TB, TC (dimensionless ratios; see monitor_node.py)
    warn_thresholds: [1.25, 1.25, 1.25, 1.25, 1.25, 1.25, 1.25, 1.25, 1.25]
    error_thresholds: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]
    diagnostics_rate_hz: 1.0    # [Hz] /diagnostics per wall-clock second
    hardware_id: "delta_twin"
    # pairs kept per channel for its RMS, noise floor and windows (10 min at 1 kHz)
    window_history: 600000
    markers_rate_hz: 50.0       # [Hz of sim time] the measured robot on <measured_prefix>/delta/robot_markers
    deviation_scale: 100.0      # the deviation arrow at P drawn this many times its size
    diagnose: true              # diagnose each motion when it ends (/diagnostics delta_twin/diagnosis,
                                # /delta/diagnosis), in a process of its own
    config_files: []            # the twin's model the diagnosis starts from (as the plant's config_files)
    diagnose_with_plant_overlays: true   # plus the overlays the plant reports it runs (learning live)
    diagnosis_candidates: []    # effects tried ([] = the whole library)
    diagnosis_max_effects: 3

recorder:
  ros__parameters:
    bag_path: "delta_twin_bag"  # bag directory written on shutdown
    overwrite: false            # replace an existing bag there
    topics: ["/joint_states", "/delta/ee_position", "/delta/ee_velocity", "/delta/ee_acceleration",
             "/delta/joint_reference", "/delta/deviation", "/diagnostics", "/delta/robot_markers",
             "/measured/delta/robot_markers", "/delta/diagnosis"]
    stamp_source: "header"      # log time = header.stamp ("header") or reception ("receive")
    discovery_period_s: 0.1     # [s] how often to look for new publishers

player:
  ros__parameters:
    bag_path: ""                # bag directory to play (required)
    rate: 1.0                   # speed relative to the recording; 0 = as fast as acknowledged
    topic_prefix: ""            # e.g. "/measured" to play a recorded robot as the measurement
    topics: []                  # [] = every topic in the bag
    publish_clock: true         # /clock from the log times
    clock_topic: "/clock"       # not prefixed; "/measured/clock" (or publish_clock: false) in the
                                # live twin loop, where the plant publishes /clock
    wait_for_subscribers: 0     # play only once this many subscribers on wait_topic matched ...
    wait_topic: "/joint_states" # (before the prefix)
    settle_s: 0.5               # [s] ... and this much later
    wait_timeout_s: 30.0        # [s] then play anyway
    exit_when_done: false       # end the executable after the bag

foxglove:                       # the relay for Foxglove (no ROS install: foxglove-sdk's WebSocket server)
  ros__parameters:
    host: "127.0.0.1"           # loopback only (other hosts are refused)
    port: 8765                  # ws://127.0.0.1:8765 in Foxglove's "Open connection"
    topics: ["/joint_states", "/delta/ee_position", "/delta/ee_velocity", "/delta/ee_acceleration",
             "/delta/joint_reference", "/delta/deviation", "/diagnostics", "/delta/robot_markers",
             "/delta/diagnosis", "/measured/joint_states", "/measured/delta/ee_position",
             "/measured/delta/robot_markers"]
    discovery_period_s: 0.2     # [s] how often to look for new publishers
