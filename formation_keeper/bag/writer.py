"""
Write ROS 2 bags in the rosbag2 (Jazzy) MCAP layout without a ROS context.

A bag is a directory ``<bag>/`` holding ``<bag>_0.mcap`` (``_1``, ``_2``... after a split by size
or duration) and, once the writer is closed, ``metadata.yaml`` (`formation_keeper.bag.metadata`).
Each MCAP file uses the ``ros2`` profile (https://mcap.dev/spec/registry, and
``rosbag2_storage_mcap/src/mcap_storage.cpp`` in https://github.com/ros2/rosbag2): one schema per
message type (`formation_keeper.bag.msgdefs`), one channel per topic (message encoding ``cdr``,
metadata ``offered_qos_profiles`` (`formation_keeper.bag.qos`) and ``topic_type_hash``),
messages with log time = receive time and publish time = send time, a ``rosbag2`` Metadata
record holding ``serialized_metadata`` and the summary section with its Statistics record.

Messages go into small chunks and the file is flushed every ``flush_period`` seconds, so a
recorder killed with SIGKILL loses about one second at most; ``formation_keeper.bag.salvage``
turns such a file back into a valid bag.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
import os
from pathlib import Path
import time
from typing import Any, BinaryIO, Self

from mcap.writer import CompressionType, Writer

from formation_keeper import __version__
from formation_keeper.bag.metadata import (
    bag_metadata,
    FileInfo,
    INT64_MAX,
    TopicInfo,
    write_metadata_file,
)
from formation_keeper.bag.msgdefs import (
    find_message_definition,
    MessageDefinition,
    split_message_type,
)
from formation_keeper.bag.qos import dump_qos_profiles, load_qos_profiles, QosProfile
from formation_keeper.bag.rosbag2_yaml import dump_yaml
from formation_keeper.core.errors import FormationKeeperError

#: MCAP header profile for ROS 2 data.
MCAP_PROFILE = 'ros2'
#: Name and key of the MCAP Metadata record rosbag2 reads back.
ROSBAG2_METADATA_RECORD = 'rosbag2'
ROSBAG2_METADATA_KEY = 'serialized_metadata'
#: Default chunk size in bytes. rosbag2 uses 768 KiB; smaller chunks bound what a crash loses.
DEFAULT_CHUNK_SIZE = 64 * 1024
#: Default period in seconds between flushes of the open MCAP file.
DEFAULT_FLUSH_PERIOD = 0.5


def split_file_name(bag_dir: str | os.PathLike[str], index: int) -> Path:
    """Return the path of storage file `index` of a bag: ``<bag>/<bag>_<index>.mcap``."""
    directory = Path(bag_dir)
    return directory / f'{directory.name}_{index}.mcap'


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
        split_message_type(msg_type)  # validate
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
    'BagWriter', 'DEFAULT_CHUNK_SIZE', 'DEFAULT_FLUSH_PERIOD', 'MCAP_PROFILE', 'McapFileWriter',
    'ROSBAG2_METADATA_KEY', 'ROSBAG2_METADATA_RECORD', 'split_file_name',
]
