"""
The fine mode (the gain schedule without tracking gains, ``track_estimator_margin: 0``): quieter
near the target, the paper's gains far from it. The default station schedule is
test_schedule.py's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile, SupervisorConfig
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor

CONFIG = 'config/default.yaml'
# The fine mode alone: the station schedule's tracking gains (and the acceleration member) off.
FINE_MODE = {'track_estimator_margin': 0.0}


def _run(noise: float, rate: float, seed: int, fine: bool, duration: float = 90.0,
         changes: tuple[tuple[float, float, float], ...] = ()) -> tuple[float, Supervisor]:
    f = ScenarioFile.load(CONFIG, {'supervisor': FINE_MODE})
    scn = dataclasses.replace(f.scenario, noise_std=noise, range_rate=rate, seed=seed)
    sup_cfg = dataclasses.replace(f.supervisor, control_rate=rate,
                                  **({} if fine else {'fine_estimator_margin': 0.0}))
    sup = Supervisor(sup_cfg)
    res = simulate(scn, sup_cfg, duration, controller=sup, velocity_changes=changes)
    tail = res.range_error[res.t > duration - 30.0]
    return float(np.sqrt(np.mean(tail**2))), sup


@pytest.mark.parametrize('seed', [0, 1])
def test_fine_mode_holds_the_station_more_quietly(seed: int) -> None:
    """10 cm noise at 20 Hz: the fine gains take over and cut the steady RMS by a third."""
    coarse_rms, coarse = _run(0.10, 20.0, seed, fine=False)
    fine_rms, fine = _run(0.10, 20.0, seed, fine=True)
    assert coarse.fine is None and coarse.mode_changes == 0 and not coarse.fine_mode
    assert fine.fine_mode and fine.mode_changes >= 1
    assert fine.snapshot().fine_mode
    assert fine_rms < 0.67 * coarse_rms, (fine_rms, coarse_rms)


def test_fine_mode_hands_back_on_a_manoeuvre() -> None:
    """The formation turns at 40 s: the paper's gains return, re-converge, then fine again."""
    rms, sup = _run(0.05, 50.0, 3, fine=True, duration=100.0, changes=((40.0, -0.3, 0.4),))
    assert sup.mode_changes >= 3        # fine, back to coarse, fine again
    assert sup.fine_mode
    assert rms < 0.02


def test_gains_change_keeps_the_command_continuous() -> None:
    """Entering the fine mode changes u (eq. 27), never the command u_0 (eq. 11)."""
    f = ScenarioFile.load(CONFIG, {'supervisor': {**FINE_MODE, 'fine_noise_floor': 0.0}})
    sup = Supervisor(f.supervisor)
    res = simulate(dataclasses.replace(f.scenario, noise_std=0.0), f.supervisor, 40.0,
                   controller=sup)
    # Down the ladder to the fine gains, one change per rung.
    assert sup.mode_changes == 1 + f.supervisor.fine_ladder_steps and sup.fine_mode
    steps = np.linalg.norm(np.diff(res.velocity, axis=0), axis=1)
    # One control period at 50 Hz: the largest change of the command anywhere in the run.
    assert steps[200:].max() < 0.05


@pytest.mark.parametrize('change, parameter', [
    ({'fine_estimator_margin': 0.1, 'fine_convergence_rate': 0.1}, 'fine_convergence_rate'),
    ({'fine_enter_radius': 0.5, 'fine_exit_radius': 0.4}, 'fine_exit_radius'),
    ({'fine_estimator_margin': -0.1}, 'fine_estimator_margin'),
])
def test_bad_fine_mode_parameters_are_named(change: dict, parameter: str) -> None:
    """Inconsistent fine-mode constants are refused with the parameter's name."""
    f = ScenarioFile.load(CONFIG)
    params = {**f.raw['supervisor'], **change}
    with pytest.raises(ConfigError, match=parameter):
        SupervisorConfig.from_params(params)


def test_no_fine_mode_bound_without_fine_mode() -> None:
    """The dwell-time bound of the fine gains exists only with a fine mode."""
    f = ScenarioFile.load(CONFIG, {'supervisor': FINE_MODE})
    off = Supervisor(dataclasses.replace(f.supervisor, fine_estimator_margin=0.0))
    assert np.isnan(off.dwell_time_bound(fine=True))
    assert Supervisor(f.supervisor).dwell_time_bound(fine=True) > 0.0
