"""
The ``recorder`` node: record topics into a rosbag2-compatible MCAP bag, like ``ros2 bag record``.

Run ``ros2 run formation_keeper recorder --ros-args -p bag_path:=runs/run1`` (or
``python -m formation_keeper.nodes.recorder --ros-args ...``).  With an empty ``topics`` list it
records every topic it discovers, re-scanning the graph every second so that late topics are
picked up (hidden topics and topics only this node publishes are skipped).  Each topic gets a
raw subscription whose QoS can receive from all its publishers (reliable only if every
publisher is reliable, transient local only if every publisher is), and the bag stores the
publishers' offered QoS and type hash.  The file is flushed every ``flush_period`` seconds so a
SIGKILL loses about a second at most (``formation-keeper salvage`` repairs such a bag); SIGINT
or SIGTERM close the bag and write ``metadata.yaml``.  Counts of received, written and dropped
messages per topic go to ``/diagnostics`` once a second and to the log at the end.

The parameters are `RECORDER_PARAMETERS`, declared and run like the other nodes'
(`formation_keeper.nodes.params`): an unknown override is warned about, read-only ones cannot be
changed, and a bad value stops the node with one line naming the parameter and exit code 2.

Limits: the subscription QoS is chosen when a topic is first seen, so a publisher that appears
later with a stricter offer is matched only if compatible; on a topic that other nodes also
publish (``/diagnostics``, ``/rosout``) this node's own messages are recorded too.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import re
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.exceptions import InvalidTopicNameException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.topic_endpoint_info import TopicEndpointInfo

from formation_keeper.bag.qos import adapt_request_to_offers, QosProfile
from formation_keeper.bag.writer import BagWriter, DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD
from formation_keeper.core.config import (
    DOUBLE,
    INTEGER,
    ParameterSpec,
    STRING,
    STRING_ARRAY,
)
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.nodes.params import declare_node_parameters, run_node
from formation_keeper.nodes.qos import qos_from_rclpy, qos_to_rclpy
from formation_keeper.nodes.timers import create_periodic_timer
from formation_keeper.ros_messages import message_class

NODE_NAME = 'recorder'
#: Period of the graph re-scan that picks up late topics, in seconds (``ros2 bag record -a``).
DISCOVERY_PERIOD = 1.0
#: Period of the ``/diagnostics`` status, in seconds.
DIAGNOSTICS_PERIOD = 1.0
#: Default subscription history depth; deeper than rosbag2's 10 to absorb executor hiccups.
DEFAULT_QUEUE_DEPTH = 100
#: Messages taken per callback before returning to the executor (fairness between topics).
DRAIN_BATCH = 100
#: Largest chunk size accepted, in bytes.
MAX_CHUNK_SIZE = 1 << 30

#: The recorder's parameters (``formation-keeper params recorder`` prints them for the README).
#: They live here, not in the core: they describe a ROS node and the bag it writes.
RECORDER_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec('bag_path', STRING, '', '',
                  'Bag directory to create (required; an existing path is refused).'),
    ParameterSpec('topics', STRING_ARRAY, [], '',
                  'Topics to record; empty records every discovered topic (re-scanned every '
                  'second).'),
    ParameterSpec('exclude_regex', STRING, '', '',
                  'Regular expression (Python syntax, searched) of topics not to record.'),
    ParameterSpec('chunk_size', INTEGER, DEFAULT_CHUNK_SIZE, 'bytes',
                  'MCAP chunk size; small chunks bound the loss on a crash.', 1, MAX_CHUNK_SIZE),
    ParameterSpec('flush_period', DOUBLE, DEFAULT_FLUSH_PERIOD, 's',
                  'Period of the flushes of the bag file; bounds the loss on a crash (0: every '
                  'message).', 0.0, 60.0),
    ParameterSpec('max_bag_size', INTEGER, 0, 'bytes',
                  'Split to a new .mcap file at this size (0: no split).', 0),
    ParameterSpec('max_bag_duration', DOUBLE, 0.0, 's',
                  'Split to a new .mcap file after this long (0: no split).', 0.0, 1e9),
    ParameterSpec('queue_depth', INTEGER, DEFAULT_QUEUE_DEPTH, '',
                  'History depth of each subscription.', 1, 100_000),
)


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's parameters, validated."""

    bag_path: str
    topics: tuple[str, ...]
    chunk_size: int
    flush_period: float
    max_bag_size: int
    max_bag_duration: float
    exclude_regex: re.Pattern[str] | None
    queue_depth: int

    def wants(self, topic: str) -> bool:
        """Return whether `topic` (fully qualified) should be recorded."""
        if self.exclude_regex is not None and self.exclude_regex.search(topic):
            return False
        if self.topics:
            return topic in self.topics
        return not any(part.startswith('_') for part in topic.split('/'))


@dataclass
class TopicCounts:
    """
    Books of one recorded topic.

    ``dropped`` counts the messages the middleware reported lost (the subscription's
    message-lost event) plus those that could not be written: a lower bound, since a reliable
    publisher whose history overflows never reports what it overwrote.
    """

    received: int = 0
    written: int = 0
    dropped: int = 0

    def as_text(self) -> str:
        """Return ``received/written/dropped`` counts for logs and diagnostics."""
        return f'received {self.received}, written {self.written}, dropped {self.dropped}'


class Recorder(Node):
    """Record topics to a bag; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = self._read_parameters()
        try:
            self._writer = BagWriter(
                self.config.bag_path, chunk_size=self.config.chunk_size,
                flush_period=self.config.flush_period, max_bag_size=self.config.max_bag_size,
                max_bag_duration=self.config.max_bag_duration)
        except FormationKeeperError as exc:
            raise ConfigError('bag_path', str(exc)) from None
        self._counts: dict[str, TopicCounts] = {}
        self._recorded: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._dropped_reported = 0
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        create_periodic_timer(self, DISCOVERY_PERIOD, self._discover)
        create_periodic_timer(self, DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        if self.config.flush_period > 0:
            create_periodic_timer(self, self.config.flush_period, self._writer.flush_if_due)
        what = ', '.join(self.config.topics) if self.config.topics else 'all topics'
        self.get_logger().info(f'recording {what} to {self._writer.path}')
        self._discover()

    # ---- parameters ----------------------------------------------------------------------

    def _read_parameters(self) -> RecorderConfig:
        values = declare_node_parameters(self, RECORDER_PARAMETERS)
        bag_path = values['bag_path']
        topics = values['topics']
        exclude = values['exclude_regex']
        if not bag_path:
            raise ConfigError('bag_path', 'is required: pass -p bag_path:=<new bag directory>')
        try:
            resolved = tuple(self.resolve_topic_name(t) for t in topics)
        except InvalidTopicNameException as exc:
            raise ConfigError('topics', f'invalid topic name: {exc}') from None
        try:
            pattern = re.compile(exclude) if exclude else None
        except re.error as exc:
            raise ConfigError('exclude_regex',
                              f'{exclude!r} is not a valid regex: {exc}') from None
        return RecorderConfig(bag_path=bag_path, topics=resolved,
                              chunk_size=values['chunk_size'],
                              flush_period=values['flush_period'],
                              max_bag_size=values['max_bag_size'],
                              max_bag_duration=values['max_bag_duration'],
                              exclude_regex=pattern, queue_depth=values['queue_depth'])

    # ---- discovery -----------------------------------------------------------------------

    def _is_own(self, endpoint: TopicEndpointInfo) -> bool:
        return (endpoint.node_name == self.get_name()
                and endpoint.node_namespace == self.get_namespace())

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._skipped:
                continue
            if not self.config.wants(topic):
                continue
            publishers = [p for p in self.get_publishers_info_by_topic(topic)
                          if not self._is_own(p)]
            if not publishers:
                continue  # only this node (or nobody yet) publishes it
            if len(types) != 1:
                self._skip(topic, f'it has several types ({", ".join(types)})')
                continue
            self._subscribe(topic, types[0], publishers)

    def _skip(self, topic: str, reason: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warning(f'not recording {topic}: {reason}')

    def _subscribe(self, topic: str, msg_type: str, publishers: list[TopicEndpointInfo]) -> None:
        try:
            msg_class = message_class(msg_type)
        except FormationKeeperError as exc:
            self._skip(topic, str(exc))
            return
        offers = [qos_from_rclpy(p.qos_profile) for p in publishers]
        request = adapt_request_to_offers(offers, depth=self.config.queue_depth)
        self._warn_mixed_offers(topic, offers)
        type_hash = str(publishers[0].topic_type_hash)
        try:
            self._writer.add_topic(topic, msg_type, offered_qos_profiles=offers,
                                   type_description_hash='' if type_hash == 'INVALID'
                                   else type_hash)
        except FormationKeeperError as exc:
            self._skip(topic, str(exc))
            return
        self._counts[topic] = TopicCounts()
        callback = functools.partial(self._on_message, topic)
        events = SubscriptionEventCallbacks(
            message_lost=functools.partial(self._on_message_lost, topic))
        try:
            subscription = self.create_subscription(
                msg_class, topic, callback, qos_to_rclpy(request), raw=True,
                event_callbacks=events)
        except UnsupportedEventTypeError:
            subscription = self.create_subscription(
                msg_class, topic, callback, qos_to_rclpy(request), raw=True)
        self._recorded[topic] = subscription
        self.get_logger().info(
            f'subscribed to {topic} [{msg_type}] ({request.reliability}, {request.durability}, '
            f'{len(publishers)} publisher(s))')

    def _warn_mixed_offers(self, topic: str, offers: list[QosProfile]) -> None:
        reliable = [o.reliability == 'reliable' for o in offers]
        latched = [o.durability == 'transient_local' for o in offers]
        if any(reliable) and not all(reliable):
            self.get_logger().warning(
                f'{topic}: some publishers are reliable, some not; subscribing best effort')
        if any(latched) and not all(latched):
            self.get_logger().warning(
                f'{topic}: some publishers are transient local, some not; subscribing volatile')

    # ---- messages ------------------------------------------------------------------------

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        self._record(topic, data, info)
        # Drain what else is queued on this subscription without a trip through the executor.
        subscription = self._recorded[topic]
        for _ in range(DRAIN_BATCH):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, True)
            if taken is None:
                break
            self._record(topic, taken[0], taken[1])

    def _record(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        counts = self._counts[topic]
        counts.received += 1
        log_time = self.get_clock().now().nanoseconds
        try:
            self._writer.write(topic, data, log_time, info.get('source_timestamp') or log_time,
                               info.get('publication_sequence_number') or 0)
        except (FormationKeeperError, OSError) as exc:
            counts.dropped += 1
            self.get_logger().error(f'cannot write {topic}: {exc}', throttle_duration_sec=5.0)
        else:
            counts.written += 1

    def _on_message_lost(self, topic: str, event: Any) -> None:
        self._counts[topic].dropped += int(event.total_count_change)

    # ---- status --------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        dropped = sum(c.dropped for c in self._counts.values())
        if dropped > self._dropped_reported:
            self.get_logger().warning(
                f'{dropped - self._dropped_reported} messages dropped in the last second(s)')
            self._dropped_reported = dropped
        written = sum(c.written for c in self._counts.values())
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if dropped else DiagnosticStatus.OK,
            name=f'{self.get_name()}: recording',
            message=(f'{len(self._counts)} topics, {written} messages written, '
                     f'{dropped} dropped'),
            hardware_id='',
            values=[KeyValue(key='bag_path', value=str(self._writer.path)),
                    KeyValue(key='bytes_written', value=str(self._writer.bytes_written)),
                    KeyValue(key='files', value=str(len(self._writer.files)))]
            + [KeyValue(key=topic, value=counts.as_text())
               for topic, counts in sorted(self._counts.items())],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

    def close(self) -> None:
        """
        Close the bag (writes ``metadata.yaml``) and log the counts per topic.

        `main` runs it through `run_node`'s ``before_destroy``, while the context is still
        valid; `destroy_node` runs it too, for a context that was shut down first (then
        ``before_destroy`` is skipped). Closing twice does nothing more.
        """
        if self._writer.closed:
            return
        self._writer.close()
        # With the context already shut down /rosout is gone: log locally then.
        logger = (self.get_logger() if self.context.ok()
                  else get_logger(f'{self.get_logger().name}.bag'))
        for topic, counts in sorted(self._counts.items()):
            logger.info(f'{topic}: {counts.as_text()}')
        logger.info(f'closed {self._writer.path}: {self._writer.message_count} messages in '
                    f'{len(self._writer.files)} file(s)')

    def destroy_node(self) -> None:
        """Close the bag if it is still open, then destroy the node."""
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; return the process exit code (2: bad parameters)."""
    return run_node(Recorder, NODE_NAME, args, before_destroy=Recorder.close)


if __name__ == '__main__':
    sys.exit(main())
