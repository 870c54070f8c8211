"""
Message definitions (MCAP schemas) of ROS message types, read from the installed ``.msg`` files.

`find_message_definition` builds the ``ros2msg`` schema text rosbag2 stores for a type: its own
``.msg`` followed by each dependency, in the layout of
``rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp``
(https://github.com/ros2/rosbag2, Jazzy) and the MCAP ``ros2msg`` schema encoding
(https://mcap.dev/spec/registry).  The files are found through the ament index or under this
Python prefix; no ROS message package is imported.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
from pathlib import Path
import sys

from formation_keeper.core.errors import FormationKeeperError

#: Separator rosbag2 puts between the definitions of a schema and of its dependencies.
DEFINITION_SEPARATOR = '=' * 80

_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
})


@dataclass(frozen=True)
class MessageDefinition:
    """The schema of a message type: its encoding (``ros2msg``, or '' if unknown) and text."""

    encoding: str
    text: str


def split_message_type(name: str) -> tuple[str, str]:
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
            dep_package, dep_type = split_message_type(base)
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
    package, type_name = split_message_type(msg_type)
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


__all__ = ['DEFINITION_SEPARATOR', 'MessageDefinition', 'find_message_definition',
           'split_message_type']
