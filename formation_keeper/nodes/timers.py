"""
Periodic timers that call back once per period, whichever executor dispatches them.

rclpy's ``EventsExecutor`` (rclpy.experimental, the nodes' default executor) now and then
dispatches a periodic timer twice within a millisecond and then not at all for the next period:
each reset of a timer queues a new evaluation of every timer on that clock (the supervisor
resets its control timer at every range tick), two evaluations that both find a timer due
before its dispatch has run queue it twice, and each dispatch calls ``rcl_timer_call``, which
advances the timer by a period whether or not it was due (the path as read from rclpy's timers
manager; the effect is measured). Measured (docs/reliability.md,
finding 8): the supervisor's 1 Hz ``/diagnostics`` published twice 1-3 ms apart and then
nothing for two seconds, in 5 of 12 runs of ``test_lost_link``.

:class:`PeriodicCallback` drops such a call and resets the timer, so that the next call comes
a period later instead of two. A call is surplus if it comes less than half a period (on the
timer's clock) after the last call that ran, or if it leaves more than 1.5 periods to the next
call (inside a due call the timer, already advanced, has at most one period to go). The first
rule also drops the catch-up call that follows a late one closely, which is harmless: a tick
just ran, and after the reset the next call is a period away, so no timer is starved. A clock
that jumps back (sim time restarted) costs at most one call.
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.clock import Clock
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node

# A call that leaves more than this many periods until the next was not due.
SURPLUS_PERIODS = 1.5
# A call sooner than this many periods after the last call that ran is surplus.
MIN_INTERVAL_PERIODS = 0.5


class PeriodicCallback:
    """A timer callback that runs ``callback`` only on calls that were due (see the module)."""

    def __init__(self, callback: Callable[[], Any], period: float) -> None:
        self.callback = callback
        self.period_ns = period * 1e9
        self.timer: Any = None
        self.surplus = 0
        self._last_ns: int | None = None

    def __call__(self) -> None:
        """Run the callback, unless the call was not due (then reset the timer, count it)."""
        timer = self.timer
        if timer is not None:
            try:
                left = timer.time_until_next_call()
                now = timer.clock.now().nanoseconds
            except InvalidHandle:
                return          # destroyed (a set-up torn down) with a call still queued
            if left is None:
                return          # cancelled after the executor queued the call
            since = None if self._last_ns is None else now - self._last_ns
            if left > SURPLUS_PERIODS * self.period_ns or (
                    since is not None and 0 <= since < MIN_INTERVAL_PERIODS * self.period_ns):
                self.surplus += 1
                timer.reset()
                return
            self._last_ns = now
        self.callback()


def create_periodic_timer(node: Node, period: float, callback: Callable[[], Any],
                          clock: Clock | None = None) -> tuple[Any, PeriodicCallback]:
    """
    ``node.create_timer(period, ...)`` calling ``callback`` once per period (see the module);
    return the timer and its :class:`PeriodicCallback` (which counts the surplus calls dropped).
    """
    guard = PeriodicCallback(callback, period)
    timer = node.create_timer(period, guard, clock=clock)
    guard.timer = timer
    return timer, guard
