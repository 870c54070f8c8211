"""
When the supervisor node ticks and which ticks publish what: plain arithmetic, no ROS.

A tick is one :meth:`Supervisor.update <formation_keeper.core.supervisor.Supervisor.update>`
and its ``cmd_vel`` (docs/algorithm.md Sec. 9.1). The node ticks on its control timer and, with
``tick_on_range``, as soon as a range arrives (:class:`RangeTicks`), so that with
``error_hold: latest`` the command reflects a sample within the time of one callback instead
of up to a control period later; the control timer then runs only after a control period
without a tick (the stale watchdog of Sec. 9.8 keeps its timing). A range's tick runs
``range_tick_delay`` after its arrival, so that the ranges of a burst (a driver that sends
every link at once) share one tick and one command, and never sooner than
``min_tick_interval`` after the previous tick, which bounds the tick rate.

:class:`RateDecimator` picks the ticks that publish a topic at a lower rate (``~/state`` at
``state_rate``): the first tick at or after each period of a fixed grid, a quarter period
early allowed, so that a timer's jitter does not skip periods.
"""

from __future__ import annotations

import math

# A tick may publish a decimated topic this fraction of its period ahead of its grid (a timer
# that fires a little early relative to the first tick does not skip a period).
DECIMATION_SLACK = 0.25


class RangeTicks:
    """
    Whether a range arrival ticks now, later, or joins a tick already due.

    A range that finds no tick due asks for one ``delay`` s after its arrival (0: at once), so
    that the ranges arriving within ``delay`` (a burst sent together) share it, and never
    sooner than ``min_interval`` after the previous tick (a bound on the tick rate); a range
    that finds a tick due is taken in by it. Times are the caller's steady clock
    (``time.monotonic``), in s.
    """

    def __init__(self, min_interval: float, delay: float = 0.0) -> None:
        self.min_interval = float(min_interval)
        self.delay = float(delay)
        self.last_tick = -math.inf
        self.pending = False

    def on_range(self, now: float) -> float | None:
        """
        A range has arrived at ``now``: 0 = tick now, ``d > 0`` = tick in ``d`` s (arm the
        one-shot timer), None = a deferred tick is already due and will take it in.
        """
        if self.pending:
            return None
        wait = max(self.delay, self.last_tick + self.min_interval - now)
        if wait <= 0.0:
            return 0.0
        self.pending = True
        return wait

    def ticked(self, now: float) -> None:
        """A tick (of any trigger) ran at ``now``: it took in every range so far."""
        self.last_tick = now
        self.pending = False


class RateDecimator:
    """
    Which ticks publish a topic at ``rate`` (Hz): the first tick at or after each period.

    ``rate`` 0 publishes nothing. The grid starts at the first tick and continues by whole
    periods; a tick more than a period behind it (a pause, time going backwards) restarts it.
    """

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate if rate > 0.0 else math.inf
        self.enabled = rate > 0.0
        self._next = -math.inf

    def due(self, t: float) -> bool:
        """Whether the tick at ``t`` publishes (and, if so, the grid moves on)."""
        if not self.enabled:
            return False
        period = self.period
        next_t = self._next
        if t < next_t - (1.0 + DECIMATION_SLACK) * period:   # time went backwards
            next_t = -math.inf
        if t < next_t - DECIMATION_SLACK * period:
            return False
        next_t += period
        self._next = next_t if t < next_t else t + period
        return True
