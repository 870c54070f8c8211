"""
The ``neighbor_sim`` node: the truth of a scenario, for running the supervisor without robots.

It moves the neighbours (eq. 1, or along the formation path of ``path_segments``, turning the
shape with it if ``formation_rotates``: the core's :class:`~formation_keeper.core.scenario.Truth`,
the same as the headless ``simulate``) and agent 0, whose body (:class:`~formation_keeper.core.
body.Body`: holonomic or unicycle, with ``base_time_constant`` lag and ``max_acceleration``) moves
with the velocity command it receives (eq. 2, in its own frame, whose heading starts at the
hidden ``agent0_heading``), and measures noisy ranges from its tag (``tag_offset``) with the
core's noise model.

Topics (relative names):

* subscribes ``cmd_vel`` (``geometry_msgs/Twist``) and ``cmd_vel_stamped`` (``TwistStamped``):
  ``linear.x``, ``linear.y`` (ignored by a unicycle) and ``angular.z``; a command older than
  :data:`COMMAND_TIMEOUT` counts as zero, as a real base's watchdog does;
* publishes ``odom`` (``nav_msgs/Odometry``, REP 105: header frame ``odom``, child frame
  ``base_link``, twist in the child frame) at ``odom_rate``: the base's pose relative to its
  start, its yaw with ``odom_yaw_drift`` and both with ``odom_noise_std`` noise;
* publishes ``range/<neighbor>`` (``sensor_msgs/Range``, sensor-data QoS) at ``range_rate`` per
  link, each link with its own random phase; lost samples (dropouts) are not published; values
  outside ``[range_min, range_max]`` are sent as -Inf/+Inf (REP 117). Range has no radio type:
  UWB ranges carry ``radiation_type = ULTRASOUND`` by convention (see
  :mod:`formation_keeper.nodes.conversions`), ``field_of_view = 0`` and
  ``variance = noise_std^2``;
* ``truth/agent0`` (the tag's position and the base's yaw) and ``truth/<neighbor>``
  (``geometry_msgs/PoseStamped`` in ``world_frame``; a neighbour's orientation is the path
  heading if the formation rotates, else the identity) and ``truth/range_error``
  (``std_msgs/Float64``, sqrt(sum_i (||x_i - x_0|| - d_i)^2), only if ``desired_distances``
  is set) at :data:`POSE_RATE`; ``truth/markers``
  (``visualization_msgs/MarkerArray``) at :data:`MARKER_RATE`;
* ``/clock`` (``rosgraph_msgs/Clock``) every step when ``publish_clock`` is true.

Time: without ``publish_clock`` the simulation runs on the node's clock (which may itself be
sim time from elsewhere). With ``publish_clock`` the node runs on the wall clock (it must not use
sim time) and the simulated time is ``time_scale`` times the elapsed wall time, starting at 0;
the other nodes then set ``use_sim_time``. ``sim_rate`` is the number of steps per second of the
node's own clock; range samples fall at their exact times within a step.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from numpy.typing import NDArray
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Range
from std_msgs.msg import Float64
from visualization_msgs.msg import MarkerArray

from formation_keeper.core.body import Body
from formation_keeper.core.config import (
    NEIGHBOR_SIM_NODE_PARAMETERS,
    ScenarioConfig,
)
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.scenario import range_error_norm, Truth
from formation_keeper.core.simulate import noise_model
from formation_keeper.nodes import conversions as conv
from formation_keeper.nodes.params import (
    declare_node_parameters,
    run_node,
    spec_values,
)
from formation_keeper.nodes.sim_clock import (
    COMMAND_QOS,
    COMMAND_TIMEOUT,
    Every,
    odometry,
    POSE_RATE,
    RANGE_FRAME,
    SampleSchedule,
    SimClock,
)
from formation_keeper.nodes.timers import create_periodic_timer

FloatArray = NDArray[np.float64]

NODE_NAME = 'neighbor_sim'
MARKER_RATE = 5.0

ALL_PARAMETERS = NEIGHBOR_SIM_NODE_PARAMETERS


class NeighborSimNode(Node):
    """Truth, noisy ranges and visualisation of a scenario, driven by agent 0's commands."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_node_parameters(self, ALL_PARAMETERS)
        self.config = ScenarioConfig.from_params(
            spec_values(values, NEIGHBOR_SIM_NODE_PARAMETERS))
        cfg = self.config
        self.clock = SimClock(self, values)
        self.world_frame = self.clock.world_frame
        self.range_min = self.clock.range_min
        self.range_max = self.clock.range_max
        desired = values['desired_distances']
        if desired and len(desired) != cfg.n:
            raise ConfigError('desired_distances', f'expected {cfg.n} values (one per '
                              f'neighbour) or none, got {len(desired)}')
        self.desired = np.array(desired, dtype=float) if desired else None

        self.truth = Truth(cfg)
        self.body = Body(cfg)
        self.base0 = (self.body.x, self.body.y)
        self.noise = noise_model(cfg)
        self.rng = np.random.default_rng(cfg.seed)
        self.odom_rng = np.random.default_rng([cfg.seed, 105])
        self.odom_period = 1.0 / float(values['odom_rate'])
        self.samples = SampleSchedule(cfg.n, 1.0 / cfg.range_rate, self.rng)
        self.variance = cfg.noise_std ** 2
        self.command = (0.0, 0.0, 0.0)
        self.command_expiry = -math.inf
        self.commands_received = 0
        self.samples_published = 0
        self.samples_dropped = 0

        self._pose_every = Every(1.0 / POSE_RATE)
        self._marker_every = Every(1.0 / MARKER_RATE)
        self._odom_every = Every(self.odom_period)

        self._range_pubs = [self.create_publisher(Range, f'range/{name}',
                                                  qos_profile_sensor_data)
                            for name in cfg.neighbor_names]
        self._agent0_pub = self.create_publisher(PoseStamped, 'truth/agent0', 10)
        self._odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self._neighbor_pubs = [self.create_publisher(PoseStamped, f'truth/{name}', 10)
                               for name in cfg.neighbor_names]
        self._marker_pub = self.create_publisher(MarkerArray, 'truth/markers', 10)
        self._error_pub = (self.create_publisher(Float64, 'truth/range_error', 10)
                           if self.desired is not None else None)
        self.create_subscription(Twist, 'cmd_vel', self._on_twist, COMMAND_QOS)
        self.create_subscription(TwistStamped, 'cmd_vel_stamped', self._on_twist_stamped,
                                 COMMAND_QOS)
        create_periodic_timer(self, 1.0 / float(values['sim_rate']), self._on_step)
        clock = self.clock.describe()
        self.get_logger().info(
            f'{cfg.n} neighbours ({", ".join(cfg.neighbor_names)}), ranges at '
            f'{cfg.range_rate:g} Hz per link, noise std {cfg.noise_std:g} m, '
            f'{float(values["sim_rate"]):g} steps/s {clock}; truth/range_error '
            + ('published' if self.desired is not None else 'off (no desired_distances)'))

    # ------------------------------------------------------------------------ callbacks
    def _on_twist(self, msg: Twist) -> None:
        self._set_command(conv.twist_to_base_twist(msg))

    def _on_twist_stamped(self, msg: TwistStamped) -> None:
        self._set_command(conv.twist_to_base_twist(msg.twist))

    def _set_command(self, velocity: tuple[float, float, float]) -> None:
        self.commands_received += 1
        if not all(math.isfinite(v) for v in velocity):
            self.get_logger().warning('non-finite velocity command treated as zero',
                                      throttle_duration_sec=1.0)
            velocity = (0.0, 0.0, 0.0)
        t = self.clock.sim_time()
        if t is None:
            return
        self._advance_to(t)
        self.command = velocity
        self.command_expiry = t + COMMAND_TIMEOUT

    def _on_step(self) -> None:
        step = self.clock.step(self.body.t)
        if step is None:
            return
        own, t = step
        self._advance_to(t)
        if self._odom_every.due(own):
            self._publish_odometry(t)
        if self._pose_every.due(own):
            self._publish_truth(t)
        if self._marker_every.due(own):
            self._marker_pub.publish(conv.formation_markers(
                self.body.tag_position(), self.truth.neighbors(t), self.clock.epoch + t,
                self.world_frame))

    # ---------------------------------------------------------------------------- truth
    def _advance_to(self, t: float) -> None:
        """Measure every range due up to ``t`` and move agent 0 there (watchdog applied)."""
        if t <= self.body.t:
            return
        if self.command_expiry < t and any(self.command):
            if self.command_expiry > self.body.t:
                self._measure_and_move(self.command_expiry, self.command)
            self.command = (0.0, 0.0, 0.0)
        self._measure_and_move(t, self.command)

    def _measure_and_move(self, t: float, command: tuple[float, float, float]) -> None:
        """Publish the range samples in ``(body.t, t]`` (command held), then move to ``t``."""
        times, links = self._due_samples(t)
        if times.size:
            true = np.empty(times.shape[0])
            for k, (ts, link) in enumerate(zip(times.tolist(), links.tolist())):
                self.body.advance(ts, command)
                tag = np.array(self.body.tag_position())
                true[k] = float(np.linalg.norm(self.truth.neighbors(ts)[link] - tag))
            measured = self.noise.corrupt(true, links, self.rng)
            for ts, link, y in zip(times, links, measured):
                if math.isnan(y):
                    continue   # a dropout: nothing is sent
                self._range_pubs[link].publish(conv.range_message(
                    float(y), self.clock.epoch + float(ts), RANGE_FRAME, self.range_min,
                    self.range_max, self.variance))
                self.samples_published += 1
        self.body.advance(t, command)
        self.truth.x0 = np.array(self.body.tag_position())
        self.truth.t = t

    def _due_samples(self, t: float) -> tuple[FloatArray, NDArray[np.int64]]:
        """Times and links of the samples due in ``(truth.t, t]``, in time order."""
        all_times, all_links, dropped = self.samples.due(t)
        self.samples_dropped += dropped
        order = np.argsort(np.array(all_times), kind='stable')
        return (np.array(all_times, dtype=float)[order],
                np.array(all_links, dtype=np.int64)[order])

    def _publish_truth(self, t: float) -> None:
        stamp = self.clock.epoch + t
        neighbors = self.truth.neighbors(t)
        self._agent0_pub.publish(conv.pose_stamped(self.body.tag_position(), self.body.psi,
                                                   stamp, self.world_frame))
        yaw = self.truth.formation_heading(t) if self.truth.rotates else 0.0
        for pub, p in zip(self._neighbor_pubs, neighbors):
            pub.publish(conv.pose_stamped(p, yaw, stamp, self.world_frame))
        if self._error_pub is not None and self.desired is not None:
            error = range_error_norm(neighbors, np.array(self.body.tag_position()),
                                     self.desired)
            self._error_pub.publish(conv.float64(error))

    def _publish_odometry(self, t: float) -> None:
        """Agent 0's odometry (REP 105): pose relative to its start pose, twist in base_link."""
        self._odom_pub.publish(odometry(self.body, self.base0, self.odom_rng,
                                        self.clock.epoch + t))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run formation_keeper neighbor_sim``."""
    return run_node(NeighborSimNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
