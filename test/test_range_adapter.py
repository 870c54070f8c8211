"""
Tests of the ``range_adapter`` node: the ROS-free path checks, and real node processes over DDS.

The DDS tests start ``python -m formation_keeper.nodes.range_adapter`` as a child process in a
namespace of this process's own, publish a driver's messages from this test's node and receive
``range/<name>`` and ``/diagnostics``. Discovery stays on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of these tests' own
(``FK_TEST_DOMAIN_ID_RANGE_ADAPTER``, else the first free of 61, 64, 67).

A real array message type: the session fixture :func:`uwb_msgs` builds, in a temporary colcon
workspace against the PyPI wheels, a message package shaped like nlink_parser's
``LinktrackNodeframe2`` (a header and ``nodes[]`` of ``uint8 id, float32 dis``); it is skipped,
saying why, only when the build tools are missing. ``visualization_msgs/MarkerArray`` stands in
for a driver's array where a type that is installed anyway is enough.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Iterator
import ctypes
import importlib
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from types import ModuleType, SimpleNamespace
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from ros_util import node_environment, NodeProcess, pick_test_domain, Spinner
from sensor_msgs.msg import Range
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from formation_keeper.core.config import load_params_file
from formation_keeper.core.errors import ConfigError
from formation_keeper.nodes import range_mapping
from formation_keeper.nodes.range_adapter import _fields_of, RANGE_ADAPTER_PARAMETERS
from formation_keeper.nodes.range_mapping import (
    FieldType,
    parse_type,
    RangeMapping,
    resolve_path,
    split_path,
)

DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_RANGE_ADAPTER')
ROOT = Path(__file__).resolve().parents[1]
NAMESPACE = f'/fk_ra_{os.getpid()}'
TIMEOUT = 45.0
DEFAULTS = {spec.name: spec.default for spec in RANGE_ADAPTER_PARAMETERS}

# ------------------------------------------------------------------ paths, ROS-free part
# A field table in the form of get_fields_and_field_types(), as fields_of answers it.
TABLES: dict[str, dict[str, str]] = {
    'uwb/msg/Frame': {'header': 'std_msgs/Header', 'role': 'uint8',
                      'pos_3d': 'float[3]', 'nodes': 'sequence<uwb/Node>',
                      'few': 'sequence<uwb/Node, 4>', 'ranges': 'sequence<float>'},
    'uwb/msg/Node': {'id': 'uint8', 'dis': 'float', 'sn': 'string<6>', 'tag_sn': 'string',
                     'quality': 'uwb/Quality', 'raw': 'octet', 'ok': 'boolean',
                     'mm': 'int32'},
    'uwb/msg/Quality': {'variance': 'double', 'rssi': 'float'},
    'std_msgs/msg/Header': {'stamp': 'builtin_interfaces/Time', 'frame_id': 'string'},
    'builtin_interfaces/msg/Time': {'sec': 'int32', 'nanosec': 'uint32'},
}


def _table(msg_type: str) -> dict[str, str]:
    return TABLES[msg_type]


@pytest.mark.parametrize(('text', 'expected'), [
    ('float', FieldType('float')),
    ('string<6>', FieldType('string')),
    ('std_msgs/Header', FieldType('std_msgs/msg/Header')),
    ('sequence<uwb/Node>', FieldType('uwb/msg/Node', True)),
    ('sequence<uwb/Node, 4>', FieldType('uwb/msg/Node', True)),
    ('float[3]', FieldType('float', True)),
    ('uwb/Node[2]', FieldType('uwb/msg/Node', True)),
    ('sequence<string<5>>', FieldType('string', True)),
])
def test_parse_type(text: str, expected: FieldType) -> None:
    assert parse_type(text) == expected


def test_resolve_path_through_nested_types_and_to_an_array() -> None:
    def resolve(path: str, allow_array: bool = False) -> FieldType:
        return resolve_path('uwb/msg/Frame', split_path(path, 'p'), _table, 'p', allow_array)

    assert resolve('nodes', allow_array=True) == FieldType('uwb/msg/Node', True)
    assert resolve('few', allow_array=True) == FieldType('uwb/msg/Node', True)
    assert resolve('header.stamp.sec') == FieldType('int32')
    assert resolve_path('uwb/msg/Node', ('quality', 'variance'), _table, 'p') == \
        FieldType('double')


@pytest.mark.parametrize(('path', 'fragment'), [
    ('nodes.id', 'a path cannot go through an array'),
    ('nodes', 'a path cannot go through an array'),       # an array, but not array_field
    ('role.x', "'role' of uwb/msg/Frame is a uint8, which has no field 'x'"),
    ('header.stampp', "has no field 'header.stampp': std_msgs/msg/Header has stamp, frame_id"),
    ('nodes..id', 'is not a dotted path of field names'),
    ('.nodes', 'is not a dotted path of field names'),
    ('nodes[0]', 'is not a dotted path of field names'),
])
def test_resolve_path_refuses_naming_the_parameter(path: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match='parameter .range_field.') as info:
        resolve_path('uwb/msg/Frame', split_path(path, 'range_field'), _table, 'range_field')
    assert fragment in str(info.value)


def _params(**overrides: Any) -> dict[str, Any]:
    """The adapter's parameters for uwb/msg/Frame with ids 3, 7, overridden."""
    values = dict(DEFAULTS, input_type='uwb/msg/Frame', array_field='nodes', id_field='id',
                  range_field='dis', ids=['3', '7'], names=['n3', 'n7'])
    values.update(overrides)
    return values


@pytest.mark.parametrize(('overrides', 'parameter', 'fragment'), [
    ({'array_field': 'pos_3d'}, 'array_field', 'an array of float, not an array of messages'),
    ({'array_field': 'role'}, 'array_field', 'a uint8, not an array of messages'),
    ({'array_field': 'nodes.id'}, 'array_field', 'a path cannot go through an array'),
    ({'array_field': 'nodez'}, 'array_field', "has no field 'nodez'"),
    ({'range_field': ''}, 'range_field', 'is required'),
    ({'range_field': 'sn'}, 'range_field', 'is a string, not a number'),
    ({'range_field': 'quality'}, 'range_field', 'is a uwb/msg/Quality, not a number'),
    ({'id_field': ''}, 'id_field', 'is required with array_field'),
    ({'id_field': 'dis'}, 'id_field', 'not an integer or a string'),
    ({'variance_field': 'quality.snr'}, 'variance_field', "has no field 'quality.snr'"),
    ({'filter_field': 'ok'}, 'filter_field', 'not an integer or a string'),
    ({'stamp_field': 'role'}, 'stamp_field', 'not a std_msgs/msg/Header'),
    ({'ids': ['3']}, 'ids', '1 ids for 2 names'),
    ({'ids': ['3', '3']}, 'ids', 'unique'),
    ({'names': ['n3', 'n3']}, 'names', 'unique'),
    ({'names': ['n3', '7th']}, 'names', 'not a valid topic name token'),
    ({'names': ['n3', 'a/b']}, 'names', 'not a valid topic name token'),
    ({'names': [], 'ids': []}, 'names', 'at least one'),
    ({'range_scale': 0.0}, 'range_scale', 'positive finite'),
    ({'range_scale': -1.0}, 'range_scale', 'positive finite'),
    ({'range_scale': math.nan}, 'range_scale', 'positive finite'),
    ({'range_scale': math.inf}, 'range_scale', 'positive finite'),
    ({'variance': -1.0}, 'variance', 'finite variance >= 0'),
    ({'array_field': '', 'id_field': '', 'range_field': 'role'}, 'ids', 'must be empty'),
    ({'array_field': '', 'id_field': '', 'range_field': 'role', 'ids': []}, 'names',
     'exactly one name'),
])
def test_mapping_refuses_bad_parameters(overrides: dict[str, Any], parameter: str,
                                        fragment: str) -> None:
    with pytest.raises(ConfigError, match=f"parameter '{parameter}'") as info:
        RangeMapping.from_params(_params(**overrides), _table)
    assert fragment in str(info.value)


def _node(**fields: Any) -> SimpleNamespace:
    values: dict[str, Any] = {'id': 0, 'dis': 0.0, 'sn': '', 'tag_sn': 'T1', 'raw': b'\x00',
                              'ok': False, 'mm': 0,
                              'quality': SimpleNamespace(variance=0.0, rssi=0.0)}
    return SimpleNamespace(**{**values, **fields})


def _frame(*nodes: SimpleNamespace, sec: int = 0, nanosec: int = 0) -> SimpleNamespace:
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id='tag')
    return SimpleNamespace(header=header, nodes=list(nodes))


def test_readings_scale_map_and_count() -> None:
    mapping = RangeMapping.from_params(_params(range_field='mm', range_scale=0.001,
                                               variance_field='quality.variance'), _table)
    frame = _frame(_node(id=3, mm=1500, quality=SimpleNamespace(variance=400.0)),
                   _node(id=5, mm=2000), _node(id=7, mm=-3), _node(id=3, mm=2500),
                   _node(id=9, mm=1))
    out = mapping.readings(frame)
    assert [(r.name, r.range) for r in out.ranges] == [('n3', 1.5), ('n3', 2.5)]
    assert out.ranges[0].variance == pytest.approx(400.0e-6)
    assert (out.entries, out.unknown_ids, out.invalid) == (5, ['5', '9'], 1)
    assert mapping.readings(_frame()).entries == 0
    for bad in (math.nan, math.inf, -math.inf, -0.5):
        assert mapping.readings(_frame(_node(id=7, mm=bad))).invalid == 1
    # A variance that is not finite, negative or beyond float32 becomes 0 (unknown).
    for variance in (math.nan, -1.0, 1e50):     # 1e50 mm^2 = 1e44 m^2
        weird = mapping.readings(_frame(_node(id=7, mm=10, quality=SimpleNamespace(
            variance=variance))))
        assert [(r.name, r.variance) for r in weird.ranges] == [('n7', 0.0)]


def test_readings_never_raise_on_bad_data() -> None:
    mapping = RangeMapping.from_params(_params(), _table)
    assert mapping.readings(SimpleNamespace()).unreadable == 1         # no array at all
    broken = _frame(SimpleNamespace(id=3), _node(id=3, dis='x'), _node(id=3, dis=None),
                    _node(id=7, dis=2.0))
    out = mapping.readings(broken)
    assert out.unreadable == 3
    assert [(r.name, r.range) for r in out.ranges] == [('n7', 2.0)]
    assert mapping.stamp_of(SimpleNamespace(header=None)) is None


def test_readings_ids_of_other_types_and_the_filter() -> None:
    by_sn = RangeMapping.from_params(_params(id_field='sn', ids=['0A1B2C', '7'],
                                             filter_field='tag_sn', filter_value='T1'),
                                     _table)
    out = by_sn.readings(_frame(_node(sn='0A1B2C', dis=1.0), _node(sn='0A1B2C', dis=2.0,
                                                                    tag_sn='T2')))
    assert [(r.name, r.range) for r in out.ranges] == [('n3', 1.0)]
    assert out.filtered == 1
    by_octet = RangeMapping.from_params(_params(id_field='raw'), _table)
    assert [r.name for r in by_octet.readings(_frame(_node(raw=b'\x07', dis=1.0))).ranges] \
        == ['n7']


def test_stamp_from_the_header_or_a_named_path() -> None:
    mapping = RangeMapping.from_params(_params(), _table)
    assert mapping.stamp == ('header',) and mapping.stamp_is_header
    assert mapping.stamp_of(_frame(sec=12, nanosec=34)) == (12, 34)
    assert mapping.stamp_of(_frame()) is None                          # zero: receipt time
    by_time = RangeMapping.from_params(_params(stamp_field='header.stamp'), _table)
    assert not by_time.stamp_is_header
    assert by_time.stamp_of(_frame(sec=1, nanosec=0)) == (1, 0)
    no_header = RangeMapping.from_params(
        _params(input_type='uwb/msg/Node', array_field='', id_field='', ids=[], names=['solo']),
        _table)
    assert no_header.stamp == ()
    assert no_header.readings(_node(dis=4.0)).ranges[0].name == 'solo'


def test_real_message_tables_marker_array() -> None:
    """The field tables of generated classes: MarkerArray as a stand-in for a driver's array."""
    mapping = RangeMapping.from_params(dict(
        DEFAULTS, input_type='visualization_msgs/msg/MarkerArray', array_field='markers',
        id_field='id', range_field='scale.x', ids=['1', '2'], names=['a', 'b']), _fields_of)
    assert mapping.stamp == ()                  # MarkerArray has no header of its own
    marker = Marker(id=2)
    marker.scale.x = 3.5
    out = mapping.readings(MarkerArray(markers=[marker, Marker(id=4)]))
    assert [(r.name, r.range) for r in out.ranges] == [('b', 3.5)]
    assert out.unknown_ids == ['4']
    with pytest.raises(ConfigError, match="parameter 'range_field'.*has x, y, z"):
        RangeMapping.from_params(dict(
            DEFAULTS, input_type='visualization_msgs/msg/MarkerArray', array_field='markers',
            id_field='id', range_field='scale.w', ids=['1'], names=['a']), _fields_of)


# The message shapes of four UWB drivers, transcribed from their .msg files as
# get_fields_and_field_types() would give them, and the README's parameter sets for them
# ("Connecting your UWB driver"). Only the mapping is tested: none of these drivers is here.
DRIVER_TABLES: dict[str, dict[str, str]] = {
    'nlink_parser/msg/LinktrackNodeframe2': {
        'header': 'std_msgs/Header', 'unix_timestamp': 'int64', 'role': 'uint8',
        'id': 'uint8', 'local_time': 'uint32', 'system_time': 'uint32', 'voltage': 'float',
        'pos_3d': 'float[3]', 'eop_3d': 'float[3]', 'vel_3d': 'float[3]',
        'angle_3d': 'float[3]', 'quaternion': 'float[4]', 'imu_gyro_3d': 'float[3]',
        'imu_acc_3d': 'float[3]', 'nodes': 'sequence<nlink_parser/LinktrackNode2>'},
    'nlink_parser/msg/LinktrackNode2': {'role': 'uint8', 'id': 'uint8', 'dis': 'float',
                                        'fp_rssi': 'float', 'rx_rssi': 'float'},
    'eliko_messages/msg/DistancesList': {
        'header': 'std_msgs/Header',
        'anchor_distances': 'sequence<eliko_messages/Distances>'},
    'eliko_messages/msg/Distances': {'anchor_sn': 'string', 'tag_sn': 'string',
                                     'distance': 'float'},
    'dwm1001_ros/msg/UWBMeas': {'measurements': 'sequence<dwm1001_ros/Anchor>'},
    'dwm1001_ros/msg/Anchor': {'id': 'string', 'location': 'geometry_msgs/Point',
                               'dist': 'double'},
    'geometry_msgs/msg/Point': {'x': 'double', 'y': 'double', 'z': 'double'},
    'mrs_msgs/msg/RangeWithCovarianceIdentified': {
        'id': 'uint64', 'range': 'sensor_msgs/Range', 'variance': 'double',
        'power_a': 'double', 'power_b': 'double'},
    'sensor_msgs/msg/Range': {'header': 'std_msgs/Header', 'radiation_type': 'uint8',
                              'field_of_view': 'float', 'min_range': 'float',
                              'max_range': 'float', 'range': 'float', 'variance': 'float'},
    **{k: v for k, v in TABLES.items() if k.startswith(('std_msgs', 'builtin'))},
}
DRIVERS: dict[str, dict[str, Any]] = {
    'nlink': {'input_type': 'nlink_parser/msg/LinktrackNodeframe2', 'array_field': 'nodes',
              'id_field': 'id', 'range_field': 'dis', 'ids': ['1', '2', '3'],
              'names': ['n1', 'n2', 'n3']},
    'eliko': {'input_type': 'eliko_messages/msg/DistancesList',
              'array_field': 'anchor_distances', 'id_field': 'anchor_sn',
              'range_field': 'distance', 'range_scale': 0.01, 'filter_field': 'tag_sn',
              'filter_value': '0A1B2C', 'ids': ['0F0001', '0F0002'], 'names': ['n1', 'n2']},
    'dwm1001': {'input_type': 'dwm1001_ros/msg/UWBMeas', 'array_field': 'measurements',
                'id_field': 'id', 'range_field': 'dist', 'ids': ['1151', '0C2A'],
                'names': ['n1', 'n2']},
    'mrs': {'input_type': 'mrs_msgs/msg/RangeWithCovarianceIdentified', 'id_field': 'id',
            'range_field': 'range.range', 'variance_field': 'variance',
            'stamp_field': 'range.header', 'ids': ['4', '5'], 'names': ['n1', 'n2']},
}


def _ns(**fields: Any) -> SimpleNamespace:
    return SimpleNamespace(**fields)


def test_driver_parameter_sets_map_their_message_shapes() -> None:
    header = _ns(stamp=_ns(sec=5, nanosec=6), frame_id='uwb')
    samples = {
        'nlink': _ns(header=header, nodes=[_ns(id=2, dis=3.5), _ns(id=9, dis=1.0)]),
        'eliko': _ns(header=header, anchor_distances=[
            _ns(anchor_sn='0F0002', tag_sn='0A1B2C', distance=350.0),
            _ns(anchor_sn='0F0001', tag_sn='0D0D0D', distance=100.0)]),
        'dwm1001': _ns(measurements=[_ns(id='0C2A', dist=3.5)]),
        'mrs': _ns(id=5, range=_ns(header=header, range=3.5), variance=0.04),
    }
    for driver, params in DRIVERS.items():
        mapping = RangeMapping.from_params(dict(DEFAULTS, **params), DRIVER_TABLES.__getitem__)
        out = mapping.readings(samples[driver])
        assert [(r.name, r.range) for r in out.ranges] == [('n2', pytest.approx(3.5))], driver
        assert mapping.stamp_of(samples[driver]) == (None if driver == 'dwm1001' else (5, 6))
        assert out.ranges[0].variance == (0.04 if driver == 'mrs' else 0.0)
    assert out.filtered == 0 and RangeMapping.from_params(
        dict(DEFAULTS, **DRIVERS['eliko']), DRIVER_TABLES.__getitem__).readings(
        samples['eliko']).filtered == 1                 # the other tag's range is left out


def test_example_config_is_the_nlink_parameter_set() -> None:
    example = load_params_file(ROOT / 'config' / 'range_adapter_nlink.yaml')['range_adapter']
    assert set(example) <= set(DEFAULTS)
    assert {k: example[k] for k in DRIVERS['nlink']} == DRIVERS['nlink']
    RangeMapping.from_params(dict(DEFAULTS, **example), DRIVER_TABLES.__getitem__)


def test_range_mapping_imports_no_ros() -> None:
    """The pure part stays ROS-free (the node module is its only rclpy user)."""
    tree = ast.parse(Path(range_mapping.__file__).read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module or '' for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom)}
    assert imported <= {'__future__', 'dataclasses', 'math', 're', 'typing',
                        'formation_keeper.core.errors'}, imported


# --------------------------------------------------------------------------- processes
class AdapterProcess(NodeProcess):
    """A ``range_adapter`` child process in :data:`NAMESPACE`, with its output in a file."""

    def __init__(self, directory: Path, name: str, params: dict[str, Any],
                 remaps: tuple[str, ...] = (), env: dict[str, str] | None = None) -> None:
        params_file = directory / f'{name}.yaml'
        params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        argv = [sys.executable, '-m', 'formation_keeper.nodes.range_adapter', '--ros-args',
                '-r', f'__node:={name}', '-r', f'__ns:={NAMESPACE}']
        for remap in remaps:
            argv += ['-r', remap]
        argv += ['--params-file', str(params_file)]
        self.name = name
        super().__init__(argv, directory / f'{name}.log', env or node_environment(DOMAIN_ID))


@pytest.fixture
def start_adapter(tmp_path: Path) -> Iterator[Callable[..., AdapterProcess]]:
    started: list[AdapterProcess] = []

    def start(name: str, params: dict[str, Any], **kwargs: Any) -> AdapterProcess:
        adapter = AdapterProcess(tmp_path, name, params, **kwargs)
        started.append(adapter)
        return adapter

    yield start
    for adapter in started:
        adapter.stop(signal.SIGKILL)


class Driver(Spinner):
    """This test's node: plays the UWB driver and listens to the adapter's outputs."""

    def __init__(self, context: Context) -> None:
        self.node = Node(f'fk_ra_driver_{os.getpid()}', namespace=NAMESPACE, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.ranges: dict[str, list[Range]] = {}
        self.status: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      10)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.status[status.name] = {kv.key: kv.value for kv in status.values}

    def listen(self, *topics: str) -> None:
        """Record the Range messages of ``topics`` (relative to the namespace)."""
        for topic in topics:
            self.ranges[topic] = []
            self.node.create_subscription(Range, topic, self.ranges[topic].append,
                                          qos_profile_sensor_data)

    def counts(self, adapter: AdapterProcess) -> dict[str, str]:
        """The latest diagnostic values of ``adapter``."""
        return self.status.get(f'{adapter.name}: range adapter', {})

    def publish_until(self, publisher: Any, message: Any, done: Callable[[], bool],
                      adapter: AdapterProcess) -> None:
        """Publish ``message`` every 0.1 s until ``done()`` (best effort: a copy may be lost)."""
        end = time.monotonic() + TIMEOUT
        while time.monotonic() < end and adapter.alive():
            publisher.publish(message)
            if self.spin_until(done, 0.1):
                return
        assert done(), f'timed out:\n{adapter.output()}'

    def close(self) -> None:
        """Destroy the node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def driver() -> Iterator[Driver]:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = Context()
    rclpy.init(args=[], context=context, domain_id=DOMAIN_ID)
    node = Driver(context)
    try:
        yield node
    finally:
        node.close()
        rclpy.try_shutdown(context=context)


def _seconds(stamp: Time) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def _marker(ident: int, value: float, variance: float = 0.0) -> Marker:
    marker = Marker(id=ident)
    marker.scale.x = value
    marker.scale.y = variance
    return marker


@pytest.mark.ros
def test_array_of_peers_to_one_range_per_name(
        driver: Driver, start_adapter: Callable[..., AdapterProcess]) -> None:
    """MarkerArray as a driver's array: ids mapped, millimetres scaled, stamps, counts."""
    adapter = start_adapter('ra_markers', dict(
        DEFAULTS, input_topic='uwb/peers', input_type='visualization_msgs/msg/MarkerArray',
        array_field='markers', id_field='id', range_field='scale.x', variance_field='scale.y',
        ids=['1', '2'], names=['alpha', 'beta'], range_scale=0.001, frame_id='uwb_tag'))
    driver.listen('range/alpha', 'range/beta')
    publisher = driver.node.create_publisher(MarkerArray, 'uwb/peers', 10)
    peers = MarkerArray(markers=[_marker(1, 1500.0, 400.0), _marker(2, 2750.0),
                                 _marker(9, 1000.0), _marker(1, -5.0),
                                 _marker(2, math.nan)])
    for marker in peers.markers:
        marker.header.stamp = Time(sec=1234, nanosec=5678)   # entries' stamps are not used
    driver.publish_until(publisher, peers, lambda: all(driver.ranges.values()), adapter)

    alpha, beta = driver.ranges['range/alpha'][0], driver.ranges['range/beta'][0]
    assert (alpha.range, beta.range) == (1.5, 2.75)
    assert alpha.variance == pytest.approx(400e-6, rel=1e-6) and beta.variance == 0.0
    assert (alpha.min_range, alpha.max_range) == (0.0, 1000.0)
    assert (alpha.radiation_type, alpha.field_of_view) == (Range.ULTRASOUND, 0.0)
    assert alpha.header.frame_id == 'uwb_tag'
    # MarkerArray has no header: the stamp is the adapter's receipt time.
    assert abs(_seconds(alpha.header.stamp) - time.time()) < 30.0

    def counted() -> dict[str, str]:
        return driver.counts(adapter)

    assert driver.spin_until(lambda: int(counted().get('messages', 0)) >= 1, TIMEOUT), \
        adapter.output()
    counts = counted()
    messages = int(counts['messages'])
    # Each message: alpha and beta published, id 9 unknown, -5 and NaN dropped.
    assert int(counts['unknown ids']) == messages
    assert int(counts['invalid ranges']) == 2 * messages
    assert int(counts['published']) == 2 * messages
    assert int(counts['published alpha']) == messages
    assert counts['unknown ids seen'] == '9'
    assert counts['input_topic'] == f'{NAMESPACE}/uwb/peers'

    empty_before = int(counts['empty arrays'])
    driver.publish_until(publisher, MarkerArray(),
                         lambda: int(counted().get('empty arrays', 0)) > empty_before, adapter)
    assert adapter.alive()
    assert adapter.stop() == 0, adapter.output()
    output = adapter.output()
    assert 'unknown ids (not in ids): 9 (' in output
    assert f'{NAMESPACE}/uwb/peers: messages ' in output
    assert 'Traceback' not in output


@pytest.mark.ros
def test_single_range_message_stamp_remap_and_bounds(
        driver: Driver, start_adapter: Callable[..., AdapterProcess]) -> None:
    """sensor_msgs/Range in (the one-range form): header stamp kept, output remapped."""
    adapter = start_adapter('ra_single', dict(
        DEFAULTS, input_topic='driver/range', input_type='sensor_msgs/msg/Range',
        range_field='range', variance_field='variance', names=['solo'], max_range=4.0),
        remaps=('range/solo:=uwb_solo',))
    driver.listen('uwb_solo')
    received = driver.ranges['uwb_solo']
    publisher = driver.node.create_publisher(Range, 'driver/range', qos_profile_sensor_data)
    source = Range(range=2.5, variance=0.01)
    source.header.stamp = Time(sec=1_700_000_000, nanosec=123_456_789)
    source.header.frame_id = 'tag0'
    driver.publish_until(publisher, source, lambda: bool(received), adapter)
    first = received[0]
    assert first.range == 2.5
    assert first.variance == pytest.approx(0.01)
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert first.header.frame_id == 'tag0'            # frame_id empty: the input's
    assert (first.min_range, first.max_range) == (0.0, 4.0)

    far = Range(range=5.0)                              # zero stamp: receipt time
    before = time.time()
    driver.publish_until(publisher, far, lambda: math.isinf(received[-1].range), adapter)
    assert received[-1].range == math.inf               # above max_range: REP 117 +Inf
    assert _seconds(received[-1].header.stamp) >= before - 1.0
    assert driver.spin_until(lambda: int(driver.counts(adapter).get('out of bounds', 0)) >= 1,
                             TIMEOUT)
    assert int(driver.counts(adapter)['receipt stamps']) >= 1
    assert adapter.stop() == 0, adapter.output()


@pytest.mark.parametrize(('params', 'parameter', 'fragment'), [
    ({'input_type': 'visualization_msgs/msg/MarkerArray', 'array_field': 'markers',
      'id_field': 'id', 'range_field': 'scale.q', 'ids': ['1'], 'names': ['a']},
     'range_field', "visualization_msgs/msg/Marker has no field 'scale.q'"),
    ({'input_type': 'nlink_parser/msg/LinktrackNodeframe2', 'array_field': 'nodes',
      'id_field': 'id', 'range_field': 'dis', 'ids': ['1'], 'names': ['a']},
     'input_type', 'nlink_parser/msg/LinktrackNodeframe2 is not available'),
    ({'input_type': 'visualization_msgs/msg/MarkerArray', 'array_field': 'markers',
      'id_field': 'id', 'range_field': 'scale.x', 'ids': ['1', '2'], 'names': ['a']},
     'ids', '2 ids for 1 names'),
    ({'input_type': 'sensor_msgs/msg/Range', 'range_field': 'range', 'names': ['a'],
      'range_scale': -1.0}, 'range_scale', 'positive finite'),
])
@pytest.mark.ros
def test_bad_parameters_exit_2_naming_the_parameter(
        start_adapter: Callable[..., AdapterProcess], params: dict[str, Any], parameter: str,
        fragment: str) -> None:
    adapter = start_adapter('ra_bad', dict(DEFAULTS, input_topic='uwb', **params))
    code = adapter.process.wait(TIMEOUT)
    output = adapter.output()
    assert code == 2, output
    assert f"parameter '{parameter}'" in output and fragment in output, output
    assert 'Traceback' not in output
    assert len(output.strip().splitlines()) == 1, output


# ------------------------------------------------- a real array type, built with colcon
MSG_PACKAGE = 'fk_test_uwb_msgs'
PACKAGE_XML = f"""<?xml version="1.0"?>
<package format="3">
  <name>{MSG_PACKAGE}</name>
  <version>0.0.1</version>
  <description>Test messages shaped like nlink_parser's LinktrackNodeframe2.</description>
  <maintainer email="maintainers@formation-keeper.org">formation_keeper</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
"""
# The wheels' exported targets name the include directory of the Python they were built with
# (/opt/python/...): replaced by this one's.
CMAKE_LISTS = f"""cmake_minimum_required(VERSION 3.8)
project({MSG_PACKAGE})
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(Python3 REQUIRED COMPONENTS Development)
foreach(pkg builtin_interfaces std_msgs)
  set(target ${{pkg}}::${{pkg}}__rosidl_generator_py)
  if(TARGET ${{target}})
    get_target_property(dirs ${{target}} INTERFACE_INCLUDE_DIRECTORIES)
    list(FILTER dirs EXCLUDE REGEX "^/opt/python/")
    list(APPEND dirs ${{Python3_INCLUDE_DIRS}})
    set_target_properties(${{target}} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${{dirs}}")
  endif()
endforeach()
rosidl_generate_interfaces(${{PROJECT_NAME}} msg/Node.msg msg/Nodeframe.msg
                           DEPENDENCIES std_msgs)
ament_package()
"""
MESSAGES = {
    'Node.msg': 'uint8 role\nuint8 id\nfloat32 dis\nfloat32 fp_rssi\nfloat32 rx_rssi\n',
    'Nodeframe.msg': 'std_msgs/Header header\nuint8 role\nuint8 id\nfloat32[3] pos_3d\n'
                     'Node[] nodes\n',
}
# The package's C libraries, in the order they need each other.
LIBRARIES = ('generator_c', 'typesupport_fastrtps_c', 'typesupport_introspection_c',
             'typesupport_c', 'generator_py')


def _missing_build_tools() -> list[str]:
    bin_dir = Path(sys.executable).parent
    share = Path(sys.prefix) / 'share'
    checks = {
        'colcon': (bin_dir / 'colcon').exists(),
        'cmake': shutil.which('cmake') is not None,
        'a C and a C++ compiler': bool(shutil.which('cc') and shutil.which('c++')),
        'ament_cmake': (share / 'ament_cmake' / 'cmake').is_dir(),
        'rosidl_default_generators': (share / 'rosidl_default_generators').is_dir(),
    }
    return [what for what, found in checks.items() if not found]


@pytest.fixture(scope='session')
def uwb_msgs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the test message package once per session; return its install prefix."""
    missing = _missing_build_tools()
    if missing:
        pytest.skip(f'cannot build the test message package: {", ".join(missing)} missing '
                    '(pip install -r requirements-test.txt; cmake, cc and c++ on PATH)')
    ws = tmp_path_factory.mktemp('uwb_msgs_ws')
    src = ws / 'src' / MSG_PACKAGE
    (src / 'msg').mkdir(parents=True)
    (src / 'package.xml').write_text(PACKAGE_XML)
    (src / 'CMakeLists.txt').write_text(CMAKE_LISTS)
    for name, text in MESSAGES.items():
        (src / 'msg' / name).write_text(text)
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix,
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ['PATH']]))
    proc = subprocess.run([str(Path(sys.executable).parent / 'colcon'), 'build',
                           '--cmake-args', '-DBUILD_TESTING=OFF'], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=600)
    logs = sorted((ws / 'log').glob(f'latest_build/{MSG_PACKAGE}/std*.log'))
    detail = '\n'.join(p.read_text()[-3000:] for p in logs)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:] + detail
    return ws / 'install' / MSG_PACKAGE


def _site_packages(prefix: Path) -> Path:
    return next(prefix.glob('lib/python*/site-packages'))


def _import_messages(prefix: Path) -> ModuleType:
    """Import the built package's ``msg`` module into this process (no sourced setup)."""
    sys.path.insert(0, str(_site_packages(prefix)))
    # Without LD_LIBRARY_PATH the loader finds the package's libraries only once loaded.
    for library in LIBRARIES:
        ctypes.CDLL(str(prefix / 'lib' / f'lib{MSG_PACKAGE}__rosidl_{library}.so'),
                    mode=ctypes.RTLD_GLOBAL)
    return importlib.import_module(f'{MSG_PACKAGE}.msg')


def _sourced_environment(prefix: Path) -> dict[str, str]:
    """The adapter's environment with the built package on its paths, as setup.bash does."""
    env = node_environment(DOMAIN_ID)
    for var, path in (('AMENT_PREFIX_PATH', prefix), ('PYTHONPATH', _site_packages(prefix)),
                      ('LD_LIBRARY_PATH', prefix / 'lib')):
        env[var] = os.pathsep.join(filter(None, [str(path), env.get(var)]))
    return env


@pytest.mark.ros
def test_nodeframe_shaped_like_linktrack(
        uwb_msgs: Path, driver: Driver, start_adapter: Callable[..., AdapterProcess]) -> None:
    """A built message type like LinktrackNodeframe2: nodes[] with uint8 id and float32 dis."""
    msgs = _import_messages(uwb_msgs)
    adapter = start_adapter('ra_nodeframe', dict(
        DEFAULTS, input_topic='nlink_linktrack_nodeframe2',
        input_type=f'{MSG_PACKAGE}/msg/Nodeframe', array_field='nodes', id_field='id',
        range_field='dis', ids=['3', '7'], names=['n3', 'n7']),
        env=_sourced_environment(uwb_msgs))
    driver.listen('range/n3', 'range/n7')
    publisher = driver.node.create_publisher(msgs.Nodeframe, 'nlink_linktrack_nodeframe2', 10)
    frame = msgs.Nodeframe(nodes=[msgs.Node(id=3, dis=4.5), msgs.Node(id=7, dis=math.inf),
                                  msgs.Node(id=5, dis=1.0)])
    frame.header.stamp = Time(sec=42, nanosec=7)
    frame.header.frame_id = 'linktrack'
    driver.publish_until(publisher, frame, lambda: bool(driver.ranges['range/n3']), adapter)
    n3 = driver.ranges['range/n3'][0]
    assert n3.range == 4.5
    assert (n3.header.stamp.sec, n3.header.stamp.nanosec, n3.header.frame_id) == \
        (42, 7, 'linktrack')
    assert not driver.ranges['range/n7']                # +Inf from the driver: dropped
    frame.nodes[1].dis = 2.25
    driver.publish_until(publisher, frame, lambda: bool(driver.ranges['range/n7']), adapter)
    assert driver.ranges['range/n7'][0].range == 2.25
    assert driver.spin_until(lambda: int(driver.counts(adapter).get('unknown ids', 0)) >= 2,
                             TIMEOUT)
    assert int(driver.counts(adapter)['invalid ranges']) >= 1
    assert adapter.stop() == 0, adapter.output()
