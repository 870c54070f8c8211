"""
The manoeuvre classes of a sweep: how each trial's formation moves, drawn per trial.

``--manoeuvres`` names one or more classes (:data:`MANOEUVRE_CLASSES`; ``mixed`` = all five);
each trial draws one of them uniformly, then its parameters, uniformly in these ranges:

===========  ==================================================================================
straight     the base's motion, unchanged (the default, the sweep as before): the constant
             ``formation_velocity`` of the paper, or the file's own path if it has one
arc          a constant turn, left or right: ``[T, s, +-s/R]`` with radius R in 10-40 m and
             speed s in 0.2-0.5 m/s, the shape translating (``formation_rotates`` false)
steps        45-degree heading steps turned over 1 s every 10 s, alternately left and right
             (which first is drawn), at s in 0.2-0.4 m/s:
             ``[9, s, 0, 1, s, +-pi/4, 9, s, 0, 1, s, -+pi/4]``, repeated
stop_go      10 s at s in 0.2-0.6 m/s, then a stop of 2-5 s: ``[10, s, 0, T_stop, 0, 0]``,
             repeated
rotating     a convoy on an arc: ``formation_rotates`` true, R in 15-40 m, s in 0.2-0.4 m/s
===========  ==================================================================================

``T`` is the run's duration. Every path starts heading along the base's ``formation_velocity``
(its magnitude is then unused). A :class:`Manoeuvre` holds the class, the path and the drawn
parameters, and gives the columns of the trial's rows (:meth:`Manoeuvre.columns`).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Sequence

import numpy as np

from formation_keeper.core.config import ScenarioConfig

#: The classes ``--manoeuvres`` may name, in the order of the per-class table.
MANOEUVRE_CLASSES = ('straight', 'arc', 'steps', 'stop_go', 'rotating')
#: What ``--manoeuvres`` may also name: every class.
MIXED = 'mixed'
#: The default: the base's motion, as the sweep has always run it.
DEFAULT_MANOEUVRES = ('straight',)

#: Ranges of the drawn parameters (m, m/s, s).
ARC_RADIUS = (10.0, 40.0)
ARC_SPEED = (0.2, 0.5)
STEP_SPEED = (0.2, 0.4)
STEP_ANGLE = math.pi / 4.0      # rad, one heading step
STEP_TURN_TIME = 1.0            # s, the time a step is turned over
STEP_EVERY = 10.0               # s, from one step to the next
STOP_GO_SPEED = (0.2, 0.6)
GO_TIME = 10.0                  # s of motion between stops
STOP_TIME = (2.0, 5.0)
ROTATING_RADIUS = (15.0, 40.0)
ROTATING_SPEED = (0.2, 0.4)

Segments = tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class Manoeuvre:
    """
    One trial's formation motion: its class, its path and the parameters drawn for it.

    ``segments`` / ``repeat`` / ``rotates`` are the ``path_segments``, ``path_repeat`` and
    ``formation_rotates`` of the trial's scenario. The parameters are None where a class has
    none: ``speed`` (m/s), ``radius`` (m, of an arc), ``turn_deg`` (the heading change of a
    step, or of an arc over the run; + = left), ``period`` (s, of a repeated path), ``stop``
    (s, of each stop).
    """

    name: str
    segments: Segments
    repeat: bool
    rotates: bool
    speed: float | None = None
    radius: float | None = None
    turn_deg: float | None = None
    period: float | None = None
    stop: float | None = None

    def columns(self) -> dict[str, Any]:
        """The manoeuvre columns of the trial's rows."""
        return {'manoeuvre': self.name,
                'path_segments': ' '.join(f'{v:.6g}' for seg in self.segments for v in seg),
                'path_repeat': self.repeat, 'rotates': self.rotates, 'speed_mps': self.speed,
                'radius_m': self.radius, 'turn_deg': self.turn_deg, 'period_s': self.period,
                'stop_s': self.stop}


def expand_classes(names: Sequence[str],
                   every: tuple[str, ...] = MANOEUVRE_CLASSES) -> tuple[str, ...]:
    """
    The classes that ``names`` (checked names, ``mixed`` among them maybe) stand for: ``every``
    class (the manoeuvres', or another list's) with ``mixed``.
    """
    if MIXED in names:
        return every
    return tuple(dict.fromkeys(names))


def straight(base: ScenarioConfig) -> Manoeuvre:
    """The base's motion: its constant velocity, or its own path."""
    speed = (None if base.path_segments
             else float(math.hypot(*base.formation_velocity)))
    return Manoeuvre('straight', base.path_segments, base.path_repeat, base.formation_rotates,
                     speed=speed)


def draw_manoeuvre(classes: Sequence[str], rng: np.random.Generator, duration: float,
                   base: ScenarioConfig) -> Manoeuvre:
    """
    Draw a class among ``classes`` (uniformly), then its parameters (module docstring).

    The class is chosen from one uniform number whatever the number of classes, and the
    parameters come next from ``rng``: a trial drawn with ``classes`` ``('arc',)`` has the
    arc that the same trial has with ``mixed`` when it draws an arc.
    """
    name = classes[min(int(rng.random() * len(classes)), len(classes) - 1)]
    if name == 'straight':
        return straight(base)
    if name in ('arc', 'rotating'):
        radius = rng.uniform(*(ARC_RADIUS if name == 'arc' else ROTATING_RADIUS))
        speed = rng.uniform(*(ARC_SPEED if name == 'arc' else ROTATING_SPEED))
        rate = (1.0 if rng.random() < 0.5 else -1.0) * speed / radius
        return Manoeuvre(name, ((duration, speed, rate),), False, name == 'rotating',
                         speed=speed, radius=radius, turn_deg=math.degrees(rate * duration))
    if name == 'steps':
        speed = rng.uniform(*STEP_SPEED)
        turn = (1.0 if rng.random() < 0.5 else -1.0) * STEP_ANGLE / STEP_TURN_TIME
        straight_time = STEP_EVERY - STEP_TURN_TIME
        segments = ((straight_time, speed, 0.0), (STEP_TURN_TIME, speed, turn),
                    (straight_time, speed, 0.0), (STEP_TURN_TIME, speed, -turn))
        return Manoeuvre(name, segments, True, False, speed=speed,
                         turn_deg=math.degrees(turn * STEP_TURN_TIME), period=2.0 * STEP_EVERY)
    if name == 'stop_go':
        speed = rng.uniform(*STOP_GO_SPEED)
        stop = rng.uniform(*STOP_TIME)
        return Manoeuvre(name, ((GO_TIME, speed, 0.0), (stop, 0.0, 0.0)), True, False,
                         speed=speed, turn_deg=0.0, period=GO_TIME + stop, stop=stop)
    raise ValueError(f'unknown manoeuvre class {name!r}')
