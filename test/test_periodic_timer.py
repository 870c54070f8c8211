"""
Periodic timers drop the surplus calls of an executor (formation_keeper/nodes/timers.py;
docs/reliability.md, finding 8).
"""

from __future__ import annotations

import time
from typing import Iterator

import pytest

pytest.importorskip('rclpy')

from ros_util import pick_test_domain, private_context  # noqa: E402

from formation_keeper.nodes.timers import create_periodic_timer, PeriodicCallback  # noqa: E402

DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_TIMERS')
PERIOD = 0.05


class _FakeClock:
    def __init__(self) -> None:
        self.ns = 10**12

    def now(self) -> '_FakeClock':
        return self

    @property
    def nanoseconds(self) -> int:
        return self.ns


class _FakeTimer:
    """What the guard reads of an rclpy timer: the time to the next call (ns), its clock."""

    def __init__(self, left_ns: int | None) -> None:
        self.left_ns = left_ns
        self.resets = 0
        self.clock = _FakeClock()

    def time_until_next_call(self) -> int | None:
        return self.left_ns

    def reset(self) -> None:
        self.resets += 1
        self.left_ns = int(PERIOD * 1e9)


def _guard(left: float | None) -> tuple[PeriodicCallback, _FakeTimer, list[int]]:
    calls: list[int] = []
    guard = PeriodicCallback(lambda: calls.append(1), PERIOD)
    timer = _FakeTimer(None if left is None else int(left * PERIOD * 1e9))
    guard.timer = timer
    return guard, timer, calls


@pytest.mark.parametrize('left', [0.01, 0.5, 1.0, 1.4])
def test_a_due_call_runs(left: float) -> None:
    """Inside a due call the timer has a period or less to go: it runs."""
    guard, timer, calls = _guard(left)
    guard()
    assert calls == [1] and timer.resets == 0 and guard.surplus == 0


def test_a_cancelled_timer_does_not_call_back() -> None:
    """A call queued before the timer was cancelled is dropped (not counted as surplus)."""
    guard, timer, calls = _guard(None)
    guard()
    assert calls == [] and guard.surplus == 0


def test_a_surplus_call_is_dropped_and_the_timer_reset() -> None:
    """
    A call that leaves almost two periods to go was not due (the executor dispatched the timer
    twice, advancing it twice): dropped, counted, and the timer reset so that the next call is
    one period away instead of two.
    """
    guard, timer, calls = _guard(1.98)
    guard()
    assert calls == [] and timer.resets == 1 and guard.surplus == 1
    timer.clock.ns += int(PERIOD * 1e9)
    guard()     # after the reset: a period to go, a due call again
    assert calls == [1] and guard.surplus == 1


def test_a_call_soon_after_the_last_one_is_dropped() -> None:
    """
    Less than half a period after the last call that ran: surplus, whatever the time left
    (a first dispatch that ran late leaves less than 1.5 periods after the second); half a
    period or more, or a clock that went back: it runs.
    """
    guard, timer, calls = _guard(0.5)
    guard()
    timer.left_ns = int(1.3 * PERIOD * 1e9)
    timer.clock.ns += int(0.1 * PERIOD * 1e9)
    guard()
    assert calls == [1] and guard.surplus == 1 and timer.resets == 1
    timer.clock.ns += int(0.6 * PERIOD * 1e9)
    guard()
    assert calls == [1, 1]
    timer.clock.ns -= int(100 * PERIOD * 1e9)     # sim time restarted
    guard()
    assert calls == [1, 1, 1] and guard.surplus == 1


@pytest.fixture
def node() -> Iterator[object]:
    from rclpy.node import Node
    for context in private_context(DOMAIN_ID):
        n = Node('periodic_timer_test', context=context, start_parameter_services=False)
        yield n
        n.destroy_node()


def test_the_guard_reads_a_real_timer(node: object) -> None:
    """
    With an rclpy timer (units, its clock, what rcl_timer_call does): after one call of the
    timer a call of the callback is due; after a second rcl call without the timer being due
    (what the executor's surplus dispatch does) it is dropped, and the reset leaves at most one
    period to go. A destroyed timer's queued call does nothing.
    """
    calls: list[int] = []
    timer, guard = create_periodic_timer(node, PERIOD, lambda: calls.append(1))  # type: ignore
    timer.reset()               # no executor here: this test makes the calls itself
    time.sleep(1.1 * PERIOD)    # due (a longer sleep under load: rcl skips to the grid)
    timer.handle.call_timer()   # a due dispatch (rcl advances the timer by a period)
    guard()
    assert calls == [1] and guard.surplus == 0
    timer.handle.call_timer()   # a second dispatch a moment later
    guard()
    assert calls == [1] and guard.surplus == 1
    left = timer.time_until_next_call()
    assert 0 < left <= PERIOD * 1e9
    node.destroy_timer(timer)   # type: ignore
    guard()
    assert calls == [1]
