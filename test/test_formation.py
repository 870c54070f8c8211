"""Formations of many robots: the file's model, its validation, and the closed loop of all."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
import re
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
import yaml

from formation_keeper.core.config import load_params_sections, ScenarioFile
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.core.formation import (
    formation_from_sections,
    load_formation,
    proper_fit,
    single_follower,
)
from formation_keeper.core.formation_sim import simulate_formation
from formation_keeper.core.simulate import SimResult, simulate

ROOT = Path(__file__).resolve().parents[1]
SIX = ROOT / 'config' / 'six_robots.yaml'


def _sections() -> list[tuple[str, dict[str, Any]]]:
    return copy.deepcopy(load_params_sections(SIX))


def _section(sections: list[tuple[str, dict[str, Any]]], node: str) -> dict[str, Any]:
    return next(p for k, p in sections if k.strip('/') == node.strip('/'))


def _assert_same_run(a: SimResult, b: SimResult) -> None:
    """Every array of two runs equal to the bit, every metric equal."""
    for f in dataclasses.fields(SimResult):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True), f.name
        elif f.name == 'metrics':
            assert {k: x[k] for k in x} == {k: y[k] for k in x}
        else:
            assert x == y, f.name


# ---------------------------------------------------------------------- single follower
@pytest.mark.parametrize('name', ['default.yaml', 'unicycle.yaml', 'manoeuvres.yaml'])
def test_a_single_agent_file_is_a_formation_of_one_follower_to_the_bit(name: str) -> None:
    """The point (paper), a unicycle body with odometry, a path: simulate's very floats."""
    sf = ScenarioFile.load(ROOT / 'config' / name)
    alone = simulate(sf.scenario, sf.supervisor, 25.0)
    formation = single_follower(sf.scenario, sf.supervisor)
    together = simulate_formation(formation, 25.0).follower('agent0')
    _assert_same_run(alone, together)


def test_a_one_follower_formation_file_reduces_to_its_scenario() -> None:
    """f1 of six_robots.yaml alone: the formation loop is simulate on scenario_of('f1')."""
    sections = [(k, p) for k, p in _sections() if not k.startswith(('/f2', '/f3'))]
    truth = _section(sections, '**/neighbor_sim')
    for key in [k for k in truth if k.startswith('follower_')]:
        truth[key] = truth[key][:2 if key == 'follower_positions' else 1]
    truth['follower_names'] = ['f1']
    formation = formation_from_sections(sections)
    scenario = formation.scenario_of('f1')
    assert scenario.agent0_position == (14.0, 18.0) and scenario.agent0_heading == 2.0
    alone = simulate(scenario, formation.followers[0].supervisor, 20.0, seed=4)
    together = simulate_formation(formation, 20.0, seed=4).follower('f1')
    _assert_same_run(alone, together)


# ------------------------------------------------------------------------- the file model
def test_six_robots_file_model() -> None:
    """Leaders, followers, the placement order, and the shape (followers' targets)."""
    formation = load_formation(SIX)
    assert formation.leader_names == ('l1', 'l2', 'l3')
    assert formation.follower_names == ('f1', 'f2', 'f3')
    assert [formation.followers[k].name for k in formation.order] == ['f1', 'f2', 'f3']
    assert formation.links(2) == [(False, 0), (False, 1), (True, 0)]
    expected = {'f1': (23.4641, 12.0), 'f2': (23.4641, 8.0), 'f3': (26.9282, 10.0)}
    for name, place in expected.items():
        assert np.allclose(formation.shape[name], place, atol=1e-4)
    assert formation.followers[1].truth.agent0_heading == -2.5


def test_followers_may_be_listed_in_any_order() -> None:
    """The placement order comes from the neighbours, not from the file."""
    sections = _sections()
    truth = _section(sections, '**/neighbor_sim')
    perm = [2, 0, 1]
    truth['follower_names'] = [truth['follower_names'][i] for i in perm]
    pos = truth['follower_positions']
    truth['follower_positions'] = [v for i in perm for v in pos[2 * i:2 * i + 2]]
    for key in ('follower_headings', 'follower_models', 'follower_noise_std'):
        truth[key] = [truth[key][i] for i in perm]
    formation = formation_from_sections(sections)
    assert [formation.followers[k].name for k in formation.order] == ['f1', 'f2', 'f3']


def test_ros_parameter_file_convention() -> None:
    """The sections a node in namespace /f2 matches are its own and the wildcards only."""
    raw = yaml.safe_load(SIX.read_text())
    keys = set(raw)
    assert {'/f1/supervisor', '/f2/supervisor', '/f3/supervisor', '/**/neighbor_sim'} <= keys
    assert not any(k.startswith('/**/supervisor') or k == 'supervisor' for k in keys)


def test_proper_fit_is_a_rotation_not_a_mirror() -> None:
    """A rotated copy fits exactly; a mirror image does not."""
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 3.0]])
    c, s = np.cos(0.7), np.sin(0.7)
    moved = pts @ np.array([[c, -s], [s, c]]).T + np.array([5.0, -2.0])
    assert np.allclose(proper_fit(pts, moved), moved)
    mirror = pts * np.array([1.0, -1.0])
    assert np.max(np.linalg.norm(proper_fit(mirror, pts) - pts, axis=1)) > 1.0


# ----------------------------------------------------------------------------- validation
def _error(change: Any) -> ConfigError | FormationKeeperError:
    sections = _sections()
    change(sections)
    with pytest.raises(FormationKeeperError) as info:
        formation_from_sections(sections)
    return info.value


def _set(node: str, **params: Any) -> Any:
    def change(sections: list[tuple[str, dict[str, Any]]]) -> None:
        _section(sections, node).update(params)
    return change


def test_a_follower_ranging_to_itself_is_refused() -> None:
    exc = _error(_set('/f2/supervisor', neighbor_names=['l1', 'f2', 'f1']))
    assert isinstance(exc, ConfigError)
    assert exc.parameter == '/f2/supervisor.neighbor_names'
    assert 'itself' in str(exc)


def test_an_unknown_neighbour_is_refused_with_the_valid_names() -> None:
    exc = _error(_set('/f3/supervisor', neighbor_names=['f1', 'f9', 'l1']))
    assert isinstance(exc, ConfigError)
    assert exc.parameter == '/f3/supervisor.neighbor_names'
    assert "'f9'" in str(exc) and 'l1, l2, l3' in str(exc) and 'f1, f2' in str(exc)


def test_a_cycle_in_the_ordering_is_refused_naming_its_members() -> None:
    """f1 -> f3 -> f2 -> f1: nobody can be placed first."""
    exc = _error(_set('/f1/supervisor', neighbor_names=['l1', 'l2', 'f3']))
    assert isinstance(exc, ConfigError)
    assert exc.parameter.endswith('/supervisor.neighbor_names')
    assert 'cycle' in str(exc) and 'itself' in str(exc)
    assert re.search(r'f1 -> f3 -> f\d -> f1|f\d( -> f\d)+', str(exc))
    # The shortest cycle, two followers ranging to each other.
    exc = _error(_set('/f1/supervisor', neighbor_names=['l1', 'l2', 'f2']))
    assert 'f1 -> f2 -> f1' in str(exc) or 'f2 -> f1 -> f2' in str(exc)


def test_distances_inconsistent_with_the_shape_are_refused() -> None:
    """f2's distance to f1 disagrees with where f1's own distances place it."""
    exc = _error(_set('/f2/supervisor', desired_distances=[4.0, 6.9282, 4.3]))
    assert isinstance(exc, ConfigError)
    assert exc.parameter == '/f2/supervisor.desired_distances'
    assert 'geometry_tolerance' in str(exc) and 'inconsistent with the shape' in str(exc)


def test_a_nominal_shape_that_is_not_the_formation_is_refused() -> None:
    """f3 believes in a mirror image of its neighbours' places."""
    exc = _error(_set('/f3/supervisor',
                      nominal_neighbor_positions=[3.4641, -2.0, 3.4641, 2.0, 0.0, 0.0]))
    assert isinstance(exc, ConfigError)
    assert exc.parameter == '/f3/supervisor.nominal_neighbor_positions'
    assert 'mirror' in str(exc)


def test_a_follower_section_error_is_named_with_its_namespace() -> None:
    exc = _error(_set('/f2/supervisor', convergence_rate=0.9))
    assert isinstance(exc, ConfigError)
    assert exc.parameter == '/f2/supervisor.convergence_rate'


@pytest.mark.parametrize('change, parameter', [
    (_set('**/neighbor_sim', agent0_position=[1.0, 2.0]), 'agent0_position'),
    (_set('**/neighbor_sim', follower_positions=[1.0, 2.0]), 'follower_positions'),
    (_set('**/neighbor_sim', follower_headings=[0.0, 9.0, 0.0]), 'follower_headings'),
    (_set('**/neighbor_sim', follower_models=['holonomic', 'tank', 'holonomic']),
     'follower_models'),
    (_set('**/neighbor_sim', follower_names=['f1', 'l2', 'f3']), 'follower_names'),
    (_set('/f2/supervisor', control_rate=20.0), '/f2/supervisor.control_rate'),
])
def test_bad_formation_parameters_are_named(change: Any, parameter: str) -> None:
    exc = _error(change)
    assert isinstance(exc, ConfigError) and exc.parameter == parameter, str(exc)


def test_misplaced_supervisor_sections_are_refused() -> None:
    def wildcard(sections: list[tuple[str, dict[str, Any]]]) -> None:
        sections.append(('/**/supervisor', {'max_speed': 1.0}))

    def missing(sections: list[tuple[str, dict[str, Any]]]) -> None:
        sections[:] = [(k, p) for k, p in sections if not k.startswith('/f3')]

    assert 'every follower' in str(_error(wildcard))
    assert '/f3/supervisor' in str(_error(missing))


# ---------------------------------------------------------------------- the closed loop
def test_chained_followers_range_to_moving_followers() -> None:
    """f3's ranges to f1 are measured from f1's true, moving position (not its target)."""
    formation = load_formation(SIX)
    res = simulate_formation(formation, 4.0, seed=3)
    f1 = res.followers[:, 0]
    assert np.linalg.norm(f1[-1] - f1[0]) > 1.0          # f1 has moved
    f3 = res.follower('f3')
    assert np.array_equal(f3.neighbors[:, 0], f1)
    assert np.allclose(f3.ranges_true[:, 0], np.linalg.norm(f1 - res.followers[:, 2], axis=1))


def _six_on(path: str, fine_mode: bool = False) -> Any:
    """config/six_robots.yaml on a straight line at 0.3 m/s, or on its arc; the fine mode alone."""
    sections = _sections()
    if path == 'straight':
        _section(sections, '**/neighbor_sim').update(path_segments=[],
                                                     formation_velocity=[0.3, 0.0])
    if fine_mode:
        for key, params in sections:
            if key.endswith('/supervisor'):
                params['track_estimator_margin'] = 0.0
    return formation_from_sections(sections)


def test_six_robots_every_follower_converges() -> None:
    """The file's six robots moving straight: every follower under 5 cm, in chain order."""
    res = simulate_formation(_six_on('straight'), 60.0, seed=2)
    total = res.metrics['formation']
    assert total['converged'] and total['convergence_time_s'] < 50.0, res.metrics
    for name, m in res.metrics['followers'].items():
        assert m['final_target_distance_m'] < 0.05, name
    assert total['placement_order'] == ['f1', 'f2', 'f3']


def test_six_robots_on_their_arc() -> None:
    """
    On the file's arc (20 m at 0.3 m/s) the default supervisors (the station schedule) bring
    every follower under 30 cm within 35 s; the fine mode alone does not hold the arc
    (docs/benchmarks.md Sec. 9).
    """
    res = simulate_formation(load_formation(SIX), 45.0, threshold=0.30)
    total = res.metrics['formation']
    assert total['converged'] and total['convergence_time_s'] < 35.0, res.metrics
    fine = simulate_formation(_six_on('arc', fine_mode=True), 45.0, threshold=0.30)
    assert not fine.metrics['formation']['converged']


def test_cli_simulates_a_formation_file(tmp_path: Path) -> None:
    """formation-keeper simulate detects a formation file: metrics, series, plot."""
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'simulate', str(SIX),
                           '--duration', '3', '--out', str(out), '--format', 'npz'],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert set(metrics['followers']) == {'f1', 'f2', 'f3'}
    assert metrics['formation']['followers'] == 3
    series = np.load(out / 'timeseries.npz')
    assert {'x_l1', 'x_f3', 'range_error_f2', 'range_true_f3_f1', 'formation_error'} <= set(
        series.files)
    assert (out / 'plot.png').stat().st_size > 10_000
    assert 'f3:' in proc.stdout and 'formation (worst follower)' in proc.stdout


def test_cli_names_the_parameter_of_a_bad_formation_file(tmp_path: Path) -> None:
    raw = yaml.safe_load(SIX.read_text())
    raw['/f2/supervisor']['ros__parameters']['neighbor_names'] = ['l1', 'f2', 'f1']
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(raw))
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'simulate', str(bad),
                           '--duration', '1', '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert "'/f2/supervisor.neighbor_names'" in proc.stderr and 'Traceback' not in proc.stderr


def test_readme_formation_table_is_generated_from_the_code() -> None:
    """The README's follower_* table equals `formation-keeper params formation`."""
    readme = (ROOT / 'README.md').read_text()
    block = re.search(r'<!-- params:formation -->\n(.*?)\n<!-- /params:formation -->', readme,
                      re.S)
    assert block, 'README has no params:formation block'
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'params', 'formation'],
                          capture_output=True, text=True, cwd=ROOT, timeout=60, check=True)
    assert block.group(1).strip() == proc.stdout.strip()


def test_single_agent_tools_refuse_a_formation_file() -> None:
    """ScenarioFile (launch, sweep, bench) says what a formation file is instead of merging."""
    with pytest.raises(FormationKeeperError, match='formation file'):
        ScenarioFile.load(SIX)
