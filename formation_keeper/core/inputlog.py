"""
The input log: what the supervisor node saw and did at each control tick, as flat floats.

The node publishes one record per tick on ``~/inputs`` (``std_msgs/Float64MultiArray``);
``formation-keeper replay`` decodes them and feeds the same samples, in the same order, to a
fresh :class:`~formation_keeper.core.supervisor.Supervisor`, which must command the same
velocities to the last bit. This module is the codec both sides import (it knows no ROS
message, only the layout)::

    [t_tick, tick, vx, vy, status_code, count, link_0, t_0, y_0, stamp_0, ..., stamp_{count-1},
     odom_count, t_0, yaw_0, vx_0, vy_0, wz_0, ..., wz_{odom_count-1},
     variance_count, variance_0, ..., variance_{variance_count-1},
     event_count, kind, samples_before, odometry_before, arg_count, arg_0, ..., (per event)]

``tick`` counts the supervisor's ticks from 0; the samples (link, receipt time, value, header
stamp) are those offered since the previous tick, in order; ``status_code`` is
:attr:`Status.code <formation_keeper.core.types.Status.code>`. The odometry block (receipt time,
yaw, twist in the base frame: the arguments of ``Supervisor.add_odometry``) holds the odometry
offered since the previous tick. The variance block holds the variance each sample came with
(``variance_count`` is 0 or ``count``; m^2, as received). The event block holds what changed
the supervisor between samples at run time (docs/algorithm.md Sec. 9.10): ``enable`` (one
argument, 1 or 0), ``reset`` (none), ``reshape`` (the new desired distances, then the nominal
positions, flat); each applied after the first ``samples_before`` samples and
``odometry_before`` odometry messages of the record. The blocks are optional from the end: a
record stops after the last one that holds anything (empty blocks before it are written as a
count of 0), so records without odometry, variances or events, and logs written before these
blocks existed, are the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.types import Status

# Values before the first sample, and values per sample.
HEADER = 6
SAMPLE = 4
ODOM = 5
# Values of an event before its arguments.
EVENT = 4

# The kinds of run-time event, and their codes.
ENABLE = 'enable'
RESET = 'reset'
RESHAPE = 'reshape'
_EVENT_CODES = {ENABLE: 1, RESET: 2, RESHAPE: 3}
_EVENT_KINDS = {code: kind for kind, code in _EVENT_CODES.items()}

Sample = tuple[int, float, float, float]
OdomSample = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class Event:
    """A run-time change of the supervisor, after some of a record's samples and odometry."""

    kind: str
    samples_before: int
    odometry_before: int
    args: tuple[float, ...] = ()


@dataclass(frozen=True)
class Tick:
    """One decoded tick of the input log."""

    t: float
    tick: int
    velocity: tuple[float, float]
    status: str
    samples: tuple[Sample, ...]
    odometry: tuple[OdomSample, ...] = ()
    variances: tuple[float, ...] = ()     # one per sample, or none (all unknown)
    events: tuple[Event, ...] = ()


def encode_inputs(t: float, tick: int, velocity: Sequence[float], status: str,
                  samples: Sequence[Sample],
                  odometry: Sequence[OdomSample] = (), variances: Sequence[float] = (),
                  events: Sequence[Event] = ()) -> list[float]:
    """
    Flatten one tick of the input log (see the module docstring).

    ``variances`` are the samples' variances (one per sample; left out when all are 0).
    """
    out = [float(t), float(tick), float(velocity[0]), float(velocity[1]),
           float(Status.code_of(status)), float(len(samples))]
    for link, ts, y, stamp in samples:
        out.extend((float(link), float(ts), float(y), float(stamp)))
    if any(v != 0.0 for v in variances):
        if len(variances) != len(samples):
            raise ValueError(f'{len(variances)} variances for {len(samples)} samples')
    else:
        variances = ()
    blocks: list[list[float]] = [[float(len(odometry))], [float(len(variances))],
                                 [float(len(events))]]
    for odom in odometry:
        blocks[0].extend(float(v) for v in odom)
    blocks[1].extend(float(v) for v in variances)
    for ev in events:
        blocks[2].extend((float(_EVENT_CODES[ev.kind]), float(ev.samples_before),
                          float(ev.odometry_before), float(len(ev.args))))
        blocks[2].extend(float(v) for v in ev.args)
    used = max((i + 1 for i, block in enumerate(blocks) if block[0] > 0.0), default=0)
    for block in blocks[:used]:
        out.extend(block)
    return out


def decode_inputs(data: Sequence[float]) -> Tick:
    """Inverse of :func:`encode_inputs`; raises FormationKeeperError on a malformed record."""
    if len(data) < HEADER:
        raise FormationKeeperError(f'input-log record too short ({len(data)} values)')
    count = int(data[5])
    end = HEADER + SAMPLE * count
    if count < 0 or len(data) < end:
        raise FormationKeeperError(f'input-log record of {len(data)} values does not hold '
                                   f'{count} samples')
    samples = tuple((int(data[j]), float(data[j + 1]), float(data[j + 2]), float(data[j + 3]))
                    for j in range(HEADER, end, SAMPLE))
    reader = _Blocks(data, end)
    odometry: list[OdomSample] = []
    for _ in range(reader.count('odometry samples')):
        to, yaw, vx, vy, wz = (float(v) for v in reader.take(ODOM))
        odometry.append((to, yaw, vx, vy, wz))
    variances = tuple(float(v) for v in reader.take(reader.count('variances')))
    if variances and len(variances) != count:
        raise FormationKeeperError(f'input-log record holds {len(variances)} variances for '
                                   f'{count} samples')
    events = []
    for _ in range(reader.count('events')):
        code, before, odom_before, n_args = reader.take(EVENT)
        if int(code) not in _EVENT_KINDS or not (0 <= before <= count) or \
                not (0 <= odom_before <= len(odometry)) or n_args < 0:
            raise FormationKeeperError('input-log record holds a malformed event')
        events.append(Event(_EVENT_KINDS[int(code)], int(before), int(odom_before),
                            tuple(float(v) for v in reader.take(int(n_args)))))
    if reader.pos != len(data):
        raise FormationKeeperError(f'input-log record of {len(data)} values has '
                                   f'{len(data) - reader.pos} values left over')
    return Tick(float(data[0]), int(data[1]), (float(data[2]), float(data[3])),
                Status.from_code(int(data[4])), samples, tuple(odometry), variances,
                tuple(events))


class _Blocks:
    """Reads the optional blocks of a record: a count (0 past the end), then its values."""

    def __init__(self, data: Sequence[float], pos: int) -> None:
        self.data = data
        self.pos = pos

    def count(self, what: str) -> int:
        """The next block's count (0 past the end of the record)."""
        if self.pos >= len(self.data):
            return 0
        value = self.data[self.pos]
        self.pos += 1
        if not (value >= 0.0 and value == int(value)):
            raise FormationKeeperError(f'input-log record holds a bad count of {what}: {value}')
        return int(value)

    def take(self, k: int) -> Sequence[float]:
        """The next ``k`` values."""
        if self.pos + k > len(self.data):
            raise FormationKeeperError(f'input-log record of {len(self.data)} values is cut '
                                       'short')
        out = self.data[self.pos:self.pos + k]
        self.pos += k
        return out
