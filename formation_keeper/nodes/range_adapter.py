"""
The ``range_adapter`` node: a UWB driver's own message in, one ``sensor_msgs/Range`` per peer out.

Run ``ros2 run formation_keeper range_adapter --ros-args --params-file my_uwb.yaml`` (or
``python -m formation_keeper.nodes.range_adapter --ros-args ...``). Most UWB drivers publish one
message holding an array of peers (nlink_parser's ``LinktrackNodeframe2.nodes[]``, eliko's
``DistancesList``, ...); the supervisor wants ``range/<name>``. The adapter subscribes
``input_topic`` with any installed message type ``input_type``, finds the entries at the dotted
path ``array_field`` (or takes the message as the one entry when it is empty), reads each
entry's id at ``id_field`` and its range at ``range_field``, and publishes the range of each id
listed in ``ids`` on ``range/<name>`` of the matching ``names`` entry, in metres
(``range_scale``), with the variance at ``variance_field`` (times ``range_scale`` squared) or
the constant ``variance``.

Topics (relative names, so namespaces and remaps work): subscribes ``input_topic`` (sensor-data
QoS, best effort: it matches reliable and best-effort publishers); publishes ``range/<name>``
(``sensor_msgs/Range``, sensor-data QoS, as the supervisor subscribes) and ``/diagnostics``
once a second.

Stamp: the message's header stamp (``stamp_field``, by default its top-level ``header``) when
it has one and it is not zero, else the receipt time on the node clock. ``frame_id`` (empty:
the input header's). ``radiation_type`` is ``ULTRASOUND`` (0), the package's convention for UWB
(Range has no radio type, see :mod:`formation_keeper.nodes.conversions`), ``field_of_view`` 0
(point to point), ``min_range``/``max_range`` are parameters; a range outside them is
published REP 117 encoded (-Inf below, +Inf above) and counted.

Bad data never stops the node: unknown ids, NaN/Inf/negative ranges (dropped), entries left
out by ``filter_field``, empty arrays and unreadable entries are counted, in ``/diagnostics``
and in the log at shutdown. Bad parameters (a type that is not installed, a path the type does
not have, ``ids``/``names`` that do not match, ...) stop it at start-up with one line naming
the parameter and exit code 2. The checks and the reading of a message are the ROS-free
:mod:`formation_keeper.nodes.range_mapping`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import math
import sys
from typing import Any, Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import InvalidTopicNameException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Range

from formation_keeper.core.config import (
    DOUBLE,
    ParameterSpec,
    STRING,
    STRING_ARRAY,
)
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.nodes import conversions as conv
from formation_keeper.nodes.params import declare_node_parameters, run_node
from formation_keeper.nodes.range_mapping import (
    MAX_LISTED_UNKNOWN_IDS,
    RangeMapping,
    read_path,
    Readings,
)
from formation_keeper.nodes.timers import create_periodic_timer
from formation_keeper.ros_messages import message_class

NODE_NAME = 'range_adapter'
#: Period of the ``/diagnostics`` status, in seconds.
DIAGNOSTICS_PERIOD = 1.0
#: Default bounds written into each Range (m): UWB reaches a few hundred metres at most.
DEFAULT_MIN_RANGE = 0.0
DEFAULT_MAX_RANGE = 1000.0

#: The adapter's parameters (``formation-keeper params range_adapter`` prints them for the
#: README). They live here, not in the core: they describe a ROS node and message types.
RANGE_ADAPTER_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec('input_topic', STRING, '', '',
                  "The driver's topic (required; relative names follow the namespace)."),
    ParameterSpec('input_type', STRING, '', '',
                  'Its message type as pkg/msg/Type (required; must be installed).'),
    ParameterSpec('array_field', STRING, '', '',
                  'Dotted path of the array of entries in the message (e.g. nodes); empty: '
                  'the message is one range.'),
    ParameterSpec('id_field', STRING, '', '',
                  'Dotted path of the id in an entry (e.g. id; integer or string); without '
                  'array_field it may be empty: the message is the one neighbour in names.'),
    ParameterSpec('range_field', STRING, '', '',
                  'Dotted path of the range in an entry (or the message), e.g. dis, scale.x, '
                  'range.range (required).'),
    ParameterSpec('ids', STRING_ARRAY, [], '',
                  "The neighbours' ids as text (write ['3', '7']), matched against the "
                  "entry's id converted to text; other ids are counted and ignored."),
    ParameterSpec('names', STRING_ARRAY, [], '',
                  'Neighbour names, one per id: the range of ids[i] is published on '
                  'range/<names[i]>.'),
    ParameterSpec('range_scale', DOUBLE, 1.0, '',
                  'Metres per unit of the range field (0.001 for millimetres, 0.01 for '
                  'centimetres); positive.'),
    ParameterSpec('variance_field', STRING, '', '',
                  'Dotted path of the range variance in an entry (in units squared, scaled '
                  'by range_scale squared) for Range.variance; empty: variance.'),
    ParameterSpec('variance', DOUBLE, 0.0, 'm^2',
                  'Range.variance when variance_field is empty (0: unknown).'),
    ParameterSpec('stamp_field', STRING, '', '',
                  'Dotted path of a std_msgs/Header or builtin_interfaces/Time in the message '
                  'for the stamp (e.g. range.header); empty: its header, if it has one. A zero '
                  'or missing stamp: receipt time.'),
    ParameterSpec('filter_field', STRING, '', '',
                  'Optional dotted path in an entry (e.g. tag_sn): only entries whose value, '
                  'as text, equals filter_value are used; the others are counted.'),
    ParameterSpec('filter_value', STRING, '', '',
                  'The value filter_field must have (e.g. the serial of our own tag).'),
    ParameterSpec('frame_id', STRING, '', '',
                  "Range.header.frame_id; empty: the input header's frame_id."),
    ParameterSpec('min_range', DOUBLE, DEFAULT_MIN_RANGE, 'm',
                  'Range.min_range; a smaller range is published as -Inf (REP 117).',
                  0.0, 1e6),
    ParameterSpec('max_range', DOUBLE, DEFAULT_MAX_RANGE, 'm',
                  'Range.max_range; a larger range is published as +Inf (REP 117).',
                  0.0, 1e6),
)


@dataclass
class AdapterCounts:
    """Books of the adapter since start-up."""

    messages: int = 0
    entries: int = 0
    empty: int = 0
    published: int = 0
    unknown: int = 0
    invalid: int = 0
    out_of_bounds: int = 0
    filtered: int = 0
    unreadable: int = 0
    header_stamps: int = 0
    receipt_stamps: int = 0

    def add(self, readings: Readings) -> None:
        """Count what one message gave (its ranges are counted when published)."""
        self.messages += 1
        self.entries += readings.entries
        self.empty += int(readings.entries == 0 and not readings.unreadable)
        self.unknown += len(readings.unknown_ids)
        self.invalid += readings.invalid
        self.filtered += readings.filtered
        self.unreadable += readings.unreadable

    def items(self) -> list[tuple[str, int]]:
        """``(label, count)`` pairs, for the diagnostics and the log."""
        return [('messages', self.messages), ('entries', self.entries),
                ('empty arrays', self.empty), ('published', self.published),
                ('unknown ids', self.unknown), ('invalid ranges', self.invalid),
                ('out of bounds', self.out_of_bounds), ('filtered', self.filtered),
                ('unreadable', self.unreadable), ('header stamps', self.header_stamps),
                ('receipt stamps', self.receipt_stamps)]

    def as_text(self) -> str:
        """One line of every count."""
        return ', '.join(f'{label} {count}' for label, count in self.items())


def _fields_of(msg_type: str) -> Mapping[str, str]:
    """The field table of an installed message type (``pkg/msg/Type``)."""
    return message_class(msg_type).get_fields_and_field_types()


class RangeAdapter(Node):
    """Turn a driver's message into ``range/<name>`` messages; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_node_parameters(self, RANGE_ADAPTER_PARAMETERS)
        for required in ('input_topic', 'input_type'):
            if not values[required]:
                raise ConfigError(required, 'is required (see formation-keeper params '
                                  'range_adapter)')
        try:
            msg_class = message_class(values['input_type'])
        except FormationKeeperError as exc:
            raise ConfigError('input_type', str(exc)) from None
        self.mapping = RangeMapping.from_params(values, _fields_of)
        self._frame_id = values['frame_id']
        self._min_range = float(values['min_range'])
        self._max_range = float(values['max_range'])
        if not self._min_range < self._max_range:
            raise ConfigError('max_range', f'must exceed min_range ({self._min_range:g}), '
                              f'got {self._max_range:g}')
        self.counts = AdapterCounts()
        self._per_name: Counter[str] = Counter()
        self._unknown_ids: Counter[str] = Counter()
        self._reported = AdapterCounts()
        self._range_publishers: dict[str, Any] = {}
        for name in self.mapping.names:
            try:
                self._range_publishers[name] = self.create_publisher(Range, f'range/{name}',
                                                               qos_profile_sensor_data)
            except InvalidTopicNameException as exc:
                raise ConfigError('names', f'{name!r}: {exc}') from None
        try:
            self._subscription = self.create_subscription(
                msg_class, values['input_topic'], self._on_message, qos_profile_sensor_data)
        except InvalidTopicNameException as exc:
            raise ConfigError('input_topic', f'invalid topic name: {exc}') from None
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        create_periodic_timer(self, DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        topics = {name: pub.topic_name for name, pub in self._range_publishers.items()}
        pairs = ', '.join(f'id {i} -> {topics[n]}' for i, n in self.mapping.names_by_id.items())
        self.get_logger().info(
            f'adapting {self._subscription.topic_name} [{values["input_type"]}]: '
            f'{pairs or topics[self.mapping.names[0]]}')

    # ---- messages ------------------------------------------------------------------------

    def _on_message(self, msg: Any) -> None:
        try:
            self._adapt(msg)
        except Exception as exc:  # noqa: BLE001 - bad data must not stop the node
            self.counts.unreadable += 1
            self.get_logger().error(f'cannot adapt a message: {exc!r}',
                                    throttle_duration_sec=5.0)

    def _adapt(self, msg: Any) -> None:
        readings = self.mapping.readings(msg)
        self.counts.add(readings)
        self._unknown_ids.update(readings.unknown_ids)
        stamp = self._stamp(msg)
        frame_id = self._frame_id or self._input_frame_id(msg)
        for reading in readings.ranges:
            out = conv.range_message(reading.range, 0.0, frame_id, self._min_range,
                                     self._max_range, reading.variance)
            out.header.stamp = stamp
            if not math.isfinite(out.range):
                self.counts.out_of_bounds += 1
            self._range_publishers[reading.name].publish(out)
            self._per_name[reading.name] += 1
            self.counts.published += 1

    def _stamp(self, msg: Any) -> Time:
        found = self.mapping.stamp_of(msg)
        if found is None:
            self.counts.receipt_stamps += 1
            return self.get_clock().now().to_msg()
        self.counts.header_stamps += 1
        return Time(sec=found[0], nanosec=found[1])

    def _input_frame_id(self, msg: Any) -> str:
        if not self.mapping.stamp_is_header:
            return ''
        try:
            return str(read_path(msg, self.mapping.stamp).frame_id)
        except AttributeError:
            return ''

    # ---- status --------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now, before = self.counts, self._reported
        problems = []
        if now.messages == 0:
            problems.append(f'no message yet on {self._subscription.topic_name}')
        if now.unknown > before.unknown:
            problems.append(f'{now.unknown - before.unknown} entries with unknown ids')
        if now.invalid > before.invalid:
            problems.append(f'{now.invalid - before.invalid} invalid ranges dropped')
        if now.unreadable > before.unreadable:
            problems.append(f'{now.unreadable - before.unreadable} unreadable entries')
        self._reported = AdapterCounts(**vars(now))
        listed = ', '.join(sorted(self._unknown_ids)[:MAX_LISTED_UNKNOWN_IDS])
        values = [KeyValue(key='input_topic', value=self._subscription.topic_name),
                  KeyValue(key='input_type', value=self.mapping.msg_type)]
        values += [KeyValue(key=label, value=str(count)) for label, count in now.items()]
        values += [KeyValue(key=f'published {name}', value=str(self._per_name[name]))
                   for name in self.mapping.names]
        values.append(KeyValue(key='unknown ids seen', value=listed))
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f'{self.get_name()}: range adapter',
            message='; '.join(problems) if problems else
            f'{now.published} ranges published from {now.messages} messages',
            hardware_id='', values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

    def log_counts(self) -> None:
        """Log the counts (``main`` runs it at shutdown, through ``before_destroy``)."""
        logger = self.get_logger() if self.context.ok() else get_logger(NODE_NAME)
        logger.info(f'{self._subscription.topic_name}: {self.counts.as_text()}')
        if self._unknown_ids:
            listed = ', '.join(f'{key} ({n})' for key, n in
                               self._unknown_ids.most_common(MAX_LISTED_UNKNOWN_IDS))
            logger.info(f'unknown ids (not in ids): {listed}')


def main(args: list[str] | None = None) -> int:
    """Run the adapter until SIGINT/SIGTERM; return the process exit code (2: bad parameters)."""
    return run_node(RangeAdapter, NODE_NAME, args, before_destroy=RangeAdapter.log_counts)


if __name__ == '__main__':
    sys.exit(main())
