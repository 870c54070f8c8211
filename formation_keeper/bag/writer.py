"""
Write ROS 2 bags in the rosbag2 (Jazzy) MCAP layout without a ROS context.

A bag is a directory ``<bag>/`` holding ``<bag>_0.mcap`` (``_1``, ``_2``... after a split by size
or duration) and, once the writer is closed, ``metadata.yaml`` (version 9).  Each MCAP file uses
the ``ros2`` profile: one schema per message type (``pkg/msg/Type``, encoding ``ros2msg``, the
``.msg`` text followed by every dependency), one channel per topic (message encoding ``cdr``,
metadata ``offered_qos_profiles`` and ``topic_type_hash``), messages with log time = receive
time and publish time = send time, a ``rosbag2`` Metadata record holding ``serialized_metadata``
and the summary section with its Statistics record.

Messages go into small chunks and the file is flushed every ``flush_period`` seconds, so a
recorder killed with SIGKILL loses about one second at most; ``formation_keeper.bag.salvage``
turns such a file back into a valid bag.

This module never imports rclpy: QoS profiles are plain dataclasses (`QosProfile`) or the YAML
text rosbag2 stores, and message definitions are read from ``share/<pkg>/msg/*.msg``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
import functools
import os
from pathlib import Path
import sys
import time
from typing import Any, BinaryIO, Self

from mcap.writer import CompressionType, Writer
import yaml

from formation_keeper import __version__
from formation_keeper.core.errors import FormationKeeperError

#: Storage plugin name written to ``metadata.yaml`` (``storage_identifier``).
STORAGE_IDENTIFIER = 'mcap'
#: Version of ``metadata.yaml`` written by rosbag2 on Jazzy (rosbags reads up to 9).
METADATA_VERSION = 9
#: ROS distribution recorded in the metadata.
ROS_DISTRO = 'jazzy'
#: Name of the metadata file inside a bag directory.
METADATA_FILENAME = 'metadata.yaml'
#: MCAP header profile for ROS 2 data.
MCAP_PROFILE = 'ros2'
#: Name and key of the MCAP Metadata record rosbag2 reads back.
ROSBAG2_METADATA_RECORD = 'rosbag2'
ROSBAG2_METADATA_KEY = 'serialized_metadata'
#: Default chunk size in bytes. rosbag2 uses 768 KiB; smaller chunks bound what a crash loses.
DEFAULT_CHUNK_SIZE = 64 * 1024
#: Default period in seconds between flushes of the open MCAP file.
DEFAULT_FLUSH_PERIOD = 0.5
#: Subscription depth for topics whose publishers all keep a transient-local history.
TRANSIENT_LOCAL_DEPTH = 10_000
#: Largest signed 64-bit integer: rosbag2's starting time of a bag without messages.
INT64_MAX = 2**63 - 1
#: Separator rosbag2 puts between the definitions of a schema and of its dependencies.
DEFINITION_SEPARATOR = '=' * 80

_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
})


# --------------------------------------------------------------------------------------------
# QoS profiles, as rosbag2 serialises them (rmw policy names since metadata version 9).

#: Policy values in rmw enum order, so that version-8 integers map to version-9 names.
HISTORY_POLICIES = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY_POLICIES = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY_POLICIES = (
    'system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS_POLICIES = (
    'system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
    'best_available')
#: Depth of the history rosbag2 requests when it subscribes (rmw default profile).
DEFAULT_HISTORY_DEPTH = 10


@dataclass(frozen=True)
class QosDuration:
    """A QoS duration as rmw stores it: seconds and nanoseconds."""

    sec: int = 0
    nsec: int = 0

    @classmethod
    def from_nanoseconds(cls, nanoseconds: int) -> QosDuration:
        """Split a duration in nanoseconds into seconds and nanoseconds."""
        sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
        return cls(sec, nsec)

    @property
    def nanoseconds(self) -> int:
        """Return the duration in nanoseconds."""
        return self.sec * 1_000_000_000 + self.nsec

    @property
    def is_default(self) -> bool:
        """Return True for the 'unspecified' (0) and 'infinite' durations."""
        return self.nanoseconds in (0, INT64_MAX)


#: rmw's unspecified duration (use the middleware default).
DURATION_UNSPECIFIED = QosDuration(0, 0)
#: rmw's infinite duration, as Fast DDS reports it for publishers.
DURATION_INFINITE = QosDuration(9223372036, 854775807)


@dataclass(frozen=True)
class QosProfile:
    """
    A QoS profile in the form rosbag2 records it for a publisher.

    Policy values are the rmw names (``keep_last``, ``reliable``, ``best_effort``,
    ``transient_local``, ``volatile``, ``automatic``, ...).
    """

    history: str = 'keep_last'
    depth: int = DEFAULT_HISTORY_DEPTH
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: QosDuration = DURATION_UNSPECIFIED
    lifespan: QosDuration = DURATION_UNSPECIFIED
    liveliness: str = 'system_default'
    liveliness_lease_duration: QosDuration = DURATION_UNSPECIFIED
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (('history', HISTORY_POLICIES),
                              ('reliability', RELIABILITY_POLICIES),
                              ('durability', DURABILITY_POLICIES),
                              ('liveliness', LIVELINESS_POLICIES)):
            if getattr(self, name) not in allowed:
                raise FormationKeeperError(
                    f'QoS {name} {getattr(self, name)!r} is not one of {", ".join(allowed)}')
        if self.depth < 0:
            raise FormationKeeperError(f'QoS depth must be >= 0, got {self.depth}')

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 writes for this profile (metadata version 9)."""
        def duration(value: QosDuration) -> dict[str, int]:
            return {'sec': value.sec, 'nsec': value.nsec}
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QosProfile:
        """
        Build a profile from a rosbag2 mapping.

        Accepts version-9 policy names and the integers of metadata version 8 and older.
        """
        def policy(key: str, names: tuple[str, ...]) -> str:
            value = data[key]
            if isinstance(value, bool):
                raise FormationKeeperError(f'QoS {key} must be a name or an integer')
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else 'unknown'
            name = str(value).lower()
            return name if name in names else 'unknown'

        def duration(key: str) -> QosDuration:
            value = data.get(key) or {}
            return QosDuration(int(value.get('sec', 0)), int(value.get('nsec', 0)))

        try:
            return cls(
                history=policy('history', HISTORY_POLICIES),
                depth=int(data.get('depth', 0)),
                reliability=policy('reliability', RELIABILITY_POLICIES),
                durability=policy('durability', DURABILITY_POLICIES),
                deadline=duration('deadline'),
                lifespan=duration('lifespan'),
                liveliness=policy('liveliness', LIVELINESS_POLICIES),
                liveliness_lease_duration=duration('liveliness_lease_duration'),
                avoid_ros_namespace_conventions=bool(
                    data.get('avoid_ros_namespace_conventions', False)),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            if isinstance(exc, FormationKeeperError):
                raise
            raise FormationKeeperError(f'invalid QoS profile {dict(data)!r}: {exc}') from None


class _Rosbag2Dumper(yaml.SafeDumper):
    """YAML dumper laid out like yaml-cpp: block style, sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _value: None) -> yaml.Node:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_Rosbag2Dumper.add_representer(type(None), _represent_none)


def dump_yaml(data: Any) -> str:
    """Serialise plain data to block-style YAML the way rosbag2 lays it out."""
    return yaml.dump(data, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2**16)


def dump_qos_profiles(profiles: Iterable[QosProfile]) -> str:
    """
    Serialise offered QoS profiles to the YAML text rosbag2 stores in MCAP channel metadata.

    An empty sequence gives ``[]``, as rosbag2 writes for a topic without known publishers.
    """
    items = [profile.to_dict() for profile in profiles]
    if not items:
        return '[]'
    return dump_yaml(items).rstrip('\n')


def load_qos_profiles(text: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """
    Parse offered QoS profiles from rosbag2 YAML text or from an already parsed sequence.

    :raises FormationKeeperError: if the text is not a YAML sequence of QoS mappings.
    """
    if text is None or (isinstance(text, str) and not text.strip()):
        return []
    if isinstance(text, str):
        try:
            items = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise FormationKeeperError(f'offered_qos_profiles is not valid YAML: {exc}') from None
    else:
        items = text
    if items is None:
        return []
    if not isinstance(items, list) or not all(isinstance(item, Mapping) for item in items):
        raise FormationKeeperError(
            f'offered_qos_profiles must be a YAML sequence of mappings, got {items!r}')
    return [QosProfile.from_dict(item) for item in items]


def adapt_request_to_offers(
        offers: Sequence[QosProfile], depth: int = DEFAULT_HISTORY_DEPTH) -> QosProfile:
    """
    Return a subscription profile that can receive from every one of the offered profiles.

    Follows rosbag2's recorder: history ``keep_last(depth)`` (history does not affect matching;
    at least `TRANSIENT_LOCAL_DEPTH` for transient-local topics, whose history arrives at once);
    ``reliable`` only if every publisher is reliable, else ``best_effort``; ``transient_local``
    only if every publisher is, else ``volatile``; deadline, lifespan and liveliness left
    unspecified, which is compatible with any publisher.  Without offers the request is
    ``reliable``/``volatile``.
    """
    reliable = all(offer.reliability == 'reliable' for offer in offers)
    transient_local = bool(offers) and all(
        offer.durability == 'transient_local' for offer in offers)
    return QosProfile(
        history='keep_last',
        # A latched topic's history is delivered on matching: take all of it (a recorder that
        # joins late still gets e.g. the supervisor's input log from its first tick).
        depth=max(depth, TRANSIENT_LOCAL_DEPTH) if transient_local else depth,
        reliability='reliable' if reliable else 'best_effort',
        durability='transient_local' if transient_local else 'volatile',
    )


def adapt_offer_to_recorded_offers(recorded: Sequence[QosProfile]) -> QosProfile:
    """
    Return the profile a player should offer for a topic recorded with these offers.

    If every recorded offer agrees on the policies that affect matching (reliability,
    durability, deadline, liveliness and its lease), that profile is offered again, with a
    ``keep_last`` history at least `DEFAULT_HISTORY_DEPTH` deep; otherwise, or for policies
    the middleware reported as ``unknown``, rosbag2's default (reliable, volatile) is used.
    """
    default = QosProfile()
    if not recorded:
        return default
    first = recorded[0]
    matching = ('reliability', 'durability', 'deadline', 'liveliness',
                'liveliness_lease_duration')
    if any(getattr(offer, name) != getattr(first, name)
           for offer in recorded[1:] for name in matching):
        return default
    depth = max([DEFAULT_HISTORY_DEPTH] + [offer.depth for offer in recorded])
    return QosProfile(
        history='keep_last',
        depth=depth,
        reliability=(first.reliability if first.reliability in ('reliable', 'best_effort')
                     else default.reliability),
        durability=(first.durability if first.durability in ('volatile', 'transient_local')
                    else default.durability),
        deadline=DURATION_UNSPECIFIED if first.deadline.is_default else first.deadline,
        lifespan=DURATION_UNSPECIFIED if first.lifespan.is_default else first.lifespan,
        liveliness=(first.liveliness if first.liveliness in ('automatic', 'manual_by_topic')
                    else default.liveliness),
        liveliness_lease_duration=(
            DURATION_UNSPECIFIED if first.liveliness_lease_duration.is_default
            else first.liveliness_lease_duration),
    )


# --------------------------------------------------------------------------------------------
# Message definitions (MCAP schemas) from the installed .msg files.

@dataclass(frozen=True)
class MessageDefinition:
    """The schema of a message type: its encoding (``ros2msg``, or '' if unknown) and text."""

    encoding: str
    text: str


def _normalise_type(name: str) -> tuple[str, str]:
    """Split ``pkg/Type`` or ``pkg/msg/Type`` into package and type name."""
    parts = name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise FormationKeeperError(
        f'message type {name!r} is not of the form package/msg/Type or package/Type')


def _share_directories(package: str) -> list[Path]:
    """Return candidate ``share/<package>`` directories: the ament index, then this prefix."""
    candidates: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(package, print_warning=False)))
    except (ImportError, LookupError, OSError, ValueError):
        pass
    candidates.append(Path(sys.prefix) / 'share' / package)
    return candidates


@functools.cache
def _read_msg_file(package: str, type_name: str) -> str | None:
    for share in _share_directories(package):
        path = share / 'msg' / f'{type_name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a .msg text as sorted ``pkg/Type`` names."""
    found: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.split('#', 1)[0].strip()
        if not line:
            continue
        type_token = line.split()[0]
        base = type_token.split('[', 1)[0].split('<=', 1)[0]
        if base in _PRIMITIVE_TYPES or '=' in base:
            continue
        if '/' in base:
            dep_package, dep_type = _normalise_type(base)
        else:
            dep_package, dep_type = package, base
        found.add(f'{dep_package}/{dep_type}')
    return sorted(found)


@functools.cache
def find_message_definition(msg_type: str) -> MessageDefinition:
    r"""
    Build the ``ros2msg`` schema of a message type from the installed ``.msg`` files.

    The text is the type's own ``.msg`` followed, depth first and in sorted order, by each
    dependency once: ``"=" * 80 + "\nMSG: pkg/Dep\n" + text``, the layout rosbag2 writes
    (dependency names as the ``.msg`` files spell them, ``pkg/Type``).  Files are looked up in
    ``share/<pkg>/msg`` through the ament index (``AMENT_PREFIX_PATH``) and then under this
    Python prefix, where the ROS wheels install them.  A type whose ``.msg`` cannot be found
    gets an empty definition with encoding '' (MCAP's "no schema"), so recording never fails.
    """
    package, type_name = _normalise_type(msg_type)
    root = _read_msg_file(package, type_name)
    if root is None:
        return MessageDefinition('', '')
    seen: set[str] = set()

    def expand(text: str, context: str) -> str | None:
        parts = [text]
        for dependency in _msg_dependencies(text, context):
            if dependency in seen:
                continue
            seen.add(dependency)
            dep_package, dep_type = dependency.split('/')
            dep_text = _read_msg_file(dep_package, dep_type)
            if dep_text is None:
                return None
            expanded = expand(dep_text, dep_package)
            if expanded is None:
                return None
            parts.append(f'\n{DEFINITION_SEPARATOR}\nMSG: {dependency}\n{expanded}')
        return ''.join(parts)

    full = expand(root, package)
    if full is None:
        return MessageDefinition('', '')
    return MessageDefinition('ros2msg', full)


# --------------------------------------------------------------------------------------------
# Bag contents and metadata.yaml

@dataclass(frozen=True)
class TopicInfo:
    """
    A recorded topic as rosbag2 describes it.

    ``offered_qos_profiles`` is the YAML text stored in the MCAP channel metadata (see
    `dump_qos_profiles`); `qos_profiles` parses it.
    """

    name: str
    type: str
    offered_qos_profiles: str = '[]'
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0

    @property
    def qos_profiles(self) -> list[QosProfile]:
        """Return the offered QoS profiles as dataclasses."""
        return load_qos_profiles(self.offered_qos_profiles)


@dataclass(frozen=True)
class FileInfo:
    """One storage file of a bag (``files`` entry of ``metadata.yaml``)."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


def bag_metadata(topics: Iterable[TopicInfo], files: Sequence[FileInfo],
                 custom_data: Mapping[str, str] | None = None,
                 version: int = METADATA_VERSION) -> dict[str, Any]:
    """
    Return the ``rosbag2_bagfile_information`` mapping for a bag.

    Keys and their order follow rosbag2 Jazzy; QoS profiles are YAML sequences (version 9).
    A bag without messages starts at `INT64_MAX` with zero duration, as rosbag2 writes it.
    """
    topic_list = list(topics)
    with_messages = [f for f in files if f.message_count]
    if with_messages:
        start = min(f.starting_time_ns for f in with_messages)
        end = max(f.starting_time_ns + f.duration_ns for f in with_messages)
    else:
        start, end = INT64_MAX, INT64_MAX
    return {
        'version': version,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': topic.name,
                    'type': topic.type,
                    'serialization_format': topic.serialization_format,
                    'offered_qos_profiles': [p.to_dict() for p in topic.qos_profiles],
                    'type_description_hash': topic.type_description_hash,
                },
                'message_count': topic.message_count,
            }
            for topic in topic_list
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [
            {
                'path': f.path,
                'starting_time': {'nanoseconds_since_epoch': f.starting_time_ns},
                'duration': {'nanoseconds': f.duration_ns},
                'message_count': f.message_count,
            }
            for f in files
        ],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }


def write_metadata_file(bag_dir: str | os.PathLike[str], metadata: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` into a bag directory atomically and return its path."""
    target = Path(bag_dir) / METADATA_FILENAME
    temporary = target.with_name(f'.{METADATA_FILENAME}.tmp')
    temporary.write_text(dump_yaml({'rosbag2_bagfile_information': dict(metadata)}),
                         encoding='utf-8')
    os.replace(temporary, target)
    return target


def split_file_name(bag_dir: str | os.PathLike[str], index: int) -> Path:
    """Return the path of storage file `index` of a bag: ``<bag>/<bag>_<index>.mcap``."""
    directory = Path(bag_dir)
    return directory / f'{directory.name}_{index}.mcap'


# --------------------------------------------------------------------------------------------
# Writers

class McapFileWriter:
    """
    Write one rosbag2-style MCAP storage file.

    `BagWriter` uses one per split; `formation_keeper.bag.salvage` uses one to rewrite a damaged
    file.  The file is created exclusively: an existing file is never overwritten.
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 serialized_metadata: str | None = None) -> None:
        self.path = Path(path)
        try:
            self._stream: BinaryIO = open(self.path, 'xb')  # noqa: SIM115 - closed in close()
        except FileExistsError:
            raise FormationKeeperError(f'{self.path} already exists; not overwriting it') from None
        except OSError as exc:
            raise FormationKeeperError(f'cannot create {self.path}: {exc.strerror}') from None
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=CompressionType.NONE)
        self._writer.start(profile=MCAP_PROFILE,
                           library=f'formation_keeper/{__version__}')
        if serialized_metadata is not None:
            self._writer.add_metadata(ROSBAG2_METADATA_RECORD,
                                      {ROSBAG2_METADATA_KEY: serialized_metadata})
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._pending_bytes = 0
        self._last_tell = self._stream.tell()
        self.message_count = 0
        self.start_time_ns = INT64_MAX
        self.end_time_ns = 0
        self.closed = False

    @property
    def size_bytes(self) -> int:
        """Return the bytes written so far, including the chunk still in memory."""
        return self._stream.tell() + self._pending_bytes

    def add_topic(self, topic: TopicInfo, definition: MessageDefinition) -> None:
        """Register the schema (once per type) and the channel of a topic."""
        if topic.name in self._channel_ids:
            return
        schema_id = self._schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=topic.type, encoding=definition.encoding,
                data=definition.text.encode('utf-8'))
            self._schema_ids[topic.type] = schema_id
        self._channel_ids[topic.name] = self._writer.register_channel(
            topic=topic.name,
            message_encoding=topic.serialization_format,
            schema_id=schema_id,
            metadata={
                'offered_qos_profiles': topic.offered_qos_profiles,
                'topic_type_hash': topic.type_description_hash,
            },
        )

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0) -> None:
        """Append one serialised message of a registered topic."""
        self._writer.add_message(channel_id=self._channel_ids[topic], log_time=log_time_ns,
                                 data=data, publish_time=publish_time_ns,
                                 sequence=sequence & 0xFFFFFFFF)
        self.message_count += 1
        self.start_time_ns = min(self.start_time_ns, log_time_ns)
        self.end_time_ns = max(self.end_time_ns, log_time_ns)
        tell = self._stream.tell()
        if tell != self._last_tell:
            self._last_tell = tell
            self._pending_bytes = 0
        else:
            self._pending_bytes += len(data) + 31

    def flush(self) -> None:
        """Write the chunk in progress and flush the file to the operating system."""
        self._writer.flush()
        self._last_tell = self._stream.tell()
        self._pending_bytes = 0

    def info(self) -> FileInfo:
        """Return this file's ``files`` entry for ``metadata.yaml``."""
        if self.message_count:
            return FileInfo(self.path.name, self.start_time_ns,
                            self.end_time_ns - self.start_time_ns, self.message_count)
        return FileInfo(self.path.name, INT64_MAX, 0, 0)

    def close(self, serialized_metadata: str | None = None) -> FileInfo:
        """Write the rosbag2 Metadata record, the summary and the footer, then close."""
        if not self.closed:
            self.closed = True
            try:
                if serialized_metadata is not None:
                    self._writer.add_metadata(ROSBAG2_METADATA_RECORD,
                                              {ROSBAG2_METADATA_KEY: serialized_metadata})
                self._writer.finish()
            finally:
                self._stream.close()
        return self.info()


@dataclass
class _TopicState:
    info: TopicInfo
    definition: MessageDefinition
    count: int = 0


@dataclass
class _Books:
    topics: dict[str, _TopicState] = field(default_factory=dict)
    closed_files: list[FileInfo] = field(default_factory=list)


class BagWriter:
    """
    Write a rosbag2 (Jazzy, MCAP) bag directory.

    Typical use::

        with BagWriter('run1') as bag:
            bag.add_topic('/range', 'sensor_msgs/msg/Range', offered_qos_profiles=[QosProfile()])
            bag.write('/range', cdr_bytes, log_time_ns=t_receive, publish_time_ns=t_send)

    :param path: the bag directory to create; it must not exist (parents are created).
    :param chunk_size: MCAP chunk size in bytes (small chunks bound the loss on a crash).
    :param flush_period: seconds between flushes of the open file to the operating system; 0
        flushes after every message.
    :param max_bag_size: split to a new ``_N.mcap`` file once the current one reaches this many
        bytes (0: never).
    :param max_bag_duration: split once the current file spans this many seconds of log time
        (0: never).
    :param custom_data: ``custom_data`` mapping for ``metadata.yaml``.
    :param monotonic: clock used to schedule flushes (seconds; injectable for tests).
    :raises FormationKeeperError: if `path` exists or cannot be created, or a size is negative.

    Not thread-safe: call it from one thread (the recorder's executor thread).
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_period: float = DEFAULT_FLUSH_PERIOD, max_bag_size: int = 0,
                 max_bag_duration: float = 0.0, custom_data: Mapping[str, str] | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        for name, value in (('chunk_size', chunk_size), ('flush_period', flush_period),
                            ('max_bag_size', max_bag_size),
                            ('max_bag_duration', max_bag_duration)):
            if value < 0:
                raise FormationKeeperError(f'{name} must be >= 0, got {value}')
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise FormationKeeperError(
                f'bag {self.path} already exists: choose a new path or remove it '
                '(bags are never overwritten)')
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise FormationKeeperError(f'cannot create bag {self.path}: {exc.strerror}') from None
        self.chunk_size = chunk_size
        self.flush_period = flush_period
        self.max_bag_size = max_bag_size
        self.max_bag_duration_ns = round(max_bag_duration * 1e9)
        self.custom_data = dict(custom_data) if custom_data else None
        self._monotonic = monotonic
        self._books = _Books()
        self._file = self._open_file(0)
        self._last_flush = monotonic()
        self.closed = False

    # ---- queries -------------------------------------------------------------------------

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Return the registered topics with their message counts so far."""
        return {name: replace(state.info, message_count=state.count)
                for name, state in self._books.topics.items()}

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return sum(state.count for state in self._books.topics.values())

    @property
    def files(self) -> list[FileInfo]:
        """Return the storage files so far (the last one still open unless closed)."""
        files = list(self._books.closed_files)
        if not self.closed:
            files.append(self._file.info())
        return files

    @property
    def bytes_written(self) -> int:
        """Return the bytes written to all storage files (approximate for the open chunk)."""
        closed = sum((self.path / f.path).stat().st_size for f in self._books.closed_files)
        return closed + (0 if self.closed else self._file.size_bytes)

    def metadata(self) -> dict[str, Any]:
        """Return the ``rosbag2_bagfile_information`` mapping for the bag as it is now."""
        return bag_metadata(self.topics.values(), self.files, self.custom_data)

    # ---- writing -------------------------------------------------------------------------

    def add_topic(self, name: str, msg_type: str, *,
                  offered_qos_profiles: str | Sequence[QosProfile] = (),
                  type_description_hash: str = '', serialization_format: str = 'cdr',
                  definition: MessageDefinition | None = None) -> TopicInfo:
        """
        Register a topic; registering it again with the same type does nothing.

        :param offered_qos_profiles: the publishers' offered profiles, as dataclasses or as the
            YAML text rosbag2 stores.
        :param type_description_hash: ``RIHS01_<hex>`` type hash, '' if unknown.
        :param definition: the schema; by default built from the installed ``.msg`` files.
        :raises FormationKeeperError: if the topic is registered with another type, or the QoS
            text is invalid.
        """
        self._check_open()
        existing = self._books.topics.get(name)
        if existing is not None:
            if existing.info.type != msg_type:
                raise FormationKeeperError(
                    f'topic {name} is already recorded with type {existing.info.type}, '
                    f'not {msg_type}')
            return existing.info
        if isinstance(offered_qos_profiles, str):
            load_qos_profiles(offered_qos_profiles)  # validate
            qos_text = offered_qos_profiles.strip() or '[]'
        else:
            qos_text = dump_qos_profiles(offered_qos_profiles)
        _normalise_type(msg_type)
        info = TopicInfo(name=name, type=msg_type, offered_qos_profiles=qos_text,
                         type_description_hash=type_description_hash,
                         serialization_format=serialization_format)
        if definition is None:
            definition = find_message_definition(msg_type)
        self._books.topics[name] = _TopicState(info, definition)
        self._file.add_topic(info, definition)
        return info

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """
        Append a serialised (CDR) message to a registered topic.

        :param log_time_ns: receive time in nanoseconds (MCAP log time).
        :param publish_time_ns: send time in nanoseconds; defaults to `log_time_ns`.
        :raises FormationKeeperError: if the topic is not registered or the writer is closed.
        """
        self._check_open()
        state = self._books.topics.get(topic)
        if state is None:
            raise FormationKeeperError(f'topic {topic} was not added to bag {self.path}')
        if self._should_split(log_time_ns):
            self._split()
        self._file.write(topic, data, log_time_ns,
                         log_time_ns if publish_time_ns is None else publish_time_ns, sequence)
        state.count += 1
        self.flush_if_due()

    def flush(self) -> None:
        """Write the chunk in progress and flush the open file to the operating system."""
        self._check_open()
        self._file.flush()
        self._last_flush = self._monotonic()

    def flush_if_due(self) -> bool:
        """Flush if `flush_period` has passed since the last flush; return whether it did."""
        if self.closed or self._monotonic() - self._last_flush < self.flush_period:
            return False
        self.flush()
        return True

    def close(self) -> dict[str, Any]:
        """
        Finish the open file and write ``metadata.yaml``; return the metadata mapping.

        Closing twice does nothing more.
        """
        if not self.closed:
            self.closed = True
            self._books.closed_files.append(self._file.info())
            metadata = self.metadata()
            self._file.close(self._serialized(metadata))
            write_metadata_file(self.path, metadata)
        return self.metadata()

    def __enter__(self) -> Self:
        """Return the writer itself."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the bag, also when the block raised."""
        self.close()

    # ---- internals -----------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise FormationKeeperError(f'bag {self.path} is closed')

    @staticmethod
    def _serialized(metadata: Mapping[str, Any]) -> str:
        return dump_yaml(dict(metadata))

    def _open_file(self, index: int) -> McapFileWriter:
        metadata = bag_metadata(
            [replace(s.info, message_count=s.count) for s in self._books.topics.values()],
            self._books.closed_files, self.custom_data)
        file = McapFileWriter(split_file_name(self.path, index), chunk_size=self.chunk_size,
                              serialized_metadata=self._serialized(metadata))
        for state in self._books.topics.values():
            file.add_topic(state.info, state.definition)
        return file

    def _should_split(self, log_time_ns: int) -> bool:
        if not self._file.message_count:
            return False
        if self.max_bag_size and self._file.size_bytes >= self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns) and (
            log_time_ns - self._file.start_time_ns >= self.max_bag_duration_ns)

    def _split(self) -> None:
        self._books.closed_files.append(self._file.info())
        self._file.close(self._serialized(
            bag_metadata(self.topics.values(), self._books.closed_files, self.custom_data)))
        self._file = self._open_file(len(self._books.closed_files))
        self._last_flush = self._monotonic()


__all__ = [
    'DEFAULT_CHUNK_SIZE', 'DEFAULT_FLUSH_PERIOD', 'DURATION_INFINITE', 'DURATION_UNSPECIFIED',
    'BagWriter', 'FileInfo', 'McapFileWriter', 'MessageDefinition', 'QosDuration',
    'QosProfile', 'TopicInfo', 'adapt_offer_to_recorded_offers', 'adapt_request_to_offers',
    'bag_metadata', 'dump_qos_profiles', 'dump_yaml', 'find_message_definition',
    'load_qos_profiles', 'split_file_name', 'write_metadata_file',
]
