"""
Messages to arrays and back: the one module that knows both ROS messages and the core's types.

Conventions (REP 103, REP 105, REP 117):

* Times are float seconds of the node's clock; stamps are ``builtin_interfaces/Time``.
* ``sensor_msgs/Range`` follows REP 117: ``-Inf`` = closer than ``min_range``, ``+Inf`` = no
  return, ``NaN`` = measurement error; finite values outside ``[min_range, max_range]`` are
  invalid too. The message bounds are applied only when the publisher set them
  (``0 <= min_range < max_range``); the supervisor's own ``min_range``/``max_range`` are applied
  by the core in any case.
* Range has no radio type. Our UWB ranges carry ``radiation_type = ULTRASOUND`` (0, the default
  value) by convention; consumers must not infer the physics from it. ``field_of_view = 0``
  (a point-to-point range) and ``variance`` is the noise variance in m^2 (0 = unknown). A
  received variance is passed on as it is: the core uses a positive one and counts a negative
  or non-finite one as bad, taking it as unknown (``core/links.py``), so that the input log
  holds what arrived and ``replay`` counts the same.
* Velocities are ``[vx, vy]`` in m/s in agent 0's own frame (REP 103: x forward, y left).
* The supervisor's state is a ``std_msgs/Float64MultiArray`` whose elements are named by its
  layout: ``dim[0]`` is ``('state', N, N)`` and ``dim[1 + i]`` is ``(label_i, 1, 1)``, so the
  sizes still multiply to ``N`` and ``data[i]`` is called ``dim[1 + i].label``
  (:func:`multiarray_to_dict` reads it back).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from numpy.typing import NDArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Range
from std_msgs.msg import (
    ColorRGBA,
    Float64,
    Float64MultiArray,
    MultiArrayDimension,
    MultiArrayLayout,
)
from visualization_msgs.msg import Marker, MarkerArray

from formation_keeper.core.links import LinkStats
from formation_keeper.core.supervisor import SupervisorState
from formation_keeper.core.types import Status

FloatArray = NDArray[np.float64]


# REP 117 classification of a range sample.
VALID = 'valid'
NOT_A_NUMBER = 'nan'          # measurement error
TOO_CLOSE = 'too_close'       # -Inf
NO_RETURN = 'no_return'       # +Inf
BELOW_MIN = 'below_min'       # finite, below the message's min_range
ABOVE_MAX = 'above_max'       # finite, above the message's max_range

# The radiation type our UWB ranges carry (Range has no radio type; see the module docstring).
UWB_RADIATION_TYPE = Range.ULTRASOUND

# Marker look (m, RGBA).
AGENT_DIAMETER = 0.4
LINE_WIDTH = 0.05
AGENT0_COLOR = (0.1, 0.4, 1.0, 1.0)
NEIGHBOR_COLOR = (0.6, 0.6, 0.6, 1.0)
LINK_COLOR = (0.2, 0.8, 0.2, 0.8)
MARKER_NAMESPACE = 'formation'


# ------------------------------------------------------------------------------------- time
def seconds_to_time(t: float) -> Time:
    """Float seconds to a stamp (non-negative; negative times clamp to zero)."""
    ns = max(int(round(t * 1e9)), 0)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_to_seconds(stamp: Time) -> float:
    """A stamp to float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def clock_message(t: float) -> Clock:
    """A ``/clock`` message at ``t`` seconds."""
    return Clock(clock=seconds_to_time(t))


# ----------------------------------------------------------------------------------- ranges
@dataclass(frozen=True)
class RangeSample:
    """One received range: value (NaN unless valid), header stamp, REP 117 class, variance."""

    value: float
    stamp: float
    flag: str
    variance: float = 0.0

    @property
    def valid(self) -> bool:
        """Whether the range may be used."""
        return self.flag == VALID


def classify_range(value: float, min_range: float, max_range: float) -> str:
    """REP 117 class of ``value`` given the message's bounds (ignored when unset)."""
    if math.isnan(value):
        return NOT_A_NUMBER
    if value == -math.inf:
        return TOO_CLOSE
    if value == math.inf:
        return NO_RETURN
    bounded = 0.0 <= min_range < max_range and math.isfinite(max_range)
    if bounded and value < min_range:
        return BELOW_MIN
    if bounded and value > max_range:
        return ABOVE_MAX
    return VALID


def range_sample(msg: Range) -> RangeSample:
    """``sensor_msgs/Range`` to a :class:`RangeSample` (value NaN when flagged)."""
    value = float(msg.range)
    flag = classify_range(value, float(msg.min_range), float(msg.max_range))
    return RangeSample(value if flag == VALID else math.nan, time_to_seconds(msg.header.stamp),
                       flag, float(msg.variance))


def range_message(value: float, t: float, frame_id: str, min_range: float, max_range: float,
                  variance: float) -> Range:
    """
    A measured range as ``sensor_msgs/Range``, REP 117 encoded.

    Values below ``min_range`` become ``-Inf`` (too close), above ``max_range`` ``+Inf`` (no
    return), NaN stays NaN (error).
    """
    if math.isfinite(value):
        if value < min_range:
            value = -math.inf
        elif value > max_range:
            value = math.inf
    msg = Range(radiation_type=UWB_RADIATION_TYPE, field_of_view=0.0,
                min_range=float(min_range), max_range=float(max_range), range=float(value),
                variance=float(variance))
    msg.header.stamp = seconds_to_time(t)
    msg.header.frame_id = frame_id
    return msg


# ------------------------------------------------------------------------------- velocities
def base_twist_to_twist(twist: Sequence[float]) -> Twist:
    """``(linear.x, linear.y, angular.z)`` to a ``Twist`` (every other field exactly 0)."""
    msg = Twist()
    msg.linear.x = float(twist[0])
    msg.linear.y = float(twist[1])
    msg.angular.z = float(twist[2])
    return msg


def base_twist_to_twist_stamped(twist: Sequence[float], t: float,
                                frame_id: str) -> TwistStamped:
    """``(linear.x, linear.y, angular.z)`` to a ``TwistStamped`` at ``t`` in ``frame_id``."""
    msg = TwistStamped(twist=base_twist_to_twist(twist))
    msg.header.stamp = seconds_to_time(t)
    msg.header.frame_id = frame_id
    return msg


def twist_to_base_twist(msg: Twist) -> tuple[float, float, float]:
    """A ``Twist`` to ``(linear.x, linear.y, angular.z)`` (may be non-finite)."""
    return float(msg.linear.x), float(msg.linear.y), float(msg.angular.z)


def quaternion_yaw(q: Quaternion) -> float:
    """The yaw (rotation about z, rad) of a quaternion; NaN if it is not finite or zero."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if not all(math.isfinite(v) for v in (x, y, z, w)) or x == y == z == w == 0.0:
        return math.nan
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_sample(msg: Odometry) -> tuple[float, float, float, float]:
    """``(yaw, vx, vy, wz)`` of an ``Odometry``: pose yaw, twist in the child frame."""
    tw = msg.twist.twist
    return (quaternion_yaw(msg.pose.pose.orientation), float(tw.linear.x),
            float(tw.linear.y), float(tw.angular.z))


def odometry_message(position: Sequence[float], yaw: float, twist: Sequence[float], t: float,
                     frame_id: str = 'odom', child_frame_id: str = 'base_link') -> Odometry:
    """An ``Odometry`` (REP 105: pose in ``frame_id``, twist in ``child_frame_id``)."""
    msg = Odometry()
    msg.header.stamp = seconds_to_time(t)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position = Point(x=float(position[0]), y=float(position[1]), z=0.0)
    msg.pose.pose.orientation = yaw_quaternion(yaw)
    msg.twist.twist = base_twist_to_twist(twist)
    return msg


def twist_to_velocity(msg: Twist) -> FloatArray:
    """A ``Twist`` to ``[vx, vy]`` (its planar linear part; may be non-finite)."""
    return np.array([float(msg.linear.x), float(msg.linear.y)])


# ---------------------------------------------------------------------------- state array
def state_labels(names: Sequence[str], n_e: int) -> list[str]:
    """Names of the elements of :func:`state_vector` for neighbours ``names``, ``e`` of dim n_e."""
    labels = ['t', 'status', 'vx', 'vy', 'rate_x', 'rate_y', 'saturated']
    labels += [f'g_hat_{i}{j}' for i in range(n_e) for j in range(2)]
    labels += ['monitor_signal', 'time_since_switch', 'switches']
    labels += [f'e_{i}' for i in range(n_e)]
    labels += [f'e_hat_{i}' for i in range(n_e)]
    for name in names:
        labels += [f'age_{name}', f'held_{name}', f'accepted_{name}', f'gated_{name}',
                   f'invalid_{name}']
    return labels + ['fine_mode', 'track_mode', 'heading', 'odom_age', 'cmd_linear_x',
                     'cmd_linear_y', 'cmd_angular_z', 'enabled', 'restarts', 'reshapes']


def state_vector(state: SupervisorState) -> FloatArray:
    """A :class:`SupervisorState` as one flat float vector (order of :func:`state_labels`)."""
    head = [state.t, float(Status.code_of(state.status)), *state.velocity, *state.rate,
            float(state.saturated)]
    mid = [state.monitor_signal, state.time_since_switch, float(state.switches)]
    links: list[float] = []
    for age, s in zip(state.link_ages, state.links):
        links += [age, s.held, float(s.accepted), float(s.gated), float(s.invalid)]
    return np.concatenate([np.asarray(head, dtype=float), state.g_hat.ravel(),
                           np.asarray(mid, dtype=float), state.e.ravel(), state.e_hat.ravel(),
                           np.asarray(links, dtype=float),
                           [float(state.fine_mode), float(state.gain_mode in ('track', 'sprint')),
                            state.heading, state.odom_age, *state.twist, float(state.enabled),
                            float(state.restarts), float(state.reshapes)]])


def state_layout(names: Sequence[str], n_e: int) -> MultiArrayLayout:
    """The layout of the state array (see the module docstring): the same at every tick."""
    labels = state_labels(names, n_e)
    layout = MultiArrayLayout(data_offset=0)
    layout.dim = [MultiArrayDimension(label='state', size=len(labels), stride=len(labels))]
    layout.dim += [MultiArrayDimension(label=label, size=1, stride=1) for label in labels]
    return layout


def state_to_multiarray(state: SupervisorState, names: Sequence[str]) -> Float64MultiArray:
    """A :class:`SupervisorState` as a labelled ``Float64MultiArray`` (see module docstring)."""
    return Float64MultiArray(layout=state_layout(names, int(state.e.shape[0])),
                             data=state_vector(state).tolist())


def multiarray_to_dict(msg: Float64MultiArray) -> dict[str, float]:
    """Read a labelled state array back into ``{label: value}``."""
    labels = [d.label for d in msg.layout.dim[1:]]
    return dict(zip(labels, (float(v) for v in msg.data)))


# ---------------------------------------------------------------------------- diagnostics
def _fmt(value: float) -> str:
    return f'{value:.6g}'


def _matrix(m: FloatArray) -> str:
    rows = ('[' + ', '.join(_fmt(float(v)) for v in row) + ']' for row in np.atleast_2d(m))
    return '[' + ', '.join(rows) + ']'


def diagnostic_values(state: SupervisorState, names: Sequence[str],
                      extra: Mapping[str, str] | None = None) -> list[KeyValue]:
    """Key/values of the supervisor's diagnostic status (per link: age, counts)."""
    values = [
        ('status', state.status),
        ('g_hat', _matrix(state.g_hat)),
        ('monitor signal', _fmt(state.monitor_signal)),
        ('time since last switch [s]', _fmt(state.time_since_switch)),
        ('switches', str(state.switches)),
        ('command vx [m/s]', _fmt(float(state.velocity[0]))),
        ('command vy [m/s]', _fmt(float(state.velocity[1]))),
        ('saturated', str(state.saturated).lower()),
        ('gains', state.gain_mode),
        ('base command [linear.x, linear.y, angular.z]',
         '[' + ', '.join(_fmt(v) for v in state.twist) + ']'),
        ('heading from start [rad]', _fmt(state.heading)),
        ('enabled', str(state.enabled).lower()),
        ('resets by request', str(state.restarts)),
        ('reshapes', str(state.reshapes)),
    ]
    if not math.isnan(state.odom_age):
        values.append(('odom age [s]', _fmt(state.odom_age)))
    for name, age, s in zip(names, state.link_ages, state.links):
        values += [
            (f'{name} age [s]', _fmt(age)),
            (f'{name} range [m]', _fmt(s.held)),
            (f'{name} accepted', str(s.accepted)),
            (f'{name} gated', str(s.gated)),
            (f'{name} invalid', str(s.invalid)),
            (f'{name} out of order', str(s.out_of_order)),
            (f'{name} bad variance', str(s.bad_variance)),
            (f'{name} reported sigma [m]', _fmt(s.sigma)),
        ]
    values += list((extra or {}).items())
    return [KeyValue(key=k, value=v) for k, v in values]


def gated_fractions(now: Sequence[LinkStats], before: Sequence[LinkStats]) -> list[float]:
    """Per link, the fraction of valid samples gated since ``before`` (0 when none arrived)."""
    out = []
    for a, b in zip(now, before):
        gated = a.gated - b.gated
        total = gated + a.accepted - b.accepted
        out.append(gated / total if total > 0 else 0.0)
    return out


def supervisor_level(state: SupervisorState, names: Sequence[str], stale_timeout: float,
                     gated: Sequence[float], gated_warn: float, time_reset: bool,
                     command_fault: bool, stale_episode: bool = False,
                     disabled_by: str = 'request (~/enable)') -> tuple[bytes, str]:
    """
    The diagnostic level and message of the supervisor.

    STALE with a stale link (the command is zero); OK while disabled (by ``disabled_by``: the
    robot stands still as asked), WARN if a link is silent meanwhile; ERROR if the node had to
    replace a non-finite command; WARN while waiting for the first ranges, after a time reset,
    when the command is saturated or a link's gated fraction exceeds ``gated_warn``, or when a
    link went stale and came back within the period (``stale_episode``); else OK.
    """
    if state.status == Status.DISABLED:
        message = f'disabled by {disabled_by}: commanding zero, integrators frozen'
        silent = [n for n, age in zip(names, state.link_ages) if not age <= stale_timeout]
        if silent:
            return DiagnosticStatus.WARN, (f'{message}; no range for more than '
                                           f'{stale_timeout:g} s from {", ".join(silent)}')
        return DiagnosticStatus.OK, message
    if state.status == Status.STALE:
        stale = [n for n, age in zip(names, state.link_ages) if not age <= stale_timeout]
        what = [f'no range for more than {stale_timeout:g} s from {", ".join(stale)}'] \
            if stale else []
        if not state.odom_age <= stale_timeout and not math.isnan(state.odom_age):
            what.append(f'no odom for more than {stale_timeout:g} s')
        return DiagnosticStatus.STALE, '; '.join(what or ['stale']) + ': commanding zero'
    if command_fault:
        return DiagnosticStatus.ERROR, 'non-finite command replaced by zero'
    warnings = []
    if state.status == Status.WAITING:
        missing = [n for n, s in zip(names, state.links) if not math.isfinite(s.held)]
        warnings.append('waiting for the first range from ' + ', '.join(missing) if missing
                        else 'every link has delivered: starting')
    if stale_episode:
        warnings.append('a link went stale (zero command) during the last period')
    if time_reset or state.status == Status.TIME_RESET:
        warnings.append('time went backwards: state reset')
    if state.saturated:
        warnings.append('command saturated at max_speed')
    high = [f'{n} {100 * f:.0f}%' for n, f in zip(names, gated) if f > gated_warn]
    if high:
        warnings.append('many ranges gated as outliers: ' + ', '.join(high))
    if warnings:
        return DiagnosticStatus.WARN, '; '.join(warnings)
    return DiagnosticStatus.OK, 'converging'


def diagnostic_status(name: str, hardware_id: str, level: bytes, message: str,
                      values: list[KeyValue]) -> DiagnosticStatus:
    """Assemble a ``DiagnosticStatus`` (``level`` one of the DiagnosticStatus constants)."""
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=values)


# ------------------------------------------------------------------------- truth, markers
def yaw_quaternion(yaw: float) -> Quaternion:
    """A rotation by ``yaw`` about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def pose_stamped(position: FloatArray, yaw: float, t: float, frame_id: str) -> PoseStamped:
    """A planar pose ``(x, y, yaw)`` at ``t`` in ``frame_id``."""
    msg = PoseStamped(pose=Pose(position=Point(x=float(position[0]), y=float(position[1]),
                                               z=0.0),
                                orientation=yaw_quaternion(yaw)))
    msg.header.stamp = seconds_to_time(t)
    msg.header.frame_id = frame_id
    return msg


def float64(value: float) -> Float64:
    """A ``std_msgs/Float64``."""
    return Float64(data=float(value))


def _color(rgba: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def formation_markers(agent0: FloatArray, neighbors: FloatArray, t: float,
                      frame_id: str) -> MarkerArray:
    """Spheres for agent 0 (id 0) and each neighbour (ids 1..n), lines from agent 0 to them."""
    stamp = seconds_to_time(t)
    markers = []
    points = [agent0] + list(neighbors)
    for i, p in enumerate(points):
        m = Marker(ns=MARKER_NAMESPACE, id=i, type=Marker.SPHERE, action=Marker.ADD)
        m.header.stamp = stamp
        m.header.frame_id = frame_id
        m.pose.position = Point(x=float(p[0]), y=float(p[1]), z=0.0)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = AGENT_DIAMETER
        m.color = _color(AGENT0_COLOR if i == 0 else NEIGHBOR_COLOR)
        markers.append(m)
    lines = Marker(ns=MARKER_NAMESPACE, id=len(points), type=Marker.LINE_LIST,
                   action=Marker.ADD)
    lines.header.stamp = stamp
    lines.header.frame_id = frame_id
    lines.pose.orientation.w = 1.0
    lines.scale.x = LINE_WIDTH
    lines.color = _color(LINK_COLOR)
    start = Point(x=float(agent0[0]), y=float(agent0[1]), z=0.0)
    for p in neighbors:
        lines.points += [start, Point(x=float(p[0]), y=float(p[1]), z=0.0)]
    markers.append(lines)
    return MarkerArray(markers=markers)
