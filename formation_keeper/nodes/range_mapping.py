"""
The ROS-free part of the ``range_adapter`` node: dotted field paths and the ranges of a message.

A UWB driver publishes its own message type, mostly one message holding an array of peers.
The adapter is told where the ranges are by dotted paths (``nodes``, ``id``, ``scale.x``); this
module checks them against a message type's field table, as rosidl's generated classes give it
(``get_fields_and_field_types()``: ``{'header': 'std_msgs/Header', 'nodes':
'sequence<pkg/Node>', 'dis': 'float', ...}``), and reads the ranges out of a received message.
It imports nothing of ROS: the field table of a nested type is asked of a ``fields_of`` callable
(the node passes one that looks the class up), and a message is read with ``getattr``, so the
tests drive it with plain tables and objects.

Rules of a path: field names separated by dots; every part but the last is a message; an array
(static array or sequence) may only stand last, and only in ``array_field``, whose elements must
be messages (the entries). Start-up mistakes raise :class:`ConfigError` naming the parameter;
at run time nothing raises: what cannot be read is counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import re
from typing import Any, Callable, Mapping, Sequence

from formation_keeper.core.errors import ConfigError

#: The field table of a message type (``pkg/msg/Type``): field name -> rosidl type string.
FieldsOf = Callable[[str], Mapping[str, str]]

INTEGER_TYPES = frozenset({'int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32', 'int64',
                           'uint64', 'char', 'octet'})
FLOAT_TYPES = frozenset({'float', 'double', 'long double'})
STRING_TYPES = frozenset({'string', 'wstring'})
#: Types an id may have: compared as text with the ``ids`` parameter.
ID_TYPES = INTEGER_TYPES | STRING_TYPES
#: Types a range or a variance may have.
NUMBER_TYPES = INTEGER_TYPES | FLOAT_TYPES
#: Types a stamp path may name.
HEADER_TYPE = 'std_msgs/msg/Header'
TIME_TYPE = 'builtin_interfaces/msg/Time'

_SEQUENCE = re.compile(r'^sequence<(?P<inner>.+?)(?:,\s*\d+)?>$')
_ARRAY = re.compile(r'^(?P<inner>.+)\[\d+\]$')
_BOUNDED_STRING = re.compile(r'^(?P<inner>w?string)<\d+>$')
_TOKEN = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')
#: Largest finite value of a float32 (Range.variance).
FLOAT32_MAX = 3.4028234663852886e38
#: Unknown ids listed by value in the diagnostics (the rest are only counted).
MAX_LISTED_UNKNOWN_IDS = 10


@dataclass(frozen=True)
class FieldType:
    """
    A field's type: its element type and whether it is an array.

    ``name`` is a primitive (``float``, ``uint8``, ``string``, ...) or a message type as
    ``pkg/msg/Type``; ``is_array`` covers static arrays and bounded and unbounded sequences.
    """

    name: str
    is_array: bool = False

    @property
    def is_message(self) -> bool:
        """Whether the (element) type is a message."""
        return '/' in self.name

    def describe(self) -> str:
        """The type as a person reads it (``an array of pkg/msg/Node``, ``a float``)."""
        return f'an array of {self.name}' if self.is_array else f'a {self.name}'


def parse_type(text: str) -> FieldType:
    """
    Parse one type string of ``get_fields_and_field_types()``.

    ``sequence<T>``, ``sequence<T, N>`` and ``T[N]`` are arrays of ``T``; ``string<N>`` is a
    string; a nested type ``pkg/Type`` becomes ``pkg/msg/Type``.
    """
    text = text.strip()
    is_array = False
    for pattern in (_SEQUENCE, _ARRAY):
        match = pattern.match(text)
        if match:
            text, is_array = match.group('inner').strip(), True
            break
    bounded = _BOUNDED_STRING.match(text)
    if bounded:
        text = bounded.group('inner')
    parts = text.split('/')
    if len(parts) == 2:
        text = f'{parts[0]}/msg/{parts[1]}'
    return FieldType(text, is_array)


def split_path(path: str, parameter: str) -> tuple[str, ...]:
    """The parts of a dotted path; refuses empty parts and names that are not identifiers."""
    parts = tuple(path.split('.'))
    if not all(_TOKEN.match(p) for p in parts):
        raise ConfigError(parameter, f'{path!r} is not a dotted path of field names (e.g. '
                          "'nodes' or 'range.range')")
    return parts


def resolve_path(msg_type: str, parts: Sequence[str], fields_of: FieldsOf, parameter: str,
                 allow_array: bool = False) -> FieldType:
    """
    Return the type of the field at ``parts`` in ``msg_type``, checking every step.

    Every part but the last must be a message; an array may stand last only with
    ``allow_array``. Raises :class:`ConfigError` naming ``parameter`` and what the type has.
    """
    current = msg_type
    result = FieldType(msg_type)
    for i, part in enumerate(parts):
        fields = fields_of(current)
        where = '.'.join(parts[:i + 1])
        if part not in fields:
            raise ConfigError(parameter, f'{msg_type} has no field {where!r}: {current} has '
                              f'{", ".join(fields) or "no fields"}')
        result = parse_type(fields[part])
        last = i == len(parts) - 1
        if result.is_array and not (last and allow_array):
            raise ConfigError(parameter, f'{where!r} of {msg_type} is {result.describe()}: '
                              'a path cannot go through an array (only array_field may end '
                              'at one)')
        if not last:
            if not result.is_message:
                raise ConfigError(parameter, f'{where!r} of {msg_type} is '
                                  f'{result.describe()}, which has no field '
                                  f'{parts[i + 1]!r}')
            current = result.name
    return result


def _typed_path(msg_type: str, path: str, fields_of: FieldsOf, parameter: str,
                allowed: frozenset[str], kind: str) -> tuple[str, ...]:
    """The parts of ``path`` after checking that it names a single value of an allowed type."""
    parts = split_path(path, parameter)
    found = resolve_path(msg_type, parts, fields_of, parameter)
    if found.name not in allowed:
        raise ConfigError(parameter, f'{path!r} of {msg_type} is {found.describe()}, not '
                          f'{kind}')
    return parts


def read_path(obj: Any, parts: Sequence[str]) -> Any:
    """The value at ``parts`` below ``obj`` (attribute by attribute)."""
    for part in parts:
        obj = getattr(obj, part)
    return obj


def id_text(value: Any) -> str:
    """An id as the text the ``ids`` parameter is compared with (``7``, ``'0A1B2C'``)."""
    if isinstance(value, bytes):          # octet
        return str(int.from_bytes(value, 'little'))
    if isinstance(value, bool):
        return str(int(value))
    return str(value)


def valid_topic_token(name: str) -> bool:
    """Whether ``name`` can stand as one token of a topic name (``range/<name>``)."""
    return bool(_TOKEN.match(name))


@dataclass(frozen=True)
class Reading:
    """One range to publish: the neighbour's name, metres and variance (m^2, 0 = unknown)."""

    name: str
    range: float
    variance: float


@dataclass
class Readings:
    """What one message gave: the ranges to publish and what was left out, and why."""

    ranges: list[Reading] = field(default_factory=list)
    entries: int = 0
    unknown_ids: list[str] = field(default_factory=list)
    invalid: int = 0
    filtered: int = 0
    unreadable: int = 0


@dataclass(frozen=True)
class RangeMapping:
    """
    Where the ranges are in one message type, and which id is which neighbour; validated.

    Paths are tuples of field names. ``array`` is empty for a message holding one range, and
    ``id`` is empty only then (the message is the one neighbour in ``names``). ``stamp`` names
    a ``std_msgs/Header`` or ``builtin_interfaces/Time`` in the message (empty: none).
    """

    msg_type: str
    array: tuple[str, ...]
    id: tuple[str, ...]
    range: tuple[str, ...]
    variance: tuple[str, ...]
    stamp: tuple[str, ...]
    stamp_is_header: bool
    filter: tuple[str, ...]
    filter_value: str
    names_by_id: Mapping[str, str]
    names: tuple[str, ...]
    range_scale: float
    default_variance: float

    @classmethod
    def from_params(cls, v: Mapping[str, Any], fields_of: FieldsOf) -> RangeMapping:
        """
        Validate the adapter's parameters ``v`` against the type's field tables.

        Raises :class:`ConfigError` naming the first parameter that is wrong.
        """
        msg_type = v['input_type']
        entry_type = msg_type
        array: tuple[str, ...] = ()
        if v['array_field']:
            array = split_path(v['array_field'], 'array_field')
            found = resolve_path(msg_type, array, fields_of, 'array_field', allow_array=True)
            if not found.is_array or not found.is_message:
                raise ConfigError('array_field', f'{v["array_field"]!r} of {msg_type} is '
                                  f'{found.describe()}, not an array of messages')
            entry_type = found.name
        if not v['range_field']:
            raise ConfigError('range_field', 'is required: the path of the range in '
                              f'{"an entry" if array else "the message"} (e.g. dis, range)')
        rng = _typed_path(entry_type, v['range_field'], fields_of, 'range_field',
                          NUMBER_TYPES, 'a number')
        variance: tuple[str, ...] = ()
        if v['variance_field']:
            variance = _typed_path(entry_type, v['variance_field'], fields_of,
                                   'variance_field', NUMBER_TYPES, 'a number')
        ident: tuple[str, ...] = ()
        if v['id_field']:
            ident = _typed_path(entry_type, v['id_field'], fields_of, 'id_field', ID_TYPES,
                                'an integer or a string')
        elif array:
            raise ConfigError('id_field', 'is required with array_field: the path of the id '
                              f'in an entry of {entry_type}')
        filt: tuple[str, ...] = ()
        if v['filter_field']:
            filt = _typed_path(entry_type, v['filter_field'], fields_of, 'filter_field',
                               ID_TYPES, 'an integer or a string')
        stamp, is_header = _stamp_path(msg_type, v['stamp_field'], fields_of)
        names = _names(v['names'])
        names_by_id = _ids(v['ids'], names, bool(ident))
        scale = float(v['range_scale'])
        if not (math.isfinite(scale) and scale > 0.0):
            raise ConfigError('range_scale', f'must be a positive finite factor, got {scale}')
        default_variance = float(v['variance'])
        if not (math.isfinite(default_variance) and default_variance >= 0.0):
            raise ConfigError('variance', 'must be a finite variance >= 0 (m^2), got '
                              f'{default_variance}')
        return cls(msg_type=msg_type, array=array, id=ident, range=rng, variance=variance,
                   stamp=stamp, stamp_is_header=is_header, filter=filt,
                   filter_value=str(v['filter_value']), names_by_id=names_by_id,
                   names=names, range_scale=scale, default_variance=default_variance)

    def stamp_of(self, msg: Any) -> tuple[int, int] | None:
        """The message's stamp as ``(sec, nanosec)``, or None without one or when it is zero."""
        if not self.stamp:
            return None
        try:
            stamp = read_path(msg, self.stamp)
            if self.stamp_is_header:
                stamp = stamp.stamp
            sec, nanosec = int(stamp.sec), int(stamp.nanosec)
        except (AttributeError, TypeError, ValueError):
            return None
        return None if sec == 0 and nanosec == 0 else (sec, nanosec)

    def readings(self, msg: Any) -> Readings:
        """The ranges in ``msg``, scaled to metres; unknown, filtered and bad entries counted."""
        out = Readings()
        if self.array:
            try:
                entries = list(read_path(msg, self.array))
            except (AttributeError, TypeError):
                out.unreadable += 1
                return out
        else:
            entries = [msg]
        out.entries = len(entries)
        for entry in entries:
            self._read_entry(entry, out)
        return out

    def _read_entry(self, entry: Any, out: Readings) -> None:
        try:
            if self.filter and id_text(read_path(entry, self.filter)) != self.filter_value:
                out.filtered += 1
                return
            if self.id:
                key = id_text(read_path(entry, self.id))
                name = self.names_by_id.get(key)
                if name is None:
                    out.unknown_ids.append(key)
                    return
            else:
                name = self.names[0]
            value = float(read_path(entry, self.range)) * self.range_scale
            variance = self.default_variance
            if self.variance:
                variance = float(read_path(entry, self.variance)) * self.range_scale ** 2
        except (AttributeError, TypeError, ValueError, OverflowError):
            out.unreadable += 1
            return
        if not (math.isfinite(value) and value >= 0.0):
            out.invalid += 1
            return
        if not 0.0 <= variance <= FLOAT32_MAX:      # NaN too; Range.variance is a float32
            variance = 0.0                          # unknown
        out.ranges.append(Reading(name, value, variance))


def _stamp_path(msg_type: str, path: str, fields_of: FieldsOf) -> tuple[tuple[str, ...], bool]:
    """The stamp's path and whether it names a Header; empty: the message's own header."""
    if not path:
        fields = fields_of(msg_type)
        if 'header' in fields and parse_type(fields['header']).name == HEADER_TYPE:
            return ('header',), True
        return (), False
    parts = split_path(path, 'stamp_field')
    found = resolve_path(msg_type, parts, fields_of, 'stamp_field')
    if found.name not in (HEADER_TYPE, TIME_TYPE):
        raise ConfigError('stamp_field', f'{path!r} of {msg_type} is {found.describe()}, not '
                          f'a {HEADER_TYPE} or a {TIME_TYPE}')
    return parts, found.name == HEADER_TYPE


def _names(names: Sequence[str]) -> tuple[str, ...]:
    if not names:
        raise ConfigError('names', 'at least one neighbour name is needed: ranges are '
                          'published on range/<name>')
    if len(set(names)) != len(names):
        raise ConfigError('names', f'names must be unique, got {list(names)}')
    for name in names:
        if not valid_topic_token(name):
            raise ConfigError('names', f'{name!r} is not a valid topic name token (letters, '
                              'digits and _, not starting with a digit)')
    return tuple(names)


def _ids(ids: Sequence[str], names: tuple[str, ...], with_id_field: bool) -> dict[str, str]:
    if not with_id_field:
        if ids:
            raise ConfigError('ids', 'must be empty when id_field is empty (the message is '
                              'the range of the one neighbour in names)')
        if len(names) != 1:
            raise ConfigError('names', 'without id_field the message holds one range: give '
                              f'exactly one name, got {len(names)}')
        return {}
    if len(ids) != len(names):
        raise ConfigError('ids', f'needs one id per name: {len(ids)} ids for {len(names)} '
                          'names')
    if len(set(ids)) != len(ids):
        raise ConfigError('ids', f'ids must be unique, got {list(ids)}')
    return dict(zip(ids, names))


__all__ = ['FieldType', 'RangeMapping', 'Reading', 'Readings', 'id_text', 'parse_type',
           'read_path', 'resolve_path', 'split_path']
