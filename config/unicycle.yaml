# formation_keeper on a differential-drive robot: the standard triangle, agent 0 a unicycle.
#
# The supervisor commands linear.x and angular.z only (base_type: unicycle), steers the UWB tag
# 0.2 m ahead of the axle, takes its heading and the velocity that drives its estimator from
# odom (nav_msgs/Odometry, e.g. a diff_drive_controller's), and leads its commands by the base's
# 0.3 s lag. The simulated base lags by 0.3 s, accelerates at 1 m/s^2 at most and its odometry
# is noisy. README: "Driving a differential-drive robot".
#
# One ROS 2 parameters file for every tool: `formation-keeper simulate/launch/sweep` read both
# sections, and the nodes take it with `--ros-args --params-file config/default.yaml`. The
# `/**/` prefix makes a section apply in any namespace (`-r __ns:=/agent0`).
# Units are SI (REP 103): metres, seconds, radians. Arrays are flat: [x1, y1, x2, y2, ...].

# The truth (only the simulator knows it).
/**/neighbor_sim:
  ros__parameters:
    neighbor_names: [n1, n2, n3]
    # An equilateral triangle of 4 m sides, rotated by 0.5 rad and shifted to (10, 5).
    neighbor_positions: [10.0, 5.0, 13.5103, 6.9177, 10.0944, 8.9989]
    formation_velocity: [0.3, 0.2]        # m/s, unknown to the supervisor
    agent0_position: [5.0713, 1.8395]     # 8 m from the target
    agent0_heading: 2.0                   # rad, unknown to the supervisor
    range_rate: 50.0                      # Hz per link
    noise_std: 0.05                       # m, UWB line of sight
    noise_bound: 0.0
    outlier_rate: 0.0
    outlier_min: 0.5
    outlier_max: 3.0
    dropout_rate: 0.0
    range_bias: [0.0, 0.0, 0.0]
    seed: 1
    agent0_model: unicycle                # linear.x along its heading, turning at angular.z
    tag_offset: [0.2, 0.0]                # m, the UWB tag 0.2 m ahead of the axle
    base_time_constant: 0.3               # s, first-order lag from command to motion
    max_acceleration: 1.0                 # m/s^2
    odom_yaw_drift: 0.0                   # rad/s (docs/benchmarks.md: what a drift costs)
    odom_noise_std: 0.01                  # m/s, rad/s and rad

# What agent 0 knows: the shape, the distances to keep, and nothing about where the formation is,
# where it goes, or how it (or agent 0's own command frame) is oriented.
/**/supervisor:
  ros__parameters:
    neighbor_names: [n1, n2, n3]
    desired_distances: [2.8284, 2.8284, 5.4641]
    nominal_neighbor_positions: [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]
    nominal_heading: 0.0
    heading_uncertainty: 3.14159          # rad half-width: the full circle
    geometry_tolerance: 0.05              # m
    max_speed: 1.0                        # m/s
    base_type: unicycle                   # commands: linear.x and angular.z only
    tag_offset: [0.2, 0.0]                # m, where the tag sits in base_link
    max_angular_speed: 1.5                # rad/s
    max_acceleration: 1.0                 # m/s^2
    velocity_source: odom                 # the estimator sees what the base did
    heading_source: odom                  # yaw relative to the first odom message
    base_time_constant: 0.3               # s, the command leads by the base's lag
