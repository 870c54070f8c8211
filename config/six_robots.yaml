# formation_keeper formation of six robots: three leaders on an arc, three followers in a chain.
#
# One ROS 2 parameters file describes the whole formation (README, "Formations of many
# robots"): the neighbor_sim section is the truth (the leaders, their path, the range noise and
# each follower's start and body in follower_* arrays); each follower runs its own supervisor,
# whose section is keyed by the follower's namespace, so that
#   ros2 run formation_keeper supervisor --ros-args --params-file config/six_robots.yaml \
#       -r __ns:=/f1
# gives /f1/supervisor exactly its section. Headless:
#   formation-keeper simulate config/six_robots.yaml --duration 90 --out DIR
# Units are SI (REP 103); arrays are flat; write floats with a decimal point (ROS 2 needs it).
#
# The shape, in the formation frame (only differences matter; the world is this frame shifted
# by (20, 10)): the leaders l1 (0, 0), l2 (0, 4) and l3 (-3.4641, 2), an equilateral triangle of
# 4 m sides; the followers' targets f1 (3.4641, 2), f2 (3.4641, -2), f3 (6.9282, 0): an arrow
# of six robots pointing along +x, every neighbour 4 m or 6.9282 m (4 sqrt 3) away.
#   f1 ranges to the three leaders;
#   f2 to two leaders (l1, l2) and f1;
#   f3 to f1, f2 and a leader (l1).
# Placed in that order (a Henneberg-style chain): f2 and f3 range to robots that are still
# converging, whose motion is not the formation's constant velocity until they are on station.
#
# With the default supervisors below (the station gain schedule and the acceleration member)
# every follower is under 30 cm within 35 s on this arc and holds 5-10 cm RMS; the fine mode
# alone (`track_estimator_margin: 0` in each supervisor section) cannot follow the arc (steady
# RMS 0.4-0.8 m). On a straight path (path_segments: []) the defaults bring every follower
# under 5 cm within 60 s on 6 of 8 seeds (f3 within 77 s). Figures: docs/benchmarks.md Sec. 9.

/**/neighbor_sim:
  ros__parameters:
    # The leaders: they follow the path; nobody controls them.
    neighbor_names: [l1, l2, l3]
    neighbor_positions: [20.0, 10.0, 20.0, 14.0, 16.5359, 12.0]
    # The path starts along +x (the direction of formation_velocity) and turns left at
    # 0.015 rad/s at 0.3 m/s: an arc of radius 20 m, for ever (a last segment of duration 0
    # sets the motion that goes on). The shape keeps its orientation (formation_rotates false).
    formation_velocity: [0.3, 0.0]
    path_segments: [0.0, 0.3, 0.015]
    path_repeat: false
    formation_rotates: false
    range_rate: 50.0                      # Hz per link, for every follower
    noise_std: 0.05                       # m, UWB line of sight, every link
    seed: 1
    # The followers, in the order of the follower_* arrays: each the namespace of its
    # supervisor section below.
    follower_names: [f1, f2, f3]
    follower_positions: [14.0, 18.0,      # f1, 11 m from its target
                         15.0, 3.0,       # f2, 10 m
                         18.0, 5.0]       # f3, 10 m
    follower_headings: [2.0, -2.5, 0.7]   # rad, unknown to their supervisors
    follower_models: [holonomic, holonomic, holonomic]
    follower_noise_std: [0.05, 0.05, 0.05]

# Each follower: what it knows (its neighbours' shape and the distances to keep), the default
# design constants, the full circle of heading uncertainty.
/f1/supervisor:
  ros__parameters:
    neighbor_names: [l1, l2, l3]
    desired_distances: [4.0, 4.0, 6.9282]
    nominal_neighbor_positions: [0.0, 0.0, 0.0, 4.0, -3.4641, 2.0]
    heading_uncertainty: 3.14159
    geometry_tolerance: 0.05

/f2/supervisor:
  ros__parameters:
    neighbor_names: [l1, l2, f1]
    desired_distances: [4.0, 6.9282, 4.0]
    nominal_neighbor_positions: [0.0, 0.0, 0.0, 4.0, 3.4641, 2.0]
    heading_uncertainty: 3.14159
    geometry_tolerance: 0.05

/f3/supervisor:
  ros__parameters:
    neighbor_names: [f1, f2, l1]
    desired_distances: [4.0, 4.0, 6.9282]
    nominal_neighbor_positions: [3.4641, 2.0, 3.4641, -2.0, 0.0, 0.0]
    heading_uncertainty: 3.14159
    geometry_tolerance: 0.05
