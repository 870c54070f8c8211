"""
The actuator side of a tick: the speed limit and the saturation guard (beyond the paper).

:meth:`CommandLimiter.limit` turns the controller's new command ``u_0`` into the command the
robot gets: scaled to ``max_speed`` when it is faster (the estimator is then driven by the rate
actually applied, docs/algorithm.md Sec. 9.5), or cut by the guard.

The guard, a two-state machine (*watching*, *armed*): at a constant saturated velocity the
applied rate is zero, so the estimator receives no excitation; the monitoring signals of ``G``
and of a wrong candidate such as ``-G`` then stay equal and a wrong estimate can drive the robot
away at full speed indefinitely (seen in sweeps: 120 m from a 20 m start). After
``saturation_guard_time`` s saturated with ``||e||`` above its value when the saturation began
(:meth:`CommandLimiter.observe`), the guard arms; the next step's command is then
``saturation_guard_factor`` times the previous one, and the guard disarms. That change of
velocity excites the estimator and the monitor tells the candidates apart.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class CommandLimiter:
    """Speed limit and saturation guard of agent 0's command (see the module docstring)."""

    def __init__(self, max_speed: float, guard_time: float, guard_factor: float,
                 max_acceleration: float = 0.0) -> None:
        self.max_speed = max_speed
        self.max_acceleration = max_acceleration
        self.guard_time = guard_time
        self.guard_factor = guard_factor
        self.reset(clear_counters=True)

    def reset(self, clear_counters: bool = False) -> None:
        """Back to *watching*, nothing saturated; the brake count survives unless asked."""
        if clear_counters:
            self.brakes = 0
        self.armed = False
        self._since = math.nan
        self._error_at_start = math.inf

    def limit(self, u_prev: FloatArray, u_new: FloatArray,
              h: float = 0.0) -> tuple[FloatArray | None, bool]:
        """
        The command to apply instead of ``u_new`` (None: ``u_new`` as it is), and saturation.

        Armed, the guard brakes to ``guard_factor * u_prev`` and disarms (not counted as
        saturated); otherwise a command faster than ``max_speed`` is scaled down to it. Then,
        with ``max_acceleration``, a change from ``u_prev`` larger than ``max_acceleration h``
        is cut to it (not counted as saturated: a changing command excites the estimator).
        """
        applied, saturated = self._limit_speed(u_prev, u_new)
        amax = self.max_acceleration
        if amax > 0.0 and h > 0.0:
            target = u_new if applied is None else applied
            dx, dy = float(target[0] - u_prev[0]), float(target[1] - u_prev[1])
            change = math.hypot(dx, dy)
            if change > amax * h:
                return u_prev + np.array([dx, dy]) * (amax * h / change), saturated
        return applied, saturated

    def _limit_speed(self, u_prev: FloatArray,
                     u_new: FloatArray) -> tuple[FloatArray | None, bool]:
        if self.armed:
            self.armed = False
            return u_prev * self.guard_factor, False
        vmax = self.max_speed
        if vmax > 0.0:
            speed = math.hypot(u_new[0], u_new[1])
            if speed > vmax:
                return u_new * (vmax / speed), True
        return None, False

    def observe(self, t: float, saturated: bool, e: FloatArray) -> None:
        """After a step at ``t`` with error ``e``: arm if long saturated while ``||e||`` grew."""
        if self.guard_time <= 0.0 or not saturated:
            self._since = math.nan
            return
        error_norm = float(np.linalg.norm(e))
        if math.isnan(self._since):
            self._since, self._error_at_start = t, error_norm
        elif t - self._since >= self.guard_time and error_norm > self._error_at_start:
            self.armed = True
            self.brakes += 1
            self._since = math.nan
