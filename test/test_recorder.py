"""
System tests of the ``recorder`` executable: a real process, a publisher in this process.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of
these tests' own (``FK_TEST_DOMAIN_ID_RECORDER``, else the first free of 83, 86, 89); topic
names carry this process id.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import os
from pathlib import Path
import signal
import sys
import time

from geometry_msgs.msg import Twist
import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from ros_util import node_environment, NodeProcess, pick_test_domain
from rosbags import rosbag2, typesys
from sensor_msgs.msg import Range

from formation_keeper.bag.reader import BagReader
from formation_keeper.bag.salvage import salvage
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.nodes.recorder import Recorder

pytestmark = pytest.mark.ros
DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_RECORDER')
PREFIX = f'/fk_rec_{os.getpid()}'
TYPESTORE = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
DISCOVERY_TIMEOUT = 15.0
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _environment() -> dict[str, str]:
    return node_environment(DOMAIN_ID)


class RecorderProcess(NodeProcess):
    """A ``recorder`` child process with its output in a file."""

    def __init__(self, log: Path, *parameters: str) -> None:
        args = [sys.executable, '-m', 'formation_keeper.nodes.recorder', '--ros-args']
        for parameter in parameters:
            args += ['-p', parameter]
        super().__init__(args, log, _environment())


@pytest.fixture
def start_recorder(tmp_path: Path) -> Iterator[Callable[..., RecorderProcess]]:
    started: list[RecorderProcess] = []

    def start(*parameters: str) -> RecorderProcess:
        recorder = RecorderProcess(tmp_path / f'recorder{len(started)}.log', *parameters)
        started.append(recorder)
        return recorder

    yield start
    for recorder in started:
        recorder.stop(signal.SIGKILL)


@pytest.fixture
def node(monkeypatch: pytest.MonkeyPatch) -> Iterator[Node]:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    test_node = Node(f'fk_test_publisher_{os.getpid()}', context=context)
    yield test_node
    test_node.destroy_node()
    rclpy.shutdown(context=context)


def _wait_for_subscriber(publisher: object, recorder: RecorderProcess) -> None:
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while publisher.get_subscription_count() < 1:  # type: ignore[attr-defined]
        assert recorder.process.poll() is None, recorder.output()
        assert time.monotonic() < deadline, 'recorder did not subscribe:\n' + recorder.output()
        time.sleep(0.05)


def _publish(publisher: object, messages: list[object], rate: float) -> None:
    for message in messages:
        publisher.publish(message)  # type: ignore[attr-defined]
        time.sleep(1.0 / rate)


def _ranges(count: int) -> list[Range]:
    return [Range(radiation_type=Range.INFRARED, min_range=0.25, max_range=10.0,
                  range=float(i)) for i in range(count)]


def _twists(count: int) -> list[Twist]:
    messages = []
    for i in range(count):
        message = Twist()
        message.linear.x = float(i)
        messages.append(message)
    return messages


def test_records_all_topics_including_a_late_one(
        tmp_path: Path, node: Node, start_recorder: Callable[..., RecorderProcess]) -> None:
    bag = tmp_path / 'run'
    range_topic, cmd_topic = f'{PREFIX}/range', f'{PREFIX}/cmd_vel'
    range_pub = node.create_publisher(Range, range_topic, qos_profile_sensor_data)
    recorder = start_recorder(f'bag_path:={bag}', f'exclude_regex:=^(?!{PREFIX}/)',
                              'flush_period:=0.2')
    _wait_for_subscriber(range_pub, recorder)
    _publish(range_pub, _ranges(40), rate=50.0)
    cmd_pub = node.create_publisher(Twist, cmd_topic, LATCHED)  # appears after the start
    _wait_for_subscriber(cmd_pub, recorder)
    _publish(cmd_pub, _twists(30), rate=50.0)
    time.sleep(0.5)

    assert recorder.stop(signal.SIGINT) == 0, recorder.output()

    assert (bag / 'metadata.yaml').is_file()
    expected_hash = {
        topic: str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash)
        for topic in (range_topic, cmd_topic)}
    with rosbag2.Reader(bag) as reader:
        topics = reader.topics
        assert set(topics) == {range_topic, cmd_topic}, 'only the test topics are recorded'
        connections = {c.topic: c for c in reader.connections}
        values: dict[str, list[float]] = {range_topic: [], cmd_topic: []}
        for connection, _, raw in reader.messages():
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            values[connection.topic].append(
                message.range if connection.topic == range_topic else message.linear.x)
    # Every message published after discovery is recorded (best effort: allow 5 % loss).
    assert values[cmd_topic] == [float(i) for i in range(30)]
    assert len(values[range_topic]) >= 38
    assert values[range_topic] == sorted(values[range_topic])
    assert topics[cmd_topic].msgcount == 30
    assert topics[cmd_topic].msgtype == 'geometry_msgs/msg/Twist'
    for topic, connection in connections.items():
        assert connection.digest == expected_hash[topic]
        assert connection.digest.startswith('RIHS01_')
    [range_qos] = connections[range_topic].ext.offered_qos_profiles
    assert range_qos.reliability.name == 'BEST_EFFORT'
    [cmd_qos] = connections[cmd_topic].ext.offered_qos_profiles
    assert (cmd_qos.reliability.name, cmd_qos.durability.name) == ('RELIABLE',
                                                                   'TRANSIENT_LOCAL')
    output = recorder.output()
    assert f'{cmd_topic}: received 30, written 30, dropped 0' in output
    assert 'Traceback' not in output


def test_sigkill_then_salvage_recovers_all_but_the_last_second(
        tmp_path: Path, node: Node, start_recorder: Callable[..., RecorderProcess]) -> None:
    bag = tmp_path / 'killed'
    topic = f'{PREFIX}/uwb'
    rate = 100.0
    publisher = node.create_publisher(Range, topic, RELIABLE)
    recorder = start_recorder(f'bag_path:={bag}', f'topics:=[{topic}]', 'flush_period:=0.2',
                              'chunk_size:=8192')
    _wait_for_subscriber(publisher, recorder)
    published = _ranges(300)
    _publish(publisher, published, rate=rate)

    recorder.stop(signal.SIGKILL)

    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(FormationKeeperError, match='salvage'):
        BagReader(bag)
    report = salvage(bag)
    assert report.metadata_path == bag / 'metadata.yaml'
    assert report.messages_recovered >= len(published) - rate * 1.0, report.summary()
    with rosbag2.Reader(bag) as reader:
        assert reader.message_count == report.messages_recovered
        values = [TYPESTORE.deserialize_cdr(raw, c.msgtype).range
                  for c, _, raw in reader.messages()]
    assert values == [float(i) for i in range(len(values))]


def _wait_until_recording(recorder: RecorderProcess) -> None:
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while 'recording' not in recorder.output():
        assert time.monotonic() < deadline and recorder.process.poll() is None
        time.sleep(0.05)


def test_sigterm_closes_the_bag(
        tmp_path: Path, start_recorder: Callable[..., RecorderProcess]) -> None:
    bag = tmp_path / 'term'
    recorder = start_recorder(f'bag_path:={bag}', f'topics:=[{PREFIX}/nothing]')
    _wait_until_recording(recorder)
    assert recorder.stop(signal.SIGTERM) == 0, recorder.output()
    assert (bag / 'metadata.yaml').is_file()
    assert BagReader(bag).message_count == 0


@pytest.mark.parametrize(('parameters', 'named'), [
    (('bag_path:={existing}',), 'bag_path'),
    ((), 'bag_path'),
    (('bag_path:={new}', 'chunk_size:=0'), 'chunk_size'),
    (('bag_path:={new}', 'flush_period:=1'), 'flush_period'),
    (('bag_path:={new}', 'exclude_regex:=(unclosed'), 'exclude_regex'),
])
def test_bad_parameters_exit_2_naming_the_parameter(
        tmp_path: Path, start_recorder: Callable[..., RecorderProcess],
        parameters: tuple[str, ...], named: str) -> None:
    existing = tmp_path / 'existing'
    existing.mkdir()
    (existing / 'keep.txt').write_text('precious')
    recorder = start_recorder(*(p.format(existing=existing, new=tmp_path / 'new')
                                for p in parameters))
    code = recorder.process.wait(30)
    output = recorder.output()
    assert code == 2, output
    assert f"parameter '{named}'" in output
    assert 'Traceback' not in output
    assert (existing / 'keep.txt').read_text() == 'precious'
    assert not (tmp_path / 'new').exists()


def test_unknown_parameter_is_warned_about_and_ignored(
        tmp_path: Path, start_recorder: Callable[..., RecorderProcess]) -> None:
    bag = tmp_path / 'typo'
    recorder = start_recorder(f'bag_path:={bag}', f'topics:=[{PREFIX}/nothing]',
                              'flush_perod:=0.2')
    _wait_until_recording(recorder)
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()
    assert "ignoring unknown parameter 'flush_perod'" in recorder.output()
    assert (bag / 'metadata.yaml').is_file()


def test_destroy_closes_the_bag_after_the_context_is_shut_down(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """run_node skips before_destroy without a context; destroy_node still closes the bag."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    bag = tmp_path / 'shut'
    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        recorder = Recorder(context=context, parameter_overrides=[
            Parameter('bag_path', value=str(bag)),
            Parameter('topics', value=[f'{PREFIX}/nothing'])])
    finally:
        rclpy.shutdown(context=context)
    assert not (bag / 'metadata.yaml').exists()
    recorder.destroy_node()
    assert (bag / 'metadata.yaml').is_file()
    assert BagReader(bag).message_count == 0
