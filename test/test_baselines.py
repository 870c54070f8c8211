"""The comparison controllers: what they achieve, their interface, their determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_keeper import baselines
from formation_keeper.baselines import EsTuning, ExtremumSeekingController, OracleController
from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.scenario import Truth
from formation_keeper.core.simulate import simulate
from formation_keeper.core.types import Command

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


@pytest.fixture(scope='module')
def default() -> ScenarioFile:
    return ScenarioFile.load(CONFIG)


def _oracle_run(sf: ScenarioFile, duration: float, seed: int | None = None):  # noqa: ANN202
    return simulate(sf.scenario, sf.supervisor, duration, seed=seed,
                    controller_factory=lambda truth: OracleController(truth, sf.supervisor))


def _es_run(sf: ScenarioFile, duration: float, seed: int | None = None):  # noqa: ANN202
    return simulate(sf.scenario, sf.supervisor, duration, seed=seed,
                    controller=ExtremumSeekingController(sf.supervisor))


def test_oracle_converges_fast_on_the_default_scenario(default: ScenarioFile) -> None:
    """8 m at 2 m/s is 4 s; then exp(-2t) to 5 cm: converged in well under 10 s, exactly."""
    run = _oracle_run(default, 30.0)
    m = run.metrics
    assert m['initial_range_error_m'] > 8.0
    assert m['converged'] and m['convergence_time_s'] < 8.0
    assert m['steady_rms_range_error_m'] < 1e-3
    assert m['peak_range_error_m'] <= m['initial_range_error_m'] + 0.5


def test_oracle_respects_the_speed_limit_and_is_smooth(default: ScenarioFile) -> None:
    run = _oracle_run(default, 20.0)
    speed = np.hypot(run.velocity[:, 0], run.velocity[:, 1])
    assert speed.max() <= default.supervisor.max_speed + 1e-9
    # No chattering: once converged the command is the formation velocity (0.36 m/s).
    tail = speed[run.t > 15.0]
    assert np.ptp(tail) < 1e-3
    assert tail.mean() == pytest.approx(np.hypot(0.3, 0.2), abs=1e-3)


def test_extremum_seeking_reduces_the_error_substantially(default: ScenarioFile) -> None:
    """From 8 m (standard triangle, 5 cm noise) to a few decimetres within 60 s."""
    run = _es_run(default, 60.0)
    m = run.metrics
    assert m['initial_range_error_m'] > 8.0
    late = run.range_error[run.t > 45.0]
    assert late.max() < 0.4
    assert m['final_range_error_m'] < 0.05 * m['initial_range_error_m']


def test_extremum_seeking_respects_the_speed_limit(default: ScenarioFile) -> None:
    run = _es_run(default, 20.0)
    speed = np.hypot(run.velocity[:, 0], run.velocity[:, 1])
    assert speed.max() <= default.supervisor.max_speed + 1e-9


def test_extremum_seeking_waits_for_every_link(default: ScenarioFile) -> None:
    es = ExtremumSeekingController(default.supervisor)
    assert es.update(0.0).status == 'waiting'
    for link in range(2):
        assert es.add_range(link, 0.0, 3.0) == 'accepted'
    assert es.update(0.02).status == 'waiting'
    assert es.add_range(2, 0.02, float('nan')) == 'invalid'
    es.add_range(2, 0.03, 5.0)
    cmd = es.update(0.04)
    assert cmd.status == 'ok'


def test_extremum_seeking_dither_period_is_whole_ticks(default: ScenarioFile) -> None:
    es = ExtremumSeekingController(default.supervisor, EsTuning(frequency=2.0))
    assert es.samples == 25 and es.frequency == pytest.approx(2.0)
    with pytest.raises(ValueError):
        ExtremumSeekingController(default.supervisor, EsTuning(max_amplitude=1.0))


@pytest.mark.parametrize('name', sorted(baselines.CONTROLLERS))
def test_every_controller_honours_the_interface(default: ScenarioFile, name: str) -> None:
    truth = Truth(default.scenario)
    ctrl = baselines.make_controller(name, truth, default.supervisor)
    for t in (0.0, 0.02, 0.04):
        for link in range(3):
            assert isinstance(ctrl.add_range(link, t, 6.0 + link), str)
        cmd = ctrl.update(t)
        assert isinstance(cmd, Command)
        assert cmd.velocity.shape == (2,) and np.all(np.isfinite(cmd.velocity))
        assert isinstance(cmd.status, str)
    # update(t, ranges) is accepted too (NaN = no sample).
    cmd = ctrl.update(0.06, np.array([6.0, np.nan, 8.0]))
    assert cmd.velocity.shape == (2,)


def test_unknown_controller_is_a_user_error(default: ScenarioFile) -> None:
    with pytest.raises(FormationKeeperError, match='unknown controller'):
        baselines.make_controller('pid', Truth(default.scenario), default.supervisor)


@pytest.mark.parametrize('runner', [_oracle_run, _es_run])
def test_baselines_are_deterministic(default: ScenarioFile, runner) -> None:  # noqa: ANN001
    a = runner(default, 10.0, seed=7)
    b = runner(default, 10.0, seed=7)
    np.testing.assert_array_equal(a.agent0, b.agent0)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    assert a.metrics == b.metrics


@pytest.mark.parametrize('manoeuvre', ['straight', 'arc', 'steps', 'stop_go', 'rotating'])
def test_oracle_is_exact_on_every_manoeuvre_class(manoeuvre: str) -> None:
    """The sweep's classes (one trial each, all dimensions varied): zero error once converged."""
    from formation_keeper.core.metrics import manoeuvre_response
    from formation_keeper.core.path import formation_motion
    from formation_keeper.sweep.trials import BaseScenario, make_trials, VARY_KEYS
    (trial,) = make_trials(BaseScenario.from_file(CONFIG), 1, VARY_KEYS, seed=4,
                           controllers=['oracle'], duration=60.0, manoeuvres=(manoeuvre,))
    scn, sup = trial.configs()
    run = simulate(scn, sup, 60.0,
                   controller_factory=lambda truth: OracleController(truth, sup))
    assert run.metrics['converged']
    assert run.range_error[run.t > 40.0].max() < 1e-9     # measured 1e-13
    response = manoeuvre_response(run.t, run.range_error, formation_motion(scn).onsets(60.0))
    if manoeuvre in ('steps', 'stop_go'):
        assert response['manoeuvres_counted'] >= 4 and response['recovery_time_s'] == 0.0
