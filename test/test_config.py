"""Bad configuration gets one clear error naming the parameter."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import subprocess
import sys

import pytest

from formation_keeper.core.config import (
    load_params_file,
    SCENARIO_PARAMETERS,
    ScenarioConfig,
    ScenarioFile,
    SUPERVISOR_PARAMETERS,
    SupervisorConfig,
)
from formation_keeper.core.design import parameter_set_for
from formation_keeper.core.errors import ConfigError, FormationKeeperError

ROOT = Path(__file__).resolve().parents[1]
GOOD = {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
        'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]}


@pytest.mark.parametrize('change, parameter', [
    ({'nominal_neighbor_positions': [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]},
     'nominal_neighbor_positions'),
    ({'desired_distances': [2.0, -1.0, 3.0]}, 'desired_distances'),
    ({'desired_distances': [2.0, 3.0]}, 'desired_distances'),
    ({'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0]}, 'nominal_neighbor_positions'),
    ({'computation_time': 2.0, 'dwell_time': 1.0}, 'computation_time'),
    ({'convergence_rate': 0.6, 'estimator_margin': 0.6}, 'convergence_rate'),
    ({'parameter_set': 'balls', 'ball_centers': [2.0, 0.0, 0.0, 0.5], 'ball_radii': [0.5]},
     'ball_radii'),
    ({'neighbor_names': ['a', 'b'], 'desired_distances': [1.0, 1.0],
      'nominal_neighbor_positions': [0.0, 0.0, 5.0, 0.0]}, 'desired_distances'),
    ({'neighbor_names': ['a']}, 'neighbor_names'),
    ({'neighbor_names': ['a', 'a', 'c']}, 'neighbor_names'),
    ({'max_speed': -1.0}, 'max_speed'),
    ({'dwell_time': 'long'}, 'dwell_time'),
    ({'parameter_set': 'magic'}, 'parameter_set'),
    ({'geometry_tolerance': 5.0}, 'geometry_tolerance'),
    ({'estimator_margni': 1.0}, 'estimator_margni'),
    ({'max_range': 0.01}, 'max_range'),
    ({'track_estimator_margin': 2.5, 'track_convergence_rate': 3.0}, 'track_convergence_rate'),
    ({'track_estimator_margin': 2.5, 'track_enter_radius': 3.0}, 'track_exit_radius'),
    ({'track_estimator_margin': 0.1, 'track_convergence_rate': 0.05}, 'track_estimator_margin'),
    ({'track_estimator_margin': 2.5, 'manoeuvre_filter_time': 1.0}, 'manoeuvre_filter_time'),
    ({'track_estimator_margin': 2.5, 'manoeuvre_sigmas': 0.0, 'manoeuvre_radius': 0.0},
     'manoeuvre_radius'),
    ({'track_drift_radius': 0.0}, 'track_drift_radius'),
    ({'accel_estimator_margin': 0.7, 'accel_detect_margin': 0.9}, 'accel_detect_margin'),
    ({'sprint_estimator_margin': 2.5}, 'sprint_estimator_margin'),
    ({'sprint_estimator_margin': -1.0}, 'sprint_estimator_margin'),
    ({'sprint_time': -0.5}, 'sprint_time'),
    ({'accel_turn_offset': 0.0}, 'accel_turn_offset'),
])
def test_bad_supervisor_parameter_is_named(change: dict, parameter: str) -> None:
    """Each mistake raises ConfigError whose message names the parameter."""
    with pytest.raises(ConfigError) as info:
        # The values, then the geometry and the parameter set (what a Supervisor builds).
        parameter_set_for(SupervisorConfig.from_params({**GOOD, **change}))
    assert info.value.parameter == parameter
    assert parameter in str(info.value)


@pytest.mark.parametrize('change, parameter', [
    ({'neighbor_positions': [0.0, 1.0]}, 'neighbor_positions'),
    ({'formation_velocity': [1.0]}, 'formation_velocity'),
    ({'range_bias': [0.1]}, 'range_bias'),
    ({'outlier_rate': 1.5}, 'outlier_rate'),
    ({'range_rate': 0.0}, 'range_rate'),
    ({'outlier_min': 2.0, 'outlier_max': 1.0}, 'outlier_max'),
    # The formation path: [duration_s, speed_mps, turn_rate_radps, ...].
    ({'path_segments': [10.0, 0.5]}, 'path_segments'),
    ({'path_segments': [10.0, 0.5, 0.0, 1.0]}, 'path_segments'),
    ({'path_segments': [-1.0, 0.5, 0.0]}, 'path_segments'),
    ({'path_segments': [10.0, -0.5, 0.0]}, 'path_segments'),
    ({'path_segments': [10.0, 0.5, math.inf]}, 'path_segments'),
    ({'path_segments': [10.0, 0.5, math.nan]}, 'path_segments'),
    ({'path_segments': [1e308, 0.5, 0.0, 1e308, 0.5, 0.0]}, 'path_segments'),
    ({'path_segments': [10.0, 'fast', 0.0]}, 'path_segments'),
    ({'path_segments': 10.0}, 'path_segments'),
    ({'path_segments': [0.0, 0.5, 0.1, 0.0, 0.3, 0.0], 'path_repeat': True}, 'path_repeat'),
    ({'path_repeat': True}, 'path_repeat'),
    ({'path_repeat': 'yes'}, 'path_repeat'),
    ({'formation_rotates': 1}, 'formation_rotates'),
])
def test_bad_scenario_parameter_is_named(change: dict, parameter: str) -> None:
    """The truth's parameters are validated the same way."""
    base = {'neighbor_names': ['a', 'b', 'c'],
            'neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.0]}
    with pytest.raises(ConfigError, match=parameter) as info:
        ScenarioConfig.from_params({**base, **change})
    assert info.value.parameter == parameter


def test_path_parameters() -> None:
    """A path is read into (duration, speed, turn rate) triples; its edge cases are valid."""
    base = {'neighbor_names': ['a', 'b', 'c'],
            'neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.0]}
    scn = ScenarioConfig.from_params({**base, 'path_segments': [10, 0.5, -0.1, 0.0, 0.0, 0.0],
                                      'formation_rotates': True})
    assert scn.path_segments == ((10.0, 0.5, -0.1), (0.0, 0.0, 0.0))
    assert not scn.path_repeat and scn.formation_rotates
    assert ScenarioConfig.from_params(base).path_segments == ()
    # Zero durations and speeds are valid (a stop; a last segment that goes on for ever).
    ScenarioConfig.from_params({**base, 'path_segments': [0.0, 0.0, 0.5]})
    manoeuvres = ScenarioFile.load(ROOT / 'config' / 'manoeuvres.yaml')
    assert len(manoeuvres.scenario.path_segments) == 4 and manoeuvres.scenario.path_repeat


def test_dataclass_defaults_match_the_parameter_tables() -> None:
    """The README tables come from the spec tables; the dataclasses must agree with them."""
    for cls, specs in ((SupervisorConfig, SUPERVISOR_PARAMETERS),
                       (ScenarioConfig, SCENARIO_PARAMETERS)):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for spec in specs:
            f = fields[spec.name]
            if f.default is dataclasses.MISSING:
                continue
            default = f.default
            expected = tuple(spec.default) if isinstance(spec.default, list) else spec.default
            if isinstance(default, float):
                assert math.isclose(default, expected), spec.name
            else:
                assert default == expected, spec.name


def test_default_config_loads() -> None:
    """The shipped scenario is valid."""
    sf = ScenarioFile.load(ROOT / 'config' / 'default.yaml')
    assert sf.supervisor.n == 3 and sf.scenario.n == 3


def test_params_file_errors(tmp_path: Path) -> None:
    """Missing, non-YAML and section-less files get a clear FormationKeeperError."""
    with pytest.raises(FormationKeeperError, match='no such'):
        load_params_file(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [1, 2\n')
    with pytest.raises(FormationKeeperError, match='YAML'):
        load_params_file(bad)
    none = tmp_path / 'none.yaml'
    none.write_text('a: {b: 1}\n')
    with pytest.raises(FormationKeeperError, match='ros__parameters'):
        load_params_file(none)


def test_cli_reports_bad_config_without_traceback(tmp_path: Path) -> None:
    """formation-keeper simulate on a bad file: exit 2, one line naming the parameter."""
    text = (ROOT / 'config' / 'default.yaml').read_text().replace(
        'desired_distances: [2.8284, 2.8284, 5.4641]', 'desired_distances: [2.8284, -2.0, 5.4]')
    cfg = tmp_path / 'bad.yaml'
    cfg.write_text(text)
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'simulate', str(cfg),
                           '--out', str(tmp_path / 'o'), '--duration', '1'],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert 'desired_distances' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_loaders_refuse_a_bad_geometry_before_running(tmp_path: Path) -> None:
    """A co-linear shape is refused, by name, by the sweep's loader and by the launcher."""
    import yaml

    from formation_keeper.launcher import EXIT_BAD_CONFIG, run_launch
    from formation_keeper.sweep import BaseScenario
    doc = yaml.safe_load((ROOT / 'config' / 'default.yaml').read_text())
    doc['/**/supervisor']['ros__parameters']['nominal_neighbor_positions'] = [
        0.0, 0.0, 1.0, 1.0, 2.0, 2.0]
    bad = tmp_path / 'colinear.yaml'
    bad.write_text(yaml.safe_dump(doc))
    ScenarioFile.load(bad)            # the values alone are valid ...
    with pytest.raises(ConfigError, match='nominal_neighbor_positions'):
        BaseScenario.from_file(bad)   # ... the geometry is not
    assert run_launch(bad, 1.0, None, False) == EXIT_BAD_CONFIG


def test_scenario_file_overrides_win_over_the_file() -> None:
    """Overrides per section replace the file's values (and are validated like them)."""
    f = ScenarioFile.load('config/default.yaml', {'supervisor': {'max_speed': 1.25},
                                                  'neighbor_sim': {'seed': 7}})
    assert f.supervisor.max_speed == 1.25 and f.scenario.seed == 7
    with pytest.raises(ConfigError, match='base_type'):
        ScenarioFile.load('config/default.yaml', {'supervisor': {'base_type': 'tank'}})
