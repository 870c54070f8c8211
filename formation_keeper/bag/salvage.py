"""
Recover a bag left by a recorder that was killed (SIGKILL, power loss, out of memory).

Such a bag has no ``metadata.yaml`` and its last MCAP file has no summary and no footer, and
may stop in the middle of a record; rosbag2, rosbags and the indexed MCAP readers refuse it.
`salvage` reads every complete record with `mcap.stream_reader.StreamReader` (and the complete
messages at the start of a chunk that was cut short, when that chunk is uncompressed), rewrites
each damaged file into a valid one next to it, replaces the damaged file atomically and writes
``metadata.yaml``.  Complete files are left untouched.  Do not salvage a bag that a recorder is
still writing.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
import os
from pathlib import Path
import struct
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import breakup_chunk, StreamReader

from formation_keeper.bag.metadata import (
    bag_metadata,
    FileInfo,
    METADATA_FILENAME,
    TopicInfo,
    write_metadata_file,
)
from formation_keeper.bag.msgdefs import MessageDefinition
from formation_keeper.bag.reader import BagReader, DamagedBagError, MCAP_MAGIC, storage_files
from formation_keeper.bag.rosbag2_yaml import dump_yaml
from formation_keeper.bag.writer import McapFileWriter
from formation_keeper.core.errors import FormationKeeperError

_RECORD_HEADER = struct.Struct('<BQ')
#: Chunk fields before the compression string: start time, end time, uncompressed size, crc.
_CHUNK_FIXED = struct.Struct('<QQQI')
_TEMPORARY_SUFFIX = '.salvage-tmp'


@dataclass(frozen=True)
class FileSalvage:
    """
    What salvage did to one MCAP file.

    ``was_complete``: the file had its footer and was left as it was.  ``tail_cut``: the file
    ended inside a record, whose ``bytes_dropped`` bytes could not be used.
    """

    path: Path
    was_complete: bool
    messages: int
    tail_cut: bool = False
    bytes_dropped: int = 0
    orphan_messages: int = 0


@dataclass(frozen=True)
class SalvageReport:
    """The outcome of `salvage`: per-file results, messages per topic, metadata written."""

    bag_path: Path
    files: tuple[FileSalvage, ...]
    per_topic: Mapping[str, int] = field(default_factory=dict)
    metadata_path: Path | None = None

    @property
    def messages_recovered(self) -> int:
        """Return the number of messages in the bag after salvage."""
        return sum(f.messages for f in self.files)

    @property
    def tail_cut(self) -> bool:
        """Return whether some file ended in the middle of a record."""
        return any(f.tail_cut for f in self.files)

    @property
    def repaired(self) -> bool:
        """Return whether any file had to be rewritten."""
        return any(not f.was_complete for f in self.files)

    def summary(self) -> str:
        """Return a short human-readable account, one fact per line."""
        outcome = 'recovered' if self.repaired else '(nothing to repair)'
        lines = [f'bag {self.bag_path}: {self.messages_recovered} messages {outcome}']
        for file in self.files:
            if file.was_complete:
                state = 'complete, left as is'
            else:
                state = 'rewritten'
                if file.tail_cut:
                    state += f', cut mid-record ({file.bytes_dropped} bytes dropped)'
                if file.orphan_messages:
                    state += f', {file.orphan_messages} messages without channel dropped'
            lines.append(f'  {file.path.name}: {file.messages} messages, {state}')
        for topic, count in sorted(self.per_topic.items()):
            lines.append(f'  {topic}: {count}')
        if self.metadata_path is not None:
            lines.append(f'  wrote {self.metadata_path}')
        return '\n'.join(lines)


class _BoundedReader:
    """A read-only view of the first `limit` bytes of a binary stream."""

    def __init__(self, stream: BinaryIO, limit: int) -> None:
        self._stream = stream
        self._remaining = limit - stream.tell()

    @property
    def remaining(self) -> int:
        """Return how many bytes of the view were not read."""
        return self._remaining

    def read(self, size: int = -1) -> bytes:
        if size < 0 or size > self._remaining:
            size = self._remaining
        data = self._stream.read(size)
        self._remaining -= len(data)
        return data


def _complete_prefix(stream: BinaryIO, size: int) -> int:
    """Return the offset just after the last complete top-level record (after the magic)."""
    position = len(MCAP_MAGIC)
    while True:
        stream.seek(position)
        header = stream.read(_RECORD_HEADER.size)
        if len(header) < _RECORD_HEADER.size:
            return position
        opcode, length = _RECORD_HEADER.unpack(header)
        end = position + _RECORD_HEADER.size + length
        if opcode == 0 or end > size:
            return position
        position = end
        if opcode == Opcode.FOOTER:
            return position


def _partial_chunk(tail: bytes) -> tuple[list[McapRecord], int]:
    """
    Return the complete records at the start of a cut, uncompressed chunk record.

    Also return how many bytes of `tail` they (and the chunk header) account for.
    """
    if len(tail) < _RECORD_HEADER.size or tail[0] != Opcode.CHUNK:
        return [], 0
    body = tail[_RECORD_HEADER.size:]
    offset = _CHUNK_FIXED.size
    if len(body) < offset + 4:
        return [], 0
    (compression_length,) = struct.unpack_from('<I', body, offset)
    offset += 4
    if compression_length or len(body) < offset + 8:
        return [], 0  # part of a compressed chunk cannot be decompressed
    offset += 8  # records length, as declared before the cut
    records = body[offset:]
    end = 0
    while end + _RECORD_HEADER.size <= len(records):
        _, length = _RECORD_HEADER.unpack_from(records, end)
        if end + _RECORD_HEADER.size + length > len(records):
            break
        end += _RECORD_HEADER.size + length
    if not end:
        return [], 0
    chunk = Chunk(compression='', data=records[:end], message_start_time=0, message_end_time=0,
                  uncompressed_crc=0, uncompressed_size=end)
    try:
        return breakup_chunk(chunk), _RECORD_HEADER.size + offset + end
    except (McapError, struct.error, ValueError):
        return [], 0


@dataclass
class _Scan:
    tail_cut: bool = False
    bytes_dropped: int = 0


def _readable_records(stream: BinaryIO, size: int, scan: _Scan) -> Iterator[McapRecord]:
    """Yield every complete record of a possibly cut MCAP file; fill `scan` at the end."""
    valid_end = _complete_prefix(stream, size)
    stream.seek(0)
    bounded = _BoundedReader(stream, valid_end)
    reader = StreamReader(bounded, validate_crcs=True,  # type: ignore[arg-type]
                          record_size_limit=max(size, 1))
    try:
        yield from reader.records
    except (McapError, struct.error, ValueError, EOFError):
        pass  # EndOfFile at valid_end (no footer), or a damaged record: stop there
    stream.seek(valid_end)
    tail = stream.read()
    recovered, consumed = _partial_chunk(tail)
    yield from recovered
    scan.bytes_dropped = bounded.remaining + len(tail) - consumed
    scan.tail_cut = scan.bytes_dropped > 0


def _rewrite(path: Path) -> tuple[FileSalvage, dict[str, TopicInfo]]:
    """Rewrite a damaged MCAP file from its readable records; replace it atomically."""
    temporary = path.with_name(f'.{path.name}{_TEMPORARY_SUFFIX}')
    temporary.unlink(missing_ok=True)
    schemas: dict[int, Schema] = {}
    topic_of_channel: dict[int, str] = {}
    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    orphans = 0
    size = path.stat().st_size
    out = McapFileWriter(temporary)
    try:
        with open(path, 'rb') as stream:
            scan = _Scan()
            for record in _readable_records(stream, size, scan):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    if record.topic in topics:
                        topic_of_channel[record.id] = record.topic
                        continue
                    schema = schemas.get(record.schema_id)
                    info = TopicInfo(
                        name=record.topic,
                        type=schema.name if schema is not None else '',
                        offered_qos_profiles=record.metadata.get('offered_qos_profiles', '[]'),
                        type_description_hash=record.metadata.get('topic_type_hash', ''),
                        serialization_format=record.message_encoding)
                    definition = (MessageDefinition(schema.encoding,
                                                    schema.data.decode('utf-8', 'replace'))
                                  if schema is not None else MessageDefinition('', ''))
                    out.add_topic(info, definition)
                    topics[record.topic] = info
                    topic_of_channel[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topic_of_channel.get(record.channel_id)
                    if topic is None:
                        orphans += 1
                        continue
                    out.write(topic, record.data, record.log_time, record.publish_time,
                              record.sequence)
                    counts[topic] = counts.get(topic, 0) + 1
        counted = {name: replace(info, message_count=counts.get(name, 0))
                   for name, info in topics.items()}
        metadata = bag_metadata(counted.values(), [out.info()])
        out.close(dump_yaml(metadata))
        os.replace(temporary, path)
    except BaseException:
        if not out.closed:
            out.close()
        temporary.unlink(missing_ok=True)
        raise
    return (FileSalvage(path, False, out.message_count, scan.tail_cut, scan.bytes_dropped,
                        orphans), counted)


def _file_list(bag: Path) -> list[Path]:
    if not bag.exists():
        raise FormationKeeperError(f'bag {bag} does not exist')
    if bag.is_file():
        return [bag]
    files = storage_files(bag)
    if not files:
        raise FormationKeeperError(f'{bag} holds no .mcap file: nothing to salvage')
    return files


def salvage(bag_path: str | os.PathLike[str]) -> SalvageReport:
    """
    Make a bag left by a killed recorder readable again, keeping every complete message.

    :param bag_path: a bag directory (all its ``*.mcap`` files are checked and
        ``metadata.yaml`` is rebuilt if anything was missing) or one ``.mcap`` file (repaired in
        place, no metadata file).
    :raises FormationKeeperError: if the path does not exist, holds no MCAP file, or a file is
        not MCAP at all.
    """
    bag = Path(bag_path)
    paths = _file_list(bag)
    results: list[FileSalvage] = []
    infos: list[FileInfo] = []
    topics: dict[str, TopicInfo] = {}
    for path in paths:
        try:
            reader = BagReader(path)
        except DamagedBagError:
            result, file_topics = _rewrite(path)
            reader = BagReader(path)
        else:
            file_topics = reader.topics
            result = FileSalvage(path, True, reader.message_count)
        results.append(result)
        infos.append(FileInfo(path.name, reader.start_time_ns, reader.duration_ns,
                              reader.message_count))
        for name, info in file_topics.items():
            known = topics.get(name)
            if known is None:
                topics[name] = info
            else:
                topics[name] = replace(known,
                                       message_count=known.message_count + info.message_count)
    metadata_path = None
    if bag.is_dir():
        needs_metadata = (not (bag / METADATA_FILENAME).is_file()
                          or any(not r.was_complete for r in results))
        if needs_metadata:
            metadata_path = write_metadata_file(bag, bag_metadata(topics.values(), infos))
    return SalvageReport(bag, tuple(results),
                         {name: info.message_count for name, info in topics.items()},
                         metadata_path)


__all__ = ['FileSalvage', 'SalvageReport', 'salvage']
