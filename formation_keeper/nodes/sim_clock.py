"""
What the simulator nodes (``neighbor_sim``, ``formation_sim``) share: simulated time, ranges'
limits, a body's odometry.

Time: without ``publish_clock`` the simulation runs on the node's clock (which may itself be
sim time from elsewhere). With ``publish_clock`` the node runs on the wall clock (it must not use
sim time) and the simulated time is ``time_scale`` times the elapsed wall time, starting at 0;
the other nodes then set ``use_sim_time``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

from formation_keeper.core.body import Body
from formation_keeper.core.errors import ConfigError
from formation_keeper.nodes import conversions as conv

# A velocity command older than this (s, simulated) counts as zero (a base's watchdog).
COMMAND_TIMEOUT = 0.5
# Rate of the truth poses (Hz of the node's own clock).
POSE_RATE = 20.0
# Samples due longer ago than this (s) when a step finally runs are dropped, not sent in a burst.
MAX_CATCH_UP = 0.5
# frame_id of the Range messages: the UWB antenna on the robot.
RANGE_FRAME = 'base_link'
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class SimClock:
    """A simulator node's time: started by its first step, publishing ``/clock`` if asked."""

    def __init__(self, node: Node, values: Mapping[str, Any]) -> None:
        self.node = node
        self.publish_clock = bool(values['publish_clock'])
        self.time_scale = float(values['time_scale'])
        self.world_frame = str(values['world_frame'])
        self.range_min = float(values['range_min'])
        self.range_max = float(values['range_max'])
        if self.range_min >= self.range_max:
            raise ConfigError('range_max', f'must exceed range_min ({self.range_min} m)')
        if self.publish_clock and node.get_parameter('use_sim_time').value:
            raise ConfigError('publish_clock', 'the node that publishes /clock must not use sim '
                              f'time: set use_sim_time false for {node.get_name()}')
        if not self.publish_clock and self.time_scale != 1.0:
            node.get_logger().warning('time_scale has no effect without publish_clock: the '
                                      'simulation follows the node clock')
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.wall0: float | None = None   # own clock at the first step
        self.epoch = 0.0                  # stamp time of simulated t = 0
        self._pub = (node.create_publisher(ClockMsg, '/clock', 10)
                     if self.publish_clock else None)

    def describe(self) -> str:
        """How the node keeps time, for its start-up line."""
        return (f'publishing /clock at {self.time_scale:g}x wall time' if self.publish_clock
                else 'on the node clock')

    def own_seconds(self) -> float:
        """The node's own clock (the wall clock with ``publish_clock``), in seconds."""
        clock = self._steady if self.publish_clock else self.node.get_clock()
        return clock.now().nanoseconds * 1e-9

    def sim_time(self) -> float | None:
        """Simulated seconds since the start (None before the first step)."""
        if self.wall0 is None:
            return None
        elapsed = self.own_seconds() - self.wall0
        return elapsed * self.time_scale if self.publish_clock else elapsed

    def step(self, last: float) -> tuple[float, float] | None:
        """
        At a step: ``(own clock, simulated time)``; starts the time, publishes ``/clock``.
        None (with a warning) if the time went back before ``last``, the truth's time.
        """
        own = self.own_seconds()
        if self.wall0 is None:
            self.wall0 = own
            self.epoch = 0.0 if self.publish_clock else own
        t = self.sim_time()
        assert t is not None
        if self._pub is not None:
            self._pub.publish(conv.clock_message(self.epoch + t))
        if t < last:
            self.node.get_logger().warning('clock went backwards: step skipped',
                                           throttle_duration_sec=1.0)
            return None
        return own, t


class SampleSchedule:
    """
    When each link's range samples fall due: every ``period`` s from a random phase per link,
    drawn from ``rng`` at construction; samples due longer than :data:`MAX_CATCH_UP` before
    the time asked for are dropped and counted, not sent in a burst.
    """

    def __init__(self, links: int, period: float, rng: np.random.Generator) -> None:
        self.period = period
        self.phases = rng.random(links) * period
        self.next_index = np.zeros(links, dtype=np.int64)

    def due(self, t: float) -> tuple[list[float], list[int], int]:
        """Times and links of the samples due up to ``t`` (link by link), and how many dropped."""
        times: list[float] = []
        links: list[int] = []
        dropped = 0
        oldest = t - MAX_CATCH_UP
        for link in range(len(self.phases)):
            while True:
                ts = float(self.phases[link] + self.next_index[link] * self.period)
                if ts > t:
                    break
                self.next_index[link] += 1
                if ts < oldest:
                    dropped += 1
                    continue
                times.append(ts)
                links.append(link)
        return times, links, dropped


class Every:
    """A rate on the node's own clock: :meth:`due` once per ``period`` (no bursts)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.next = 0.0

    def due(self, own: float) -> bool:
        """Whether the next one is due at ``own`` (and if so, schedule the one after)."""
        if own < self.next:
            return False
        self.next = max(self.next + self.period, own)
        return True


def odometry(body: Body, base0: tuple[float, float], rng: np.random.Generator,
             stamp: float) -> Any:
    """A body's odometry (REP 105): pose relative to its start pose, twist in base_link."""
    yaw, vx, vy, wz = body.odometry(rng)
    c, s = math.cos(body.psi0), math.sin(body.psi0)
    dx, dy = body.x - base0[0], body.y - base0[1]
    position = (c * dx + s * dy, -s * dx + c * dy)
    return conv.odometry_message(position, yaw, (vx, vy, wz), stamp)
