"""The headless simulator's model of the node's timing: transport delay and tick jitter."""

from __future__ import annotations

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.simulate import simulate
from formation_keeper.core.types import Command, Status

CONFIG = 'config/default.yaml'


class _Probe:
    """A controller that records what reaches it and drives at 1 m/s along x from 0.5 s."""

    def __init__(self) -> None:
        self.samples: list[tuple[int, float]] = []
        self.ticks: list[float] = []

    def add_range(self, link: int, t: float, value: float) -> str:
        self.samples.append((link, t))
        return 'accepted'

    def update(self, t: float, ranges: object = None) -> Command:
        self.ticks.append(t)
        velocity = np.array([1.0, 0.0]) if t >= 0.5 else np.zeros(2)
        return Command(t, velocity, Status.OK)


def _run(**scenario: float) -> tuple[_Probe, object]:
    f = ScenarioFile.load(CONFIG, {'neighbor_sim': {'noise_std': 0.0, **scenario}})
    probe = _Probe()
    return probe, simulate(f.scenario, f.supervisor, 2.0, controller=probe)


def test_transport_delay_delays_ranges_and_commands() -> None:
    plain, plain_res = _run()
    late, late_res = _run(transport_delay=0.013)
    # Every range arrives 13 ms after it was taken, and at the first tick after that.
    first = dict(reversed(plain.samples))
    first_late = dict(reversed(late.samples))
    for link in first:
        assert first_late[link] == pytest.approx(first[link] + 0.013)
    # The command of 0.5 s moves agent 0 from 0.513 s: 13 mm behind at every later tick.
    behind = np.linalg.norm(plain_res.agent0 - late_res.agent0, axis=1)
    np.testing.assert_allclose(behind[plain_res.t >= 0.54], 0.013, atol=1e-9)
    assert np.all(behind[plain_res.t <= 0.5] == 0.0)


def test_tick_jitter_makes_ticks_late_but_in_order() -> None:
    probe, res = _run(tick_jitter=0.004)
    ticks = np.array(probe.ticks)
    nominal = np.arange(ticks.size) * 0.02
    late = ticks - nominal
    assert np.all(np.diff(ticks) > 0)
    assert late.min() >= 0.0 and late.max() <= 0.004 and late.std() > 0.0005
    np.testing.assert_array_equal(res.t, ticks)      # the time series at the real tick times


def test_timing_model_defaults_are_the_ideal_loop() -> None:
    f = ScenarioFile.load(CONFIG)
    assert f.scenario.transport_delay == 0.0 and f.scenario.tick_jitter == 0.0
    res = simulate(f.scenario, f.supervisor, 2.0)
    np.testing.assert_array_equal(res.t, np.arange(res.t.size) * 0.02)


def test_tick_on_range_ticks_at_each_arrival() -> None:
    """
    tick_on_range: a tick at each range's arrival, taking that range in, and on the timer only
    after a control period without one (here while every sample is dropped, 1.0-1.5 s).
    """
    probe, res = _run(tick_on_range=True)
    ticks = np.array(probe.ticks)
    arrivals = sorted({t for _, t in probe.samples})
    assert set(arrivals) <= set(ticks.tolist())
    assert ticks.size == len(arrivals) + 1             # and the timer's first tick at 0
    np.testing.assert_array_equal(res.t, ticks)
    gaps = np.diff(ticks)
    assert gaps.max() <= 0.02 and gaps.min() > 0.0

    def lost(times: np.ndarray, links: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where((times > 1.0) & (times < 1.5), np.nan, y)

    f = ScenarioFile.load(CONFIG, {'neighbor_sim': {'tick_on_range': True}})
    quiet = _Probe()
    simulate(f.scenario, f.supervisor, 2.0, controller=quiet, range_hook=lost)
    ticks = np.array(quiet.ticks)
    inside = ticks[(ticks > 1.03) & (ticks < 1.49)]
    np.testing.assert_allclose(np.diff(inside), 0.02, atol=1e-12)     # the timer alone
