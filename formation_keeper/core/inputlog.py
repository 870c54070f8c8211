"""
The input log: what the supervisor node saw and did at each control tick, as flat floats.

The node publishes one record per tick on ``~/inputs`` (``std_msgs/Float64MultiArray``);
``formation-keeper replay`` decodes them and feeds the same samples, in the same order, to a
fresh :class:`~formation_keeper.core.supervisor.Supervisor`, which must command the same
velocities to the last bit. This module is the codec both sides import (it knows no ROS
message, only the layout)::

    [t_tick, tick, vx, vy, status_code, count, link_0, t_0, y_0, stamp_0, ..., stamp_{count-1},
     odom_count, t_0, yaw_0, vx_0, vy_0, wz_0, ..., wz_{odom_count-1}]

``tick`` counts the supervisor's ticks from 0; the samples (link, receipt time, value, header
stamp) are those offered since the previous tick, in order; ``status_code`` is
:attr:`Status.code <formation_keeper.core.types.Status.code>`. The odometry block (receipt time,
yaw, twist in the base frame: the arguments of ``Supervisor.add_odometry``) holds the odometry
offered since the previous tick; it is left out when there is none, so records of a supervisor
without odometry, and logs written before the block existed, are the same.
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

Sample = tuple[int, float, float, float]
OdomSample = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class Tick:
    """One decoded tick of the input log."""

    t: float
    tick: int
    velocity: tuple[float, float]
    status: str
    samples: tuple[Sample, ...]
    odometry: tuple[OdomSample, ...] = ()


def encode_inputs(t: float, tick: int, velocity: Sequence[float], status: str,
                  samples: Sequence[Sample],
                  odometry: Sequence[OdomSample] = ()) -> list[float]:
    """Flatten one tick of the input log (see the module docstring)."""
    out = [float(t), float(tick), float(velocity[0]), float(velocity[1]),
           float(Status.code_of(status)), float(len(samples))]
    for link, ts, y, stamp in samples:
        out.extend((float(link), float(ts), float(y), float(stamp)))
    if odometry:
        out.append(float(len(odometry)))
        for odom in odometry:
            out.extend(float(v) for v in odom)
    return out


def decode_inputs(data: Sequence[float]) -> Tick:
    """Inverse of :func:`encode_inputs`; raises FormationKeeperError on a malformed record."""
    if len(data) < HEADER:
        raise FormationKeeperError(f'input-log record too short ({len(data)} values)')
    count = int(data[5])
    end = HEADER + SAMPLE * count
    odom_count = int(data[end]) if count >= 0 and len(data) > end else 0
    if count < 0 or odom_count < 0 or \
            len(data) != end + (1 + ODOM * odom_count if len(data) > end else 0):
        raise FormationKeeperError(f'input-log record of {len(data)} values does not hold '
                                   f'{count} samples and {odom_count} odometry samples')
    samples = tuple((int(data[j]), float(data[j + 1]), float(data[j + 2]), float(data[j + 3]))
                    for j in range(HEADER, end, SAMPLE))
    odometry = tuple((float(data[j]), float(data[j + 1]), float(data[j + 2]),
                      float(data[j + 3]), float(data[j + 4]))
                     for j in range(end + 1, end + 1 + ODOM * odom_count, ODOM))
    return Tick(float(data[0]), int(data[1]), (float(data[2]), float(data[3])),
                Status.from_code(int(data[4])), samples, odometry)
