"""
Read rosbag2 (MCAP) bags: a bag directory or a bare ``.mcap`` file, without a ROS context.

`BagReader` lists topics (type, message count, offered QoS text, type hash) and iterates
messages as `BagMessage` tuples ``(topic, type, log_time_ns, publish_time_ns, data)`` with the
raw CDR bytes (`formation_keeper.ros_messages.deserialize` turns them into message objects,
with rclpy).  Every problem a user can cause - a missing path, a directory without an
MCAP file, a file that is not MCAP, a file cut short by a crash - raises `FormationKeeperError`
with a message that says what to do.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
import os
from pathlib import Path
import re
import struct
from typing import Any, NamedTuple, Self

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Schema
import yaml

from formation_keeper.bag.metadata import INT64_MAX, METADATA_FILENAME, TopicInfo
from formation_keeper.bag.writer import MCAP_PROFILE
from formation_keeper.core.errors import FormationKeeperError

#: First (and last) eight bytes of every MCAP file.
MCAP_MAGIC = b'\x89MCAP0\r\n'
#: Footer record (opcode 0x02, length 20) plus the closing magic.
_FOOTER_AND_MAGIC_SIZE = 1 + 8 + 20 + len(MCAP_MAGIC)
_SPLIT_INDEX = re.compile(r'_(\d+)\.mcap$')


class DamagedBagError(FormationKeeperError):
    """An MCAP file that is cut short, was never closed or is corrupt: salvage can repair it."""


class BagMessage(NamedTuple):
    """One recorded message: topic, type, log (receive) and publish time, raw CDR bytes."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def salvage_hint(path: Path) -> str:
    """Return the sentence telling the user how to repair a bag left by a crash."""
    return f'run `formation-keeper salvage {path}` to recover its complete messages'


def check_mcap_file(path: Path, bag: Path | None = None) -> None:
    """
    Check that `path` is a complete MCAP file (magic at both ends, a footer record).

    :raises DamagedBagError: for a file without footer (a recorder that was killed, a copy cut
        short); the message suggests ``formation-keeper salvage``.
    :raises FormationKeeperError: if the file cannot be read, is empty or is not MCAP.
    """
    try:
        size = path.stat().st_size
        with open(path, 'rb') as stream:
            head = stream.read(len(MCAP_MAGIC))
            if size >= _FOOTER_AND_MAGIC_SIZE + len(MCAP_MAGIC):
                stream.seek(-_FOOTER_AND_MAGIC_SIZE, os.SEEK_END)
                tail = stream.read()
            else:
                tail = b''
    except OSError as exc:
        raise FormationKeeperError(f'cannot read {path}: {exc.strerror}') from None
    if size == 0:
        raise FormationKeeperError(f'{path} is empty: it is not an MCAP file')
    if head != MCAP_MAGIC:
        raise FormationKeeperError(
            f'{path} is not an MCAP file (it does not start with the MCAP magic bytes)')
    if tail[:1] != b'\x02' or tail[-len(MCAP_MAGIC):] != MCAP_MAGIC:
        raise DamagedBagError(
            f'{path} is truncated or was never closed (no MCAP footer), as a recorder that '
            f'was killed leaves it: {salvage_hint(bag or path)}')


def storage_files(bag_dir: Path) -> list[Path]:
    """Return the ``.mcap`` files of a bag directory in split order (``_0``, ``_1``, ...)."""
    def key(path: Path) -> tuple[int, str]:
        match = _SPLIT_INDEX.search(path.name)
        return (int(match.group(1)) if match else -1, path.name)
    return sorted((p for p in bag_dir.glob('*.mcap') if p.is_file()), key=key)


@dataclass
class _File:
    path: Path
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    counts: dict[int, int]
    message_count: int
    start_time_ns: int
    end_time_ns: int
    profile: str


def _open_summary(path: Path, bag: Path) -> _File:
    check_mcap_file(path, bag)
    try:
        with open(path, 'rb') as stream:
            reader = make_reader(stream)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                schemas: dict[int, Schema] = {}
                channels: dict[int, Channel] = {}
                counts: dict[int, int] = {}
                start, end = INT64_MAX, 0
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    if schema is not None:
                        schemas[schema.id] = schema
                    channels[channel.id] = channel
                    counts[channel.id] = counts.get(channel.id, 0) + 1
                    start = min(start, message.log_time)
                    end = max(end, message.log_time)
                total = sum(counts.values())
            else:
                schemas = dict(summary.schemas)
                channels = dict(summary.channels)
                stats = summary.statistics
                if stats is not None:
                    counts = dict(stats.channel_message_counts)
                    total = stats.message_count
                    start, end = stats.message_start_time, stats.message_end_time
                else:
                    counts = {}
                    start, end = INT64_MAX, 0
                    for _, channel, message in reader.iter_messages(log_time_order=False):
                        counts[channel.id] = counts.get(channel.id, 0) + 1
                        start = min(start, message.log_time)
                        end = max(end, message.log_time)
                    total = sum(counts.values())
    except (McapError, struct.error, ValueError, EOFError) as exc:
        if isinstance(exc, FormationKeeperError):
            raise
        raise DamagedBagError(
            f'{path} is a damaged MCAP file ({exc}): {salvage_hint(bag)}') from None
    if header.profile != MCAP_PROFILE:
        raise FormationKeeperError(
            f'{path} is an MCAP file but not a ROS 2 bag (profile {header.profile!r}, '
            f'expected {MCAP_PROFILE!r})')
    if not total:
        start, end = INT64_MAX, INT64_MAX
    return _File(path, schemas, channels, counts, total, start, end, header.profile)


class BagReader:
    """
    Read a rosbag2 bag directory (with or without ``metadata.yaml``) or a bare ``.mcap`` file.

    :param path: the bag directory or one ``.mcap`` file.
    :raises DamagedBagError: if a file is truncated, was never closed or is corrupt (the
        message suggests ``formation-keeper salvage``).
    :raises FormationKeeperError: if the path is missing, holds no MCAP file, is not MCAP or is a
        non-ROS MCAP file.

    Split bags are read in file order (``_0``, ``_1``, ...); within a file messages come in
    log-time order.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.metadata: dict[str, Any] | None = None
        if not self.path.exists():
            raise FormationKeeperError(f'bag {self.path} does not exist')
        if self.path.is_dir():
            paths = self._directory_files()
        else:
            paths = [self.path]
        self._files = [_open_summary(p, self.path) for p in paths]
        self._topics = self._collect_topics()

    # ---- construction --------------------------------------------------------------------

    def _directory_files(self) -> list[Path]:
        metadata_path = self.path / METADATA_FILENAME
        if metadata_path.is_file():
            try:
                document = yaml.safe_load(metadata_path.read_text(encoding='utf-8'))
                info = document['rosbag2_bagfile_information']
                relative = [str(p) for p in info['relative_file_paths']]
            except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
                raise FormationKeeperError(
                    f'{metadata_path} is not a rosbag2 metadata file ({exc}); delete it and '
                    f'{salvage_hint(self.path)} to rebuild it') from None
            if info.get('storage_identifier') != 'mcap':
                raise FormationKeeperError(
                    f'bag {self.path} uses storage {info.get("storage_identifier")!r}; only '
                    'MCAP bags are supported')
            self.metadata = info
            paths = [self.path / Path(p).name for p in relative]
            missing = [str(p) for p in paths if not p.is_file()]
            if missing:
                raise FormationKeeperError(
                    f'bag {self.path}: files listed in {METADATA_FILENAME} are missing: '
                    f'{", ".join(missing)}')
            return paths
        paths = storage_files(self.path)
        if not paths:
            raise FormationKeeperError(
                f'{self.path} is a directory without any .mcap file: not a bag')
        return paths

    def _collect_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for file in self._files:
            for channel_id, channel in file.channels.items():
                schema = file.schemas.get(channel.schema_id)
                count = file.counts.get(channel_id, 0)
                known = topics.get(channel.topic)
                if known is not None:
                    topics[channel.topic] = replace(
                        known, message_count=known.message_count + count)
                    continue
                topics[channel.topic] = TopicInfo(
                    name=channel.topic,
                    type=schema.name if schema is not None else '',
                    offered_qos_profiles=channel.metadata.get('offered_qos_profiles', ''),
                    type_description_hash=channel.metadata.get('topic_type_hash', ''),
                    serialization_format=channel.message_encoding,
                    message_count=count,
                )
        return topics

    # ---- queries -------------------------------------------------------------------------

    @property
    def files(self) -> list[Path]:
        """Return the MCAP files of the bag, in reading order."""
        return [file.path for file in self._files]

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Return the topics by name, with type, message count, QoS text and type hash."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Return the number of messages in the bag."""
        return sum(file.message_count for file in self._files)

    @property
    def start_time_ns(self) -> int:
        """Return the log time of the first message (`INT64_MAX` if there is none)."""
        return min((f.start_time_ns for f in self._files if f.message_count), default=INT64_MAX)

    @property
    def end_time_ns(self) -> int:
        """Return the log time of the last message (`INT64_MAX` if there is none)."""
        return max((f.end_time_ns for f in self._files if f.message_count), default=INT64_MAX)

    @property
    def duration_ns(self) -> int:
        """Return the time from the first to the last message in nanoseconds."""
        return self.end_time_ns - self.start_time_ns if self.message_count else 0

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """
        Yield the messages, optionally only of some topics and within ``[start_ns, end_ns)``.

        :raises FormationKeeperError: if a requested topic is not in the bag.
        """
        wanted = None if topics is None else set(topics)
        if wanted is not None and (unknown := wanted - set(self._topics)):
            raise FormationKeeperError(
                f'bag {self.path} has no topic {", ".join(sorted(unknown))}; it has '
                f'{", ".join(sorted(self._topics)) or "no topics"}')
        for file in self._files:
            yield from self._file_messages(file, wanted, start_ns, end_ns)

    def __iter__(self) -> Iterator[BagMessage]:
        """Iterate over all messages."""
        return self.messages()

    def __enter__(self) -> Self:
        """Return the reader (files are opened per iteration)."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Nothing to release: files are closed after each iteration."""

    def _file_messages(self, file: _File, wanted: set[str] | None, start_ns: int | None,
                       end_ns: int | None) -> Iterator[BagMessage]:
        try:
            with open(file.path, 'rb') as stream:
                reader: Any = make_reader(stream)
                iterator = reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted),
                    starting_at=start_ns, ending_before=end_ns, log_time_order=True)
                for schema, channel, message in iterator:
                    yield BagMessage(channel.topic, schema.name if schema else '',
                                     message.log_time, message.publish_time, message.data)
        except (McapError, struct.error, EOFError) as exc:
            raise DamagedBagError(
                f'{file.path} is damaged ({exc}): {salvage_hint(self.path)}') from None


__all__ = ['BagMessage', 'BagReader', 'DamagedBagError', 'check_mcap_file', 'salvage_hint',
           'storage_files']
