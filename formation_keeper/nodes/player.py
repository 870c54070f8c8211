"""
Republish a bag like ``ros2 bag play``: recorded timing, recorded QoS, serialised bytes as is.

`play` reads the bag with `formation_keeper.bag.reader.BagReader`, offers on each topic the QoS
its recorded publishers offered (`formation_keeper.bag.qos.adapt_offer_to_recorded_offers`,
converted by `formation_keeper.nodes.qos`) and publishes the recorded CDR bytes with the
recorded spacing, optionally with ``/clock``.  ``formation-keeper play`` runs it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
import os
import time

from builtin_interfaces.msg import Time
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from formation_keeper.bag.qos import adapt_offer_to_recorded_offers
from formation_keeper.bag.reader import BagReader
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.nodes.qos import qos_to_rclpy
from formation_keeper.ros_messages import message_class

#: Frequency of ``/clock`` messages while waiting between messages (rosbag2's default is 40 Hz).
CLOCK_FREQUENCY = 40.0
#: Longest sleep between checks for shutdown while waiting for the next message, in seconds.
_MAX_SLEEP = 0.05
#: How long to wait at the end for reliable subscribers to acknowledge the last messages.
_ACK_TIMEOUT = Duration(seconds=1.0)


@dataclass
class PlayReport:
    """What `play` published: message counts per topic, loops, wall time, interruption."""

    messages_published: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    wall_time: float = 0.0
    interrupted: bool = False


def _time_msg(nanoseconds: int) -> Time:
    sec, nanosec = divmod(nanoseconds, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class _Player:
    """Publishers for the selected topics and the pacing loop."""

    def __init__(self, node: Node, reader: BagReader, topics: list[str], clock: bool,
                 rate: float, clock_frequency: float) -> None:
        self._node = node
        self._reader = reader
        self._topics = topics
        self._rate = rate
        self._clock_period = 1.0 / clock_frequency
        self.publishers: dict[str, Publisher] = {}
        for name in topics:
            info = reader.topics[name]
            qos = qos_to_rclpy(adapt_offer_to_recorded_offers(info.qos_profiles))
            self.publishers[name] = node.create_publisher(message_class(info.type), name, qos)
        self._clock = node.create_publisher(Clock, '/clock', 10) if clock else None

    def wait_for_subscribers(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not all(
                p.get_subscription_count() for p in self.publishers.values()):
            self.sleep(min(_MAX_SLEEP, deadline - time.monotonic()))

    def play_once(self, report: PlayReport) -> None:
        start_wall: float | None = None
        first_ns = 0
        for message in self._reader.messages(topics=self._topics):
            if start_wall is None:
                start_wall, first_ns = time.monotonic(), message.log_time_ns
            target = start_wall + (message.log_time_ns - first_ns) * 1e-9 / self._rate
            self._wait_until(target, start_wall, first_ns, message.log_time_ns)
            self._publish_clock(message.log_time_ns)
            self.publishers[message.topic].publish(message.data)
            report.messages_published += 1
            report.per_topic[message.topic] = report.per_topic.get(message.topic, 0) + 1

    def wait_for_acks(self) -> None:
        for publisher in self.publishers.values():
            if publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                publisher.wait_for_all_acked(_ACK_TIMEOUT)

    def _wait_until(self, target: float, start_wall: float, first_ns: int,
                    next_ns: int) -> None:
        while (remaining := target - time.monotonic()) > 0:
            step = min(remaining, _MAX_SLEEP)
            if self._clock is not None:
                step = min(step, self._clock_period)
            self.sleep(step)
            elapsed = time.monotonic() - start_wall
            self._publish_clock(min(first_ns + int(elapsed * self._rate * 1e9), next_ns))

    def _publish_clock(self, bag_time_ns: int) -> None:
        if self._clock is not None:
            self._clock.publish(Clock(clock=_time_msg(bag_time_ns)))

    def sleep(self, seconds: float) -> None:
        if not self._node.context.ok():
            raise ExternalShutdownException()
        if seconds > 0:
            time.sleep(seconds)


def play(bag_path: str | os.PathLike[str], rate: float = 1.0, clock: bool = False,
         topics: Iterable[str] | None = None, loop: bool = False, node_name: str = 'player',
         *, delay: float = 0.0, wait_for_subscribers: float = 0.0,
         clock_frequency: float = CLOCK_FREQUENCY, context: Context | None = None) -> PlayReport:
    """
    Republish the messages of a bag with their recorded spacing and QoS.

    Each topic gets a publisher whose QoS is the one its recorded publishers offered (when they
    agree; rosbag2's default otherwise) and receives the recorded CDR bytes unchanged.

    :param bag_path: bag directory or ``.mcap`` file.
    :param rate: playback speed factor (2.0 plays twice as fast).
    :param clock: also publish ``/clock`` (rosgraph_msgs/Clock) with the bag time, at
        `clock_frequency` and before every message, for nodes with ``use_sim_time``.
    :param topics: topics to play (default: all).
    :param loop: start again at the end, until interrupted.
    :param node_name: name of the player node.
    :param delay: seconds to wait after creating the publishers before the first message.
    :param wait_for_subscribers: wait up to this many seconds for every publisher to have a
        subscriber before starting (discovery takes a moment).
    :param context: rclpy context to use; by default the global one, initialised (and shut
        down at the end) here if it is not initialised yet.
    :returns: what was published; ``interrupted`` is set after Ctrl+C or a shutdown.
    :raises FormationKeeperError: for a bad bag, an unknown topic, a message type that is not
        installed, or a rate that is not positive.
    """
    if not rate > 0:
        raise FormationKeeperError(f'rate must be > 0, got {rate}')
    if not clock_frequency > 0:
        raise FormationKeeperError(f'clock_frequency must be > 0, got {clock_frequency}')
    reader = BagReader(bag_path)
    selected = sorted(reader.topics) if topics is None else list(topics)
    unknown = sorted(set(selected) - set(reader.topics))
    if unknown:
        raise FormationKeeperError(
            f'bag {bag_path} has no topic {", ".join(unknown)}; it has '
            f'{", ".join(sorted(reader.topics)) or "no topics"}')
    for name in selected:
        message_class(reader.topics[name].type)  # fail early if a type is not installed

    owns_context = context is None and not rclpy.ok()
    if owns_context:
        rclpy.init()
    node = rclpy.create_node(node_name, context=context)
    report = PlayReport()
    started = time.monotonic()
    try:
        player = _Player(node, reader, selected, clock, rate, clock_frequency)
        if wait_for_subscribers > 0:
            player.wait_for_subscribers(wait_for_subscribers)
        end_of_delay = time.monotonic() + delay
        while (remaining := end_of_delay - time.monotonic()) > 0:
            player.sleep(min(remaining, _MAX_SLEEP))
        while True:
            player.play_once(report)
            report.loops += 1
            if not loop or not reader.message_count:
                break
        player.wait_for_acks()
    except (KeyboardInterrupt, ExternalShutdownException):
        report.interrupted = True
    finally:
        report.wall_time = time.monotonic() - started
        node.destroy_node()
        if owns_context:
            rclpy.try_shutdown()
    return report


__all__ = ['CLOCK_FREQUENCY', 'PlayReport', 'play']
