"""
The EKF-bank baseline: convergence, the unknown heading, manoeuvres, what it knows, bad input.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
import pytest

from formation_keeper import baselines
from formation_keeper.baselines.ekf import CONSTANT_VELOCITY_TUNING, EkfController, EkfTuning
from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.scenario import formation_scenario
from formation_keeper.core.simulate import SimResult, simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'

#: Orientation of the true formation of config/default.yaml against its nominal shape, rad.
DEFAULT_ORIENTATION = 0.5


@pytest.fixture(scope='module')
def default() -> ScenarioFile:
    return ScenarioFile.load(CONFIG)


def _run(sf: ScenarioFile, duration: float, seed: int | None = None, **scenario: Any
         ) -> tuple[SimResult, EkfController]:
    scn = dataclasses.replace(sf.scenario, **scenario)
    ctrl = EkfController(sf.supervisor)
    return simulate(scn, sf.supervisor, duration, seed=seed, controller=ctrl), ctrl


class _Poison:
    """A stand-in for the truth that fails any use."""

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f'the EKF baseline read the truth ({name})')


def test_noise_free_default_converges_exactly(default: ScenarioFile) -> None:
    """8 m at 2 m/s, then exp(-2t): measured 6.1 s, a steady RMS of 0.02 mm, theta to 0.1 mrad."""
    run, ctrl = _run(default, 120.0, noise_std=0.0)
    m = run.metrics
    assert m['initial_range_error_m'] > 8.0
    assert m['converged'] and m['convergence_time_s'] < 10.0
    assert m['steady_rms_range_error_m'] < 1e-3
    assert m['final_range_error_m'] < 1e-3
    est = ctrl.estimate()
    assert math.remainder(est[2] - (default.scenario.agent0_heading - DEFAULT_ORIENTATION),
                          2 * math.pi) == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize('seed', [1, 2])
def test_default_with_5cm_noise_converges_and_settles(default: ScenarioFile, seed: int) -> None:
    """
    The file's 5 cm noise: measured 5.8-7.3 s, a steady RMS of 0.93-1.04 cm.

    (The manoeuvre model's process noise lets more range noise through than the constant
    velocity model did: 0.3-0.4 cm.)
    """
    run, _ = _run(default, 120.0, seed=seed)
    m = run.metrics
    assert default.scenario.noise_std == pytest.approx(0.05)
    assert m['converged'] and m['convergence_time_s'] < 10.0
    assert m['steady_rms_range_error_m'] < 0.015
    assert run.range_error[run.t > 30.0].max() < 0.05


#: Twelve headings around the circle, off the bank's grid (its cells are 30 degrees wide).
HEADINGS = [round(-math.pi + 0.1 + k * math.pi / 6, 3) for k in range(12)]


@pytest.mark.parametrize('heading', HEADINGS)
def test_every_heading_on_the_circle_converges(default: ScenarioFile, heading: float) -> None:
    """
    The bank finds theta = heading - 0.5 rad wherever it is: measured 5.7-6.2 s, 20-34 mrad off
    after 40 s (the heading's random walk in the manoeuvre model: the constant-velocity model
    was within 8 mrad).

    One filter whose heading variance covers the circle (sigma = pi) converges as fast from
    most headings but took 8.5-35 s from those 1.2-2.5 rad off its start (2.19 rad here).
    """
    run, ctrl = _run(default, 40.0, agent0_heading=heading)
    m = run.metrics
    assert m['converged'] and m['convergence_time_s'] < 10.0, m
    theta = ctrl.estimate()[2]
    assert abs(math.remainder(theta - (heading - DEFAULT_ORIENTATION), 2 * math.pi)) < 0.05
    speed = np.hypot(run.velocity[:, 0], run.velocity[:, 1])
    assert speed.max() <= default.supervisor.max_speed + 1e-9


def test_the_bank_is_needed(default: ScenarioFile) -> None:
    """One filter started 1.5 rad off the true heading converges only after 66 s (bank: 6 s)."""
    theta = default.scenario.agent0_heading - DEFAULT_ORIENTATION
    narrow = dataclasses.replace(default.supervisor, nominal_heading=theta + 1.5,
                                 heading_uncertainty=0.0)
    ctrl = EkfController(narrow)
    run = simulate(default.scenario, narrow, 40.0, controller=ctrl)
    assert len(ctrl.headings) == 1
    assert not run.metrics['converged']


def test_the_optional_noise_estimate_finds_the_noise(default: ScenarioFile) -> None:
    """``noise_time > 0``: the running median finds the file's 5 cm (measured 4.7 cm, 22 s)."""
    ctrl = EkfController(default.supervisor, EkfTuning(noise_time=3.0))
    assert ctrl.update(0.0).status == 'waiting'
    run = simulate(default.scenario, default.supervisor, 60.0, controller=ctrl)
    assert run.metrics['converged']
    assert ctrl.range_noise == pytest.approx(0.05, abs=0.01)
    assert EkfController(default.supervisor).range_noise == pytest.approx(0.1)


def test_it_never_reads_the_truth(default: ScenarioFile) -> None:
    """The registered factory builds it from the supervisor's configuration alone."""
    ctrl = baselines.make_controller('ekf', _Poison(), default.supervisor)  # type: ignore[arg-type]
    assert isinstance(ctrl, EkfController)
    run = simulate(default.scenario, default.supervisor, 30.0, controller=ctrl)
    assert run.metrics['converged']


def test_it_waits_for_every_link_and_rejects_bad_samples(default: ScenarioFile) -> None:
    ctrl = EkfController(default.supervisor)
    assert ctrl.update(0.0).status == 'waiting'
    for bad in (math.nan, math.inf, -1.0, 0.0, 1e6):
        assert ctrl.add_range(0, 0.0, bad) == 'invalid'
    assert ctrl.add_range(7, 0.0, 3.0) == 'invalid'
    assert ctrl.add_range(0, math.nan, 3.0) == 'invalid'
    assert ctrl.add_range(0, 0.01, 5.0) == 'accepted'
    assert ctrl.add_range(1, 0.01, 6.0) == 'accepted'
    cmd = ctrl.update(0.02)
    assert cmd.status == 'waiting' and not np.any(cmd.velocity)
    cmd = ctrl.update(0.04, np.array([np.nan, np.nan, 7.0]))
    assert cmd.status == 'ok' and np.all(np.isfinite(cmd.velocity))
    assert np.linalg.norm(cmd.velocity) <= default.supervisor.max_speed + 1e-9
    assert ctrl.update(0.06, np.array([np.nan, np.inf, -3.0])).status == 'ok'
    assert np.all(np.isfinite(ctrl.estimate()))
    # Time going backwards restarts it.
    assert ctrl.update(-5.0).status == 'time_reset'
    assert not ctrl.started and ctrl.update(-4.98).status == 'waiting'


def test_bad_samples_in_a_run_do_not_break_it(default: ScenarioFile) -> None:
    """A quarter of the samples NaN (dropouts), +inf or negative: measured 6.2 s, 1.03 cm RMS."""

    def corrupt(times: NDArray[np.float64], links: NDArray[np.int64],
                offsets: NDArray[np.float64]) -> NDArray[np.float64]:
        out = offsets.copy()
        k = np.arange(out.size)
        out[k % 10 == 3] = np.nan
        out[k % 10 == 6] = np.inf
        out[k % 20 == 9] = -1e3
        return out

    ctrl = EkfController(default.supervisor)
    run = simulate(default.scenario, default.supervisor, 60.0, controller=ctrl,
                   range_hook=corrupt)
    m = run.metrics
    assert m['converged'] and m['convergence_time_s'] < 10.0
    assert m['steady_rms_range_error_m'] < 0.015
    assert np.all(np.isfinite(run.velocity))


def test_a_manoeuvre_is_detected_and_followed(default: ScenarioFile) -> None:
    """
    The formation's velocity changes at 30 s (beyond the paper): detected, followed, no restart.

    Measured: a peak of 0.28 m, inside 5 cm again by 31.1 s. The constant-velocity model
    (gated, restarted) peaked at 1.18 m and was inside again by 34.0 s.
    """
    for tuning, peak, back, restarts in ((EkfTuning(), 0.4, 32.0, 0),
                                         (CONSTANT_VELOCITY_TUNING, 2.0, 36.0, None)):
        ctrl = EkfController(default.supervisor, tuning)
        run = simulate(default.scenario, default.supervisor, 60.0, controller=ctrl,
                       velocity_changes=[(30.0, -0.2, 0.3)])
        before = run.range_error[(run.t > 20.0) & (run.t < 30.0)]
        assert before.max() < 0.05
        after = run.t > 30.0
        assert run.range_error[after].max() < peak
        assert run.t[after & (run.range_error > 0.05)].max() < back
        assert run.metrics['converged']
        if restarts is None:
            assert ctrl.resets >= 1 and not ctrl.adaptive
        else:
            assert ctrl.resets == restarts and ctrl.manoeuvre_until > 30.0
    assert run.range_error[after].max() > 0.8     # the constant-velocity model's peak


#: Paths of the default triangle (from its formation_velocity's heading), and, per path, the
#: figure compared: the steady RMS after 45 s for the turns, the peak after a manoeuvre (once
#: converged) for stop and go.
MANOEUVRES = {
    'arc': ({'path_segments': ((90.0, 0.4, 0.02),)}, 'rms'),                  # R = 20 m
    'rotating': ({'path_segments': ((90.0, 0.3, 0.015),), 'formation_rotates': True}, 'rms'),
    'stop_go': ({'path_segments': ((10.0, 0.5, 0.0), (3.0, 0.0, 0.0)), 'path_repeat': True},
                'peak'),
}


@pytest.mark.parametrize('name, bound_new, bound_old', [
    ('arc', 0.03, 0.2), ('rotating', 0.04, 0.3), ('stop_go', 0.45, 0.7)])
def test_the_manoeuvre_model_tracks_what_constant_velocity_could_not(
        default: ScenarioFile, name: str, bound_new: float, bound_old: float) -> None:
    """
    Seed 1, 90 s. Measured (manoeuvre model vs constant velocity): an arc of 20 m at 0.4 m/s,
    steady RMS 1.2 cm vs 51 cm; a rotating convoy on 20 m at 0.3 m/s, 1.7 cm vs 78 cm; stops
    of 3 s every 10 s at 0.5 m/s, peaks after a stop or a go of 0.30 m vs 0.97 m.
    """
    from formation_keeper.core.metrics import manoeuvre_response
    from formation_keeper.core.path import formation_motion
    overrides, figure = MANOEUVRES[name]
    scn = dataclasses.replace(default.scenario, **overrides)
    measured = {}
    for label, tuning in (('new', EkfTuning()), ('old', CONSTANT_VELOCITY_TUNING)):
        run = simulate(scn, default.supervisor, 90.0, seed=1,
                       controller=EkfController(default.supervisor, tuning))
        if figure == 'rms':
            late = run.range_error[run.t > 45.0]
            measured[label] = float(np.sqrt(np.mean(late ** 2)))
        else:
            response = manoeuvre_response(run.t, run.range_error,
                                          formation_motion(scn).onsets(90.0))
            assert response['manoeuvres_counted'] >= 10
            measured[label] = response['peak_after_manoeuvre_m']
    assert measured['new'] < bound_new < bound_old < measured['old'], measured


def test_two_neighbours_resolve_the_mirror() -> None:
    """
    Two neighbours: both trilateration mirrors are in the bank; the right one wins.

    Measured 3.7-4.4 s, but 32.6 s for heading -2 rad with the target on the right: the
    manoeuvre model's freedom keeps the wrong mirror plausible longer (the constant-velocity
    model: 3.5-8.2 s, restarting its bank once in that case). That case also needs the bound on
    ``|w|``: without it the bank locked onto a formation "fleeing" at 3.9 m/s.
    """
    shape = np.array([[0.0, 0.0], [4.0, 0.0]])
    for heading in (0.3, -2.0):
        for side in (1, -1):
            scn, sup = formation_scenario(shape, np.array([2.0, 2.5 * side]), orientation=0.7,
                                          offset=(3.0, 1.0), velocity=(0.3, 0.2),
                                          start_distance=6.0, start_bearing=1.0,
                                          heading=heading,
                                          scenario_overrides={'noise_std': 0.02})
            run = simulate(scn, sup, 40.0, controller=EkfController(sup))
            m = run.metrics
            slow = heading == -2.0 and side == -1
            assert m['converged'] and m['convergence_time_s'] < (36.0 if slow else 15.0), (
                heading, side, m)
            if not slow:
                assert m['steady_rms_range_error_m'] < 0.01


def test_heading_grid_follows_the_prior(default: ScenarioFile) -> None:
    full = EkfController(default.supervisor)
    assert full.full_circle and len(full.headings) == 12
    assert full.headings[0] == default.supervisor.nominal_heading
    assert np.diff(full.headings) == pytest.approx(np.full(11, math.pi / 6))
    half = EkfController(dataclasses.replace(default.supervisor, nominal_heading=1.0,
                                             heading_uncertainty=0.5))
    assert len(half.headings) == 2
    assert half.headings == pytest.approx([0.75, 1.25])
    with pytest.raises(ValueError):
        EkfController(default.supervisor, EkfTuning(gain=0.0))


def test_it_is_deterministic(default: ScenarioFile) -> None:
    a, _ = _run(default, 10.0, seed=7)
    b, _ = _run(default, 10.0, seed=7)
    np.testing.assert_array_equal(a.agent0, b.agent0)
    assert a.metrics == b.metrics
