"""
What a bag holds, as rosbag2 describes it: topics, storage files and ``metadata.yaml``.

`TopicInfo` and `FileInfo` are a bag's topics and storage files; `bag_metadata` builds the
``rosbag2_bagfile_information`` mapping (version 9, keys and their order as rosbag2 Jazzy writes
them in ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``, https://github.com/ros2/rosbag2)
and `write_metadata_file` writes it next to the ``.mcap`` files.  The writer also stores the
same mapping in each MCAP file (`formation_keeper.bag.writer`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any

from formation_keeper.bag.qos import load_qos_profiles, QosProfile
from formation_keeper.bag.rosbag2_yaml import dump_yaml

#: Storage plugin name written to ``metadata.yaml`` (``storage_identifier``).
STORAGE_IDENTIFIER = 'mcap'
#: Version of ``metadata.yaml`` written by rosbag2 on Jazzy (rosbags reads up to 9).
METADATA_VERSION = 9
#: ROS distribution recorded in the metadata.
ROS_DISTRO = 'jazzy'
#: Name of the metadata file inside a bag directory.
METADATA_FILENAME = 'metadata.yaml'
#: Largest signed 64-bit integer: rosbag2's starting time of a bag without messages.
INT64_MAX = 2**63 - 1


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


__all__ = [
    'FileInfo', 'INT64_MAX', 'METADATA_FILENAME', 'METADATA_VERSION', 'ROS_DISTRO',
    'STORAGE_IDENTIFIER', 'TopicInfo', 'bag_metadata', 'write_metadata_file',
]
