"""
Serialized messages of the supervisor's control loop, built without message objects.

rclpy publishes a message object by converting it field by field into C; for the labelled
``~/state`` array (some 60 ``MultiArrayDimension`` entries, each a Python object with a string)
that conversion, and building the objects, cost more than the whole control tick. Its layout
never changes while the node runs, so :class:`Float64ArrayWire` serializes it once and then
writes only the data; :class:`TwistWire` writes ``cmd_vel`` likewise. ``Publisher.publish``
takes the bytes as they are (rclpy's ``publish_raw``): the same bytes on the wire as rclpy's
own serialization, for any subscriber and for the recorder. The other way, :class:`RangeWire`
reads the fields of a ``sensor_msgs/Range`` the supervisor uses from the bytes of a raw
subscription: rclpy's own conversion builds a message, its header and its stamp as Python
objects first, about 30 us for each of three ranges per control period.

The encoding is the one ROS 2's rmw serializes with, plain CDR (XCDR1) in little endian: a
4-byte encapsulation header, then each field aligned to its size relative to the end of that
header, strings as a ``uint32`` length with the terminating NUL, sequences as a ``uint32`` count
followed by the elements. Each writer checks itself at construction by decoding its own bytes
with rclpy's deserializer and comparing with what it was given (:meth:`Float64ArrayWire.
verified`); the node falls back to message objects if a check fails, so a middleware with
another encoding is never sent a wrong message.
"""

from __future__ import annotations

from dataclasses import replace
import math
import struct
from typing import Any, Sequence

from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from numpy.typing import NDArray
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Range
from std_msgs.msg import Float64MultiArray, MultiArrayLayout

from formation_keeper.nodes.conversions import classify_range, range_sample, RangeSample, VALID

FloatArray = NDArray[np.float64]

# Plain CDR, little endian (the encapsulation header's representation identifier, options 0).
CDR_LE = b'\x00\x01\x00\x00'
_U32 = struct.Struct('<I')
_TWIST = struct.Struct('<6d')
_STAMP = struct.Struct('<iI')
_STAMP_AND_FRAME = struct.Struct('<iII')
_RANGE_FIELDS = struct.Struct('<5f')    # field_of_view, min_range, max_range, range, variance


def _pad(offset: int, alignment: int) -> bytes:
    """Zero bytes that align ``offset`` (from the end of the encapsulation header)."""
    return b'\x00' * (-offset % alignment)


def _string(out: bytearray, text: str) -> None:
    """Append a CDR string (aligned length, bytes, NUL) to ``out``."""
    out += _pad(len(out), 4)
    data = text.encode('utf-8') + b'\x00'
    out += _U32.pack(len(data)) + data


class Float64ArrayWire:
    """``std_msgs/Float64MultiArray`` with a fixed ``layout``: serialized once, data per call."""

    def __init__(self, layout: MultiArrayLayout | None = None) -> None:
        self.layout = layout if layout is not None else MultiArrayLayout()
        body = bytearray()
        body += _U32.pack(len(self.layout.dim))
        for dim in self.layout.dim:
            _string(body, dim.label)
            body += _pad(len(body), 4)
            body += struct.pack('<II', dim.size, dim.stride)
        body += _pad(len(body), 4) + _U32.pack(self.layout.data_offset)
        self._head = CDR_LE + bytes(body)
        # The data's count, then its doubles aligned to 8.
        self._data_pad = _pad(len(body) + 4, 8)

    def encode(self, data: FloatArray | Sequence[float]) -> bytes:
        """The serialized message with ``data`` (float64, in order)."""
        values = np.ascontiguousarray(data, dtype='<f8')
        if not values.size:
            return self._head + _U32.pack(0)
        return self._head + _U32.pack(values.size) + self._data_pad + values.tobytes()

    def message(self, data: FloatArray | Sequence[float]) -> Float64MultiArray:
        """The same as a message object (for a middleware this writer does not match)."""
        return Float64MultiArray(layout=self.layout, data=[float(v) for v in data])

    def verified(self, sizes: Sequence[int] = (0, 1, 3, 60)) -> bool:
        """Whether rclpy decodes :meth:`encode` back to the layout and data, at ``sizes``."""
        rng = np.random.default_rng(0)
        try:
            for size in sizes:
                values = rng.standard_normal(size)
                msg = deserialize_message(self.encode(values), Float64MultiArray)
                if msg.layout != self.layout or not np.array_equal(np.asarray(msg.data),
                                                                    values):
                    return False
        except Exception:  # noqa: BLE001 - any failure to decode means: do not use it
            return False
        return True


class TwistWire:
    """
    ``geometry_msgs/Twist`` (or ``TwistStamped`` in ``frame_id``) of a base twist
    ``(linear.x, linear.y, angular.z)``, every other field 0.
    """

    def __init__(self, stamped: bool, frame_id: str = '') -> None:
        self.stamped = stamped
        self.frame_id = frame_id
        frame = bytearray(8)               # after the stamp: the frame id, then the twist
        _string(frame, frame_id)
        frame += _pad(len(frame), 8)
        self._frame = bytes(frame[8:])

    def encode(self, twist: Sequence[float], t: float = 0.0) -> bytes:
        """The serialized command; ``t`` (s) is the stamp of a ``TwistStamped``."""
        body = _TWIST.pack(float(twist[0]), float(twist[1]), 0.0, 0.0, 0.0, float(twist[2]))
        if not self.stamped:
            return CDR_LE + body
        ns = max(int(round(t * 1e9)), 0)
        return CDR_LE + _STAMP.pack(ns // 1_000_000_000, ns % 1_000_000_000) + self._frame + body

    def verified(self) -> bool:
        """Whether rclpy decodes :meth:`encode` back to the twist, stamp and frame."""
        try:
            for twist, t in (((0.5, -0.25, 0.125), 12.345678901), ((-1e-300, 3.0, math.pi), 0.0)):
                msg: Any = deserialize_message(self.encode(twist, t),
                                               TwistStamped if self.stamped else Twist)
                tw = msg.twist if self.stamped else msg
                got = (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y,
                       tw.angular.z)
                if got != (twist[0], twist[1], 0.0, 0.0, 0.0, twist[2]):
                    return False
                if self.stamped:
                    ns = max(int(round(t * 1e9)), 0)
                    if (msg.header.stamp.sec, msg.header.stamp.nanosec) != divmod(
                            ns, 1_000_000_000) or msg.header.frame_id != self.frame_id:
                        return False
        except Exception:  # noqa: BLE001 - any failure to decode means: do not use it
            return False
        return True


class RangeWire:
    """
    The :class:`~formation_keeper.nodes.conversions.RangeSample` of a serialized
    ``sensor_msgs/Range``, read from its bytes: header stamp, frame id (skipped),
    ``radiation_type``, then ``field_of_view``, ``min_range``, ``max_range``, ``range``,
    ``variance`` as float32.
    """

    @staticmethod
    def fields(data: bytes) -> tuple[float, float, float, float, float] | None:
        """
        ``(stamp, min_range, max_range, range, variance)`` of ``data``; None unless it is
        little-endian CDR.
        """
        if data[:4] != CDR_LE:
            return None
        sec, nanosec, frame = _STAMP_AND_FRAME.unpack_from(data, 4)
        offset = 12 + frame + 1                 # after the frame id and radiation_type
        offset += -offset % 4
        _, low, high, value, variance = _RANGE_FIELDS.unpack_from(data, 4 + offset)
        return float(sec) + 1e-9 * float(nanosec), low, high, value, variance

    def sample(self, data: bytes) -> RangeSample:
        """The sample of ``data``, the same as ``range_sample`` of its message."""
        fields = self.fields(data)
        if fields is None:          # another encoding: rclpy's own deserializer
            return range_sample(deserialize_message(data, Range))
        stamp, low, high, value, variance = fields
        flag = classify_range(value, low, high)
        return RangeSample(value if flag == VALID else math.nan, stamp, flag, variance)

    def verified(self) -> bool:
        """Whether :meth:`sample` equals ``range_sample`` of rclpy's decoding, for probes."""
        probes = [(frame, value, variance)
                  for frame in ('', 'a', 'uwb', 'base_link', 'abcdefgh')
                  for value in (2.5, 0.01, 500.0, math.inf, -math.inf, math.nan)
                  for variance in (0.0, 0.0025, -1.0)]
        try:
            for frame, value, variance in probes:
                msg = Range(radiation_type=Range.ULTRASOUND, field_of_view=0.1,
                            min_range=0.05, max_range=200.0, range=value, variance=variance)
                msg.header.frame_id = frame
                msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_123, 456_789_012
                data = serialize_message(msg)
                got, want = self.sample(data), range_sample(deserialize_message(data, Range))
                same_value = got.value == want.value or (math.isnan(got.value)
                                                         and math.isnan(want.value))
                if self.fields(data) is None or not same_value or \
                        replace(got, value=0.0) != replace(want, value=0.0):
                    return False
        except Exception:  # noqa: BLE001 - any failure to decode means: do not use it
            return False
        return True
