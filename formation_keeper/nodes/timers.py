"""
Periodic timers that call back once per period, whichever executor dispatches them.

rclpy's ``EventsExecutor`` (rclpy.experimental, the nodes' default executor) now and then
dispatches a periodic timer twice within a millisecond and then not at all for the next period:
its timers manager can queue a timer's dispatch twice before the first one runs, and each
dispatch calls ``rcl_timer_call``, which advances the timer's next call time by a period
whether or not the timer was due. Measured (docs/reliability.md, finding 8): the supervisor's
1 Hz ``/diagnostics`` published twice 1-2 ms apart and then nothing for two seconds, in 4 of 12
runs of ``test_lost_link``; a 50 Hz timer with 3 ms of work did it once in 6,000 ticks.

The signature is exact: inside a callback the timer has already been advanced, so a due call
leaves at most one period until the next, and a call that was not due leaves almost two.
:class:`PeriodicCallback` checks that, drops the surplus call, and resets the timer so that the
next call comes one period later instead of two.
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.clock import Clock
from rclpy.node import Node

# A call that leaves more than this many periods until the next was not due (a due one leaves
# at most one; a surplus one, two less the time since the call before).
SURPLUS_PERIODS = 1.5


class PeriodicCallback:
    """A timer callback that runs ``callback`` only on calls that were due (see the module)."""

    def __init__(self, callback: Callable[[], Any], period: float) -> None:
        self.callback = callback
        self.limit_ns = SURPLUS_PERIODS * period * 1e9
        self.timer: Any = None
        self.surplus = 0

    def __call__(self) -> None:
        """Run the callback, unless the timer was not due (then reset it, count the call)."""
        timer = self.timer
        if timer is not None:
            left = timer.time_until_next_call()
            if left is not None and left > self.limit_ns:
                # Dispatched without being due: the call before ran a moment ago.
                self.surplus += 1
                timer.reset()
                return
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
