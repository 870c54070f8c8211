"""Round trips of the rosbag2-layout MCAP writer, reader and salvage, in ``tmp_path``."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

from geometry_msgs.msg import PoseStamped, Twist
from mcap.reader import make_reader
import pytest
from rclpy.serialization import serialize_message
from rosbags import rosbag2, typesys
from sensor_msgs.msg import Range
import yaml

from formation_keeper.bag.msgdefs import find_message_definition
from formation_keeper.bag.qos import (
    dump_qos_profiles,
    DURATION_INFINITE,
    load_qos_profiles,
    QosDuration,
    QosProfile,
)
from formation_keeper.bag.reader import BagReader
from formation_keeper.bag.salvage import salvage
from formation_keeper.bag.writer import BagWriter
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.ros_messages import deserialize

TYPESTORE = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)

SENSOR_QOS = QosProfile(history='keep_last', depth=5, reliability='best_effort')
LATCHED_QOS = QosProfile(history='unknown', depth=0, durability='transient_local',
                         deadline=DURATION_INFINITE, lifespan=DURATION_INFINITE,
                         liveliness='automatic', liveliness_lease_duration=DURATION_INFINITE)
RANGE_HASH = 'RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a'
T0 = 1_700_000_000_000_000_000


def _range(value: float) -> Range:
    msg = Range(radiation_type=Range.INFRARED, min_range=0.25, max_range=10.0, range=value)
    msg.header.frame_id = 'uwb'
    msg.header.stamp.sec = 17
    return msg


def _twist(value: float) -> Twist:
    msg = Twist()
    msg.linear.x = value
    msg.angular.z = -value
    return msg


def _pose(value: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = 'map'
    msg.pose.position.x = value
    msg.pose.orientation.w = 1.0
    return msg


def _write_sample_bag(path: Path, **options: object) -> dict[str, list[tuple[int, object]]]:
    """Write three topics; return the messages written per topic with their log times."""
    written: dict[str, list[tuple[int, object]]] = {'/range': [], '/cmd_vel': [], '/pose': []}
    with BagWriter(path, **options) as bag:
        bag.add_topic('/range', 'sensor_msgs/msg/Range', offered_qos_profiles=[SENSOR_QOS],
                      type_description_hash=RANGE_HASH)
        bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist',
                      offered_qos_profiles=[QosProfile(), QosProfile(depth=1)])
        bag.add_topic('/pose', 'geometry_msgs/msg/PoseStamped',
                      offered_qos_profiles=dump_qos_profiles([LATCHED_QOS]))
        for i in range(30):
            t = T0 + i * 10_000_000
            topic, msg = [('/range', _range(0.5 + i)), ('/cmd_vel', _twist(0.1 * i)),
                          ('/pose', _pose(float(i)))][i % 3]
            bag.write(topic, serialize_message(msg), log_time_ns=t, publish_time_ns=t - 1000)
            written[topic].append((t, msg))
    return written


def test_rosbags_reads_what_bag_writer_wrote(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    written = _write_sample_bag(bag)
    with rosbag2.Reader(bag) as reader:
        assert reader.message_count == 30
        assert reader.ros_distro == 'jazzy'
        topics = reader.topics
        assert {name: info.msgtype for name, info in topics.items()} == {
            '/range': 'sensor_msgs/msg/Range', '/cmd_vel': 'geometry_msgs/msg/Twist',
            '/pose': 'geometry_msgs/msg/PoseStamped'}
        assert {name: info.msgcount for name, info in topics.items()} == {
            '/range': 10, '/cmd_vel': 10, '/pose': 10}
        connections = {c.topic: c for c in reader.connections}
        assert connections['/range'].digest == RANGE_HASH
        range_qos = connections['/range'].ext.offered_qos_profiles
        assert [q.reliability.name for q in range_qos] == ['BEST_EFFORT']
        assert [q.depth for q in range_qos] == [5]
        assert len(connections['/cmd_vel'].ext.offered_qos_profiles) == 2
        pose_qos = connections['/pose'].ext.offered_qos_profiles[0]
        assert pose_qos.durability.name == 'TRANSIENT_LOCAL'
        assert pose_qos.deadline.sec == DURATION_INFINITE.sec
        # The schema holds the full definition with its dependencies.
        pose_types = typesys.get_types_from_msg(connections['/pose'].msgdef.data,
                                                'geometry_msgs/msg/PoseStamped')
        assert {'std_msgs/msg/Header', 'builtin_interfaces/msg/Time',
                'geometry_msgs/msg/Point'} <= set(pose_types)
        seen: dict[str, list[tuple[int, object]]] = {k: [] for k in written}
        for connection, timestamp, raw in reader.messages():
            seen[connection.topic].append(
                (timestamp, TYPESTORE.deserialize_cdr(raw, connection.msgtype)))
    for (t, msg), (t_read, decoded) in zip(written['/range'], seen['/range'], strict=True):
        assert t_read == t
        assert decoded.range == pytest.approx(msg.range)
        assert decoded.header.frame_id == 'uwb'
        assert decoded.radiation_type == Range.INFRARED
    assert [d.linear.x for _, d in seen['/cmd_vel']] == pytest.approx(
        [m.linear.x for _, m in written['/cmd_vel']])
    assert [d.pose.position.x for _, d in seen['/pose']] == pytest.approx(
        [m.pose.position.x for _, m in written['/pose']])


def test_bag_reader_reads_what_bag_writer_wrote(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    written = _write_sample_bag(bag)
    reader = BagReader(bag)
    assert reader.message_count == 30
    assert reader.files == [bag / 'run_0.mcap']
    assert reader.start_time_ns == T0
    assert reader.duration_ns == 29 * 10_000_000
    topics = reader.topics
    assert topics['/range'].type == 'sensor_msgs/msg/Range'
    assert topics['/range'].message_count == 10
    assert topics['/range'].type_description_hash == RANGE_HASH
    assert topics['/range'].qos_profiles == [SENSOR_QOS]
    assert topics['/pose'].qos_profiles == [LATCHED_QOS]
    assert load_qos_profiles(topics['/cmd_vel'].offered_qos_profiles) == [
        QosProfile(), QosProfile(depth=1)]
    messages = list(reader)
    assert [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)
    assert all(m.publish_time_ns == m.log_time_ns - 1000 for m in messages)
    ranges = [deserialize(m.data, m.type) for m in reader.messages(topics=['/range'])]
    assert ranges == [msg for _, msg in written['/range']]
    window = list(reader.messages(start_ns=T0 + 50_000_000, end_ns=T0 + 100_000_000))
    assert [m.log_time_ns for m in window] == [T0 + k * 10_000_000 for k in range(5, 10)]
    with pytest.raises(FormationKeeperError, match='no topic /nope'):
        list(reader.messages(topics=['/nope']))
    # A bare .mcap file reads the same.
    assert len(list(BagReader(bag / 'run_0.mcap'))) == 30


def test_metadata_yaml_matches_the_mcap_file(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    _write_sample_bag(bag)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == ''
    assert info['relative_file_paths'] == ['run_0.mcap']
    with open(bag / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert info['message_count'] == stats.message_count == 30
    assert info['starting_time']['nanoseconds_since_epoch'] == stats.message_start_time
    assert info['duration']['nanoseconds'] == stats.message_end_time - stats.message_start_time
    assert info['files'] == [{
        'path': 'run_0.mcap',
        'starting_time': {'nanoseconds_since_epoch': stats.message_start_time},
        'duration': {'nanoseconds': stats.message_end_time - stats.message_start_time},
        'message_count': 30}]
    counts = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    for entry in info['topics_with_message_count']:
        topic = entry['topic_metadata']
        assert entry['message_count'] == counts[topic['name']]
        assert topic['serialization_format'] == 'cdr'
        # Version 9 stores QoS as a YAML sequence; the channel keeps the same profiles as text.
        channel = next(c for c in summary.channels.values() if c.topic == topic['name'])
        assert load_qos_profiles(topic['offered_qos_profiles']) == load_qos_profiles(
            channel.metadata['offered_qos_profiles'])
        assert topic['type_description_hash'] == channel.metadata['topic_type_hash']
        schema = summary.schemas[channel.schema_id]
        assert schema.name == topic['type']
        assert schema.encoding == 'ros2msg'
        assert channel.message_encoding == 'cdr'
    # rosbag2 reads the metadata back from the 'rosbag2' record of the file.
    serialized = yaml.safe_load(records[-1].metadata['serialized_metadata'])
    assert serialized['version'] == 9
    assert serialized['message_count'] == 30


def test_message_definition_lists_every_dependency_once() -> None:
    definition = find_message_definition('sensor_msgs/msg/Range')
    assert definition.encoding == 'ros2msg'
    separator = '=' * 80 + '\nMSG: '
    root, *dependencies = definition.text.split('\n' + separator)
    assert 'uint8 ULTRASOUND=0' in root and 'float32 range' in root
    assert [d.split('\n', 1)[0] for d in dependencies] == [
        'std_msgs/Header', 'builtin_interfaces/Time']
    unknown = find_message_definition('not_a_package/msg/Nothing')
    assert (unknown.encoding, unknown.text) == ('', '')


def test_split_by_size(tmp_path: Path) -> None:
    bag = tmp_path / 'big'
    with BagWriter(bag, chunk_size=4096, max_bag_size=20_000) as writer:
        writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        for i in range(600):
            writer.write('/cmd_vel', serialize_message(_twist(float(i))), T0 + i * 1000)
    files = sorted(p.name for p in bag.glob('*.mcap'))
    assert len(files) >= 3
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == [f'big_{k}.mcap' for k in range(len(files))]
    assert sum(f['message_count'] for f in info['files']) == info['message_count'] == 600
    assert all((bag / name).stat().st_size < 20_000 + 6000 for name in files)
    with rosbag2.Reader(bag) as reader:
        values = [TYPESTORE.deserialize_cdr(raw, c.msgtype).linear.x
                  for c, _, raw in reader.messages()]
    assert values == [float(i) for i in range(600)]
    assert [deserialize(m.data, m.type).linear.x for m in BagReader(bag)] == values


def test_split_by_duration(tmp_path: Path) -> None:
    bag = tmp_path / 'long'
    with BagWriter(bag, max_bag_duration=1.0) as writer:
        writer.add_topic('/range', 'sensor_msgs/msg/Range')
        for i in range(35):  # 0.1 s apart: 3.4 s of data
            writer.write('/range', serialize_message(_range(float(i))), T0 + i * 100_000_000)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [f['message_count'] for f in info['files']] == [10, 10, 10, 5]
    assert all(f['duration']['nanoseconds'] < 1_000_000_000 for f in info['files'])
    with rosbag2.Reader(bag) as reader:
        assert reader.message_count == 35
        assert reader.topics['/range'].msgcount == 35


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    existing = tmp_path / 'bag'
    existing.mkdir()
    with pytest.raises(FormationKeeperError, match='already exists'):
        BagWriter(existing)
    a_file = tmp_path / 'file'
    a_file.write_text('x')
    with pytest.raises(FormationKeeperError, match='already exists'):
        BagWriter(a_file)
    assert a_file.read_text() == 'x'


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(FormationKeeperError, match='not added'):
            writer.write('/b', b'\x00\x01\x00\x00', T0)
        with pytest.raises(FormationKeeperError, match='already recorded with type'):
            writer.add_topic('/a', 'std_msgs/msg/Int32')
        with pytest.raises(FormationKeeperError, match='offered_qos_profiles'):
            writer.add_topic('/c', 'std_msgs/msg/String', offered_qos_profiles='{oops: 1}')
    with pytest.raises(FormationKeeperError, match='closed'):
        writer.write('/a', b'', T0)


def test_periodic_flush_puts_messages_on_disk(tmp_path: Path) -> None:
    now = [0.0]
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, flush_period=0.5, monotonic=lambda: now[0])
    writer.add_topic('/range', 'sensor_msgs/msg/Range')
    path = bag / 'bag_0.mcap'
    writer.write('/range', serialize_message(_range(1.0)), T0)
    size_before = path.stat().st_size
    now[0] = 0.6
    writer.write('/range', serialize_message(_range(2.0)), T0 + 1)
    assert path.stat().st_size > size_before  # the chunk was written out
    copy = tmp_path / 'copy'
    copy.mkdir()
    shutil.copy(path, copy / 'copy_0.mcap')  # what a SIGKILL would leave
    report = salvage(copy)
    assert report.messages_recovered == 2
    writer.close()


def test_qos_text_round_trip_and_version_8_integers() -> None:
    profiles = [SENSOR_QOS, LATCHED_QOS]
    assert load_qos_profiles(dump_qos_profiles(profiles)) == profiles
    assert dump_qos_profiles([]) == '[]'
    assert load_qos_profiles('') == []
    version_8 = ('- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n'
                 '  deadline: {sec: 0, nsec: 0}\n  lifespan: {sec: 0, nsec: 0}\n'
                 '  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
                 '  avoid_ros_namespace_conventions: false')
    [profile] = load_qos_profiles(version_8)
    assert (profile.history, profile.reliability, profile.durability, profile.liveliness) == (
        'keep_last', 'best_effort', 'volatile', 'automatic')
    assert QosDuration.from_nanoseconds(2**63 - 1) == DURATION_INFINITE
    with pytest.raises(FormationKeeperError):
        load_qos_profiles('- 3')


# ---- bad inputs ------------------------------------------------------------------------------

def test_reader_missing_path(tmp_path: Path) -> None:
    with pytest.raises(FormationKeeperError, match='does not exist'):
        BagReader(tmp_path / 'nothing')


def test_reader_directory_without_mcap(tmp_path: Path) -> None:
    (tmp_path / 'empty').mkdir()
    with pytest.raises(FormationKeeperError, match='without any .mcap file'):
        BagReader(tmp_path / 'empty')


def test_reader_foreign_files(tmp_path: Path) -> None:
    text = tmp_path / 'notes.mcap'
    text.write_text('rosbag2_bagfile_information: not really\n')
    with pytest.raises(FormationKeeperError, match='not an MCAP file'):
        BagReader(text)
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    with pytest.raises(FormationKeeperError, match='empty'):
        BagReader(empty)
    # A valid MCAP file with another profile is not a ROS 2 bag.
    from mcap.writer import Writer
    other = tmp_path / 'protobuf.mcap'
    with open(other, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile='', library='test')
        writer.finish()
    with pytest.raises(FormationKeeperError, match='not a ROS 2 bag'):
        BagReader(other)


def test_reader_truncated_file_suggests_salvage(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    _write_sample_bag(bag)
    path = bag / 'run_0.mcap'
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(FormationKeeperError, match='formation-keeper salvage'):
        BagReader(bag)


def test_reader_metadata_listing_missing_file(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    _write_sample_bag(bag)
    (bag / 'run_0.mcap').rename(bag / 'elsewhere.mcap')
    with pytest.raises(FormationKeeperError, match='missing'):
        BagReader(bag)


# ---- salvage ---------------------------------------------------------------------------------

def _unclosed_copy(tmp_path: Path, name: str, count: int,
                   chunk_size: int) -> tuple[Path, bytes, list[bytes]]:
    """Write `count` distinct messages, flush, and copy the open file as a crash leaves it."""
    source = tmp_path / f'{name}-source'
    writer = BagWriter(source, chunk_size=chunk_size, flush_period=10.0)
    writer.add_topic('/range', 'sensor_msgs/msg/Range', offered_qos_profiles=[SENSOR_QOS],
                     type_description_hash=RANGE_HASH)
    payloads = []
    for i in range(count):
        msg = _range(float(i))
        msg.header.frame_id = f'frame-{i:06d}'  # makes every payload unique
        payloads.append(bytes(serialize_message(msg)))
        writer.write('/range', payloads[-1], T0 + i * 1_000_000)
    writer.flush()
    data = (source / f'{name}-source_0.mcap').read_bytes()
    writer.close()
    return source, data, payloads


def _complete_messages(data: bytes, payloads: list[bytes], cut: int) -> int:
    """Count messages whose record lies wholly in ``data[:cut]`` (the payload ends a record)."""
    count = 0
    for payload in payloads:
        offset = data.find(payload)
        if offset < 0 or offset + len(payload) > cut:
            break
        count += 1
    return count


@pytest.mark.parametrize('chunk_size', [1, 4096])
@pytest.mark.parametrize('fraction', [0.999, 0.73, 0.5, 0.21])
def test_salvage_file_cut_mid_record(tmp_path: Path, chunk_size: int, fraction: float) -> None:
    _, data, payloads = _unclosed_copy(tmp_path, 'src', 200, chunk_size)
    cut = int(len(data) * fraction)
    bag = tmp_path / 'crashed'
    bag.mkdir()
    (bag / 'crashed_0.mcap').write_bytes(data[:cut])
    with pytest.raises(FormationKeeperError, match='salvage'):
        BagReader(bag)

    report = salvage(bag)

    expected = _complete_messages(data, payloads, cut)
    assert expected > 0
    assert report.messages_recovered == expected
    assert report.per_topic == {'/range': expected}
    assert report.tail_cut
    assert report.metadata_path == bag / 'metadata.yaml'
    assert not list(bag.glob('.*salvage*'))
    with rosbag2.Reader(bag) as reader:
        connection = reader.connections[0]
        assert connection.digest == RANGE_HASH
        assert connection.ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
        recovered = [raw for _, _, raw in reader.messages()]
    assert recovered == payloads[:expected]
    again = salvage(bag)
    assert not again.repaired and again.messages_recovered == expected


def test_salvage_file_without_footer(tmp_path: Path) -> None:
    _, data, payloads = _unclosed_copy(tmp_path, 'src', 150, 4096)
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed_0.mcap').write_bytes(data)  # ends at a record boundary, no footer
    report = salvage(bag)
    assert report.messages_recovered == 150
    assert not report.tail_cut
    assert 'recovered' in report.summary()
    with rosbag2.Reader(bag) as reader:
        assert reader.message_count == 150
        assert [raw for _, _, raw in reader.messages()] == payloads


def test_salvage_split_bag_keeps_complete_files(tmp_path: Path) -> None:
    source = tmp_path / 'split'
    writer = BagWriter(source, max_bag_size=8000, flush_period=10.0)
    writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
    for i in range(400):
        writer.write('/cmd_vel', serialize_message(_twist(float(i))), T0 + i)
    writer.flush()
    crashed = tmp_path / 'crashed'
    shutil.copytree(source, crashed)  # closed _0.._n-1, open _n, no metadata.yaml
    writer.close()
    for path in crashed.glob('split_*.mcap'):
        path.rename(crashed / path.name.replace('split', 'crashed'))
    files_before = {p.name: p.read_bytes() for p in crashed.glob('*.mcap')}
    assert len(files_before) >= 2

    report = salvage(crashed)

    assert report.messages_recovered == 400
    assert [f.was_complete for f in report.files] == [True] * (len(files_before) - 1) + [False]
    for result in report.files[:-1]:
        assert result.path.read_bytes() == files_before[result.path.name]
    with rosbag2.Reader(crashed) as reader:
        values = [TYPESTORE.deserialize_cdr(raw, c.msgtype).linear.x
                  for c, _, raw in reader.messages()]
    assert values == [float(i) for i in range(400)]


def test_salvage_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(FormationKeeperError, match='does not exist'):
        salvage(tmp_path / 'none')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(FormationKeeperError, match='no .mcap'):
        salvage(tmp_path / 'empty')
    text = tmp_path / 'text.mcap'
    text.write_text('hello')
    with pytest.raises(FormationKeeperError, match='not an MCAP file'):
        salvage(text)
    assert text.read_text() == 'hello'


def test_offline_modules_do_not_import_rclpy() -> None:
    code = ('import sys, formation_keeper.bag.writer, formation_keeper.bag.reader, '
            'formation_keeper.bag.salvage, formation_keeper.bag; '
            'assert "rclpy" not in sys.modules, "rclpy imported"')
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    subprocess.run([sys.executable, '-c', code], check=True, env=env)


def test_salvage_bare_mcap_file_in_place(tmp_path: Path) -> None:
    _, data, payloads = _unclosed_copy(tmp_path, 'src', 50, 4096)
    bare = tmp_path / 'lonely.mcap'
    bare.write_bytes(data[:-7])
    report = salvage(bare)
    assert report.metadata_path is None
    assert report.messages_recovered == _complete_messages(data, payloads, len(data) - 7)
    with rosbag2.Reader(bare) as reader:
        assert reader.message_count == report.messages_recovered
