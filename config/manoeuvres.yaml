# formation_keeper manoeuvring scenario: the default triangle on a zigzag path.
#
# The same formation and agent 0 as config/default.yaml; the formation's motion differs: instead
# of the paper's constant velocity (eq. 1) it follows a path of segments
# [duration_s, speed_mps, turn_rate_radps, ...] (README, "Manoeuvring formations"). The
# supervisor is the default one: its station gain schedule answers the manoeuvres with tracking
# gains and holds the station with the fine ones, and its acceleration member holds arcs
# (docs/algorithm.md Secs. 10.1-10.2).
# Run it with `formation-keeper simulate config/manoeuvres.yaml --duration 120 --out DIR`, or
# `formation-keeper launch config/manoeuvres.yaml`. Units are SI (REP 103). ROS 2 needs the
# floating-point arrays written with a decimal point (9.0, not 9).

# The truth (only the simulator knows it).
/**/neighbor_sim:
  ros__parameters:
    neighbor_names: [n1, n2, n3]
    # An equilateral triangle of 4 m sides, rotated by 0.5 rad and shifted to (10, 5).
    neighbor_positions: [10.0, 5.0, 13.5103, 6.9177, 10.0944, 8.9989]
    # With path_segments only the direction of formation_velocity counts: the path starts
    # heading along it (atan2(0.2, 0.3) = 0.588 rad).
    formation_velocity: [0.3, 0.2]
    # 45-degree heading steps: 9 s straight at 0.4 m/s, a 45-degree left turn over 1 s
    # (0.7854 rad/s) still at 0.4 m/s, 9 s straight, the same turn back to the right.
    path_segments: [9.0, 0.4, 0.0,
                    1.0, 0.4, 0.7854,
                    9.0, 0.4, 0.0,
                    1.0, 0.4, -0.7854]
    # Start again after the last segment: a zigzag with a 20 s period. The net turn of a
    # period is 0, so the heading is periodic and each period shifts the formation by the same
    # displacement (about 7.4 m).
    path_repeat: true
    # The shape keeps its orientation (the paper's model); true would turn it with the heading
    # about the neighbours' centroid, as a convoy does.
    formation_rotates: false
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
    max_speed: 2.0                        # m/s
    # The defaults, written out: the station gain schedule's tracking gains (fast, whenever the
    # formation manoeuvres, walked down to the fine gains when calm; 0 = the fine mode alone)
    # and the acceleration member (a model with the formation velocity's rate, in charge while
    # a steady acceleration, an arc, stands out of its noise; 0 = off). The member detects on a
    # slower, quieter design (slow arcs) and commands on it until the arc's turn would leave
    # more than accel_turn_offset; then on accel_estimator_margin. After each manoeuvre the
    # sprint gains (faster still) are in charge for sprint_time, S holding its estimate.
    track_estimator_margin: 2.5           # 1/s
    sprint_estimator_margin: 5.0          # 1/s
    sprint_time: 1.5                      # s
    accel_estimator_margin: 0.7           # 1/s
    accel_detect_margin: 0.35             # 1/s
    accel_turn_offset: 0.02               # m
