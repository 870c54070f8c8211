"""The sweep on real bases (``--bases``): the draws, the options, the per-base table and plot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from formation_keeper import sweep
from formation_keeper.core.body import Body
from formation_keeper.core.drive import Drive
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.sweep import bases as bm

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


def _trials(count: int, **kwargs: object) -> list[sweep.Trial]:
    base = sweep.BaseScenario.from_file(CONFIG)
    return sweep.make_trials(base, count, sweep.VARY_KEYS, seed=4, controllers=['oracle'],
                             **kwargs)


def test_unicycle_draws_are_seeded_in_range_and_leave_the_rest_of_the_trial() -> None:
    default = _trials(60)
    unicycles = _trials(60, bases=('unicycle',))
    assert [t.parameters() for t in unicycles] == [
        t.parameters() for t in _trials(60, bases=('unicycle',))]
    axle = 0
    for trial, before in zip(unicycles, default):
        b = trial.base_model
        assert b.name == 'unicycle' and b.tag[1] == 0.0
        assert b.tag[0] == 0.0 or bm.TAG_AHEAD[0] <= b.tag[0] <= bm.TAG_AHEAD[1]
        axle += b.tag[0] == 0.0
        assert 0.0 <= b.lag <= 0.5 and 0.5 <= b.acceleration <= 1.0
        # Drawn last, from a generator of its own: the rest of the trial is the default's.
        assert trial.heading == before.heading and trial.shape == before.shape
        assert trial.seed == before.seed and trial.manoeuvre == before.manoeuvre
        scn, sup = trial.configs()
        assert scn.agent0_model == 'unicycle' and scn.tag_offset == b.tag
        assert scn.base_time_constant == b.lag and scn.max_acceleration == b.acceleration
        assert sup.base_type == 'unicycle' and sup.tag_offset == b.tag
        assert sup.max_acceleration == b.acceleration and sup.base_time_constant == b.lag
        assert sup.velocity_source == 'odom' and sup.heading_source == 'odom'
        row = trial.parameters()
        assert (row['base'], row['tag_x'], row['base_lag_s'], row['base_acceleration']) == (
            'unicycle', b.tag[0], b.lag, b.acceleration)
    assert 15 <= axle <= 45
    # mixed draws both; a trial that draws a unicycle has the one it has with unicycles alone.
    mixed = _trials(60, bases=sweep.BASE_CLASSES)
    names = [t.base_model.name for t in mixed]
    assert 15 <= names.count('unicycle') <= 45
    for a, b in zip(mixed, unicycles):
        if a.base_model.name == 'unicycle':
            assert a.base_model == b.base_model
        else:
            assert a.base_model == bm.BaseModel('holonomic')


def test_the_default_base_is_the_papers_point() -> None:
    """Without ``--bases`` (or with ``holonomic``) the trial is the sweep's as before."""
    for default, holonomic in zip(_trials(5), _trials(5, bases=('holonomic',))):
        scn, sup = default.configs()
        assert (scn, sup) == holonomic.configs()
        assert Body.is_ideal(scn) and Drive(sup).ideal
    # A file written for a robot sweeps consistently: holonomic on both sides.
    robot = sweep.BaseScenario.from_file(CONFIG.parent / 'unicycle.yaml')
    (trial,) = sweep.make_trials(robot, 1, (), seed=0, controllers=['oracle'])
    scn, sup = trial.configs()
    assert Body.is_ideal(scn) and Drive(sup).ideal
    (trial,) = sweep.make_trials(robot, 1, (), seed=0, controllers=['oracle'],
                                 bases=('unicycle',))
    scn, sup = trial.configs()
    assert scn.odom_noise_std == robot.scenario.odom_noise_std == 0.01
    assert sup.max_angular_speed == robot.supervisor.max_angular_speed


def test_fixed_ranges_and_a_base_without_lag() -> None:
    (trial,) = _trials(1, bases=('unicycle',), base_lag=(0.0, 0.0),
                       base_acceleration=(0.0, 0.0))
    assert trial.base_model.lag == 0.0 and trial.base_model.acceleration == 0.0
    _, sup = trial.configs()
    # No lag: the estimator is driven by the commands; the heading still comes from odom.
    assert sup.velocity_source == 'command' and sup.heading_source == 'odom'
    (trial,) = _trials(1, bases=('unicycle',), base_lag=(0.3, 0.3),
                       base_acceleration=(0.8, 0.8))
    assert trial.base_model.lag == 0.3 and trial.base_model.acceleration == 0.8


@pytest.mark.parametrize('kwargs, match', [
    ({'bases': ('unicycle', 'tracked')}, "--bases: unknown key 'tracked'"),
    ({'bases': ()}, '--bases: name at least one'),
    ({'base_lag': ('0.5', '0.1')}, r'--base-lag needs 0 <= LO <= HI <= 10'),
    ({'base_lag': (-0.1, 0.2)}, '--base-lag needs'),
    ({'base_lag': (0.0, 11.0)}, '--base-lag needs'),
    ({'base_lag': ('a', '0.2')}, '--base-lag takes two numbers'),
    ({'base_lag': (0.1,)}, '--base-lag takes two numbers'),
    ({'base_acceleration': ('nan', '1')}, '--base-acceleration needs'),
    ({'base_acceleration': (0.0, 1.0)}, '--base-acceleration: LO must be above 0'),
])
def test_bad_bases_options_are_errors_naming_the_option(kwargs: dict, match: str) -> None:
    args = {'config_path': CONFIG, 'trials': 1, 'progress': False, 'jobs': 1, **kwargs}
    with pytest.raises(FormationKeeperError, match=match):
        sweep.run_sweep(**args)


@pytest.mark.parametrize('argv, message', [
    (['--bases', 'unicycle', 'tank'], "--bases: unknown key 'tank'"),
    (['--base-lag', '0.4', '0.2'], '--base-lag needs'),
    (['--base-acceleration', 'x', '1'], '--base-acceleration takes two numbers'),
])
def test_cli_reports_bad_bases_options_in_one_line(argv: list[str], message: str,
                                                   capsys) -> None:  # noqa: ANN001
    code = sweep.main([str(CONFIG), '--trials', '2', *argv])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and 'Traceback' not in err and len(err.strip().splitlines()) == 1


def test_register_parses_the_bases_options() -> None:
    import argparse
    parser = argparse.ArgumentParser()
    sweep.register(parser.add_subparsers(dest='command'))
    args = parser.parse_args(['sweep', 'c.yaml', '--trials', '4'])
    assert args.bases == ['holonomic']
    assert [float(v) for v in args.base_lag] == [0.0, 0.5]
    assert [float(v) for v in args.base_acceleration] == [0.5, 1.0]
    args = parser.parse_args(['sweep', 'c.yaml', '--trials', '4', '--bases', 'mixed',
                              '--base-lag', '0.1', '0.3', '--base-acceleration', '1', '2'])
    assert args.bases == ['mixed'] and args.base_lag == ['0.1', '0.3']
    assert args.base_acceleration == ['1', '2']


def test_a_mixed_bases_sweep_reports_per_base(tmp_path: Path) -> None:
    """4 short trials on both bases, with arcs too: rows with their base, the section, plot."""
    out = tmp_path / 'bases'
    code = sweep.main([str(CONFIG), '--trials', '4', '--jobs', '1', '--duration', '30',
                       '--controllers', 'supervisor', 'oracle', '--bases', 'mixed',
                       '--manoeuvres', 'straight', 'arc', '--seed', '0', '--out', str(out),
                       '--no-progress'])
    assert code == 0
    table = sweep.SweepTable.read_csv(out / 'sweep.csv', {
        'controllers': ['supervisor', 'oracle'], 'bases': list(sweep.BASE_CLASSES)})
    assert table.bases() == ['holonomic', 'unicycle'] and table.has_bases()
    for row in table.rows:
        assert not row['error']
        if row['base'] == 'holonomic':
            assert (row['tag_x'], row['base_lag_s'], row['base_acceleration']) == (0, 0, 0)
        else:
            assert 0.0 <= row['base_lag_s'] <= 0.5 and 0.5 <= row['base_acceleration'] <= 1.0
    # The oracle drives the unicycle too, and gets there.
    assert all(r['converged'] for r in table.rows if r['controller'] == 'oracle')
    summary = (out / 'summary.md').read_text()
    assert '## Per base' in summary and '| unicycle | oracle |' in summary
    assert '| holonomic | supervisor |' in summary
    assert (out / 'bases.png').stat().st_size > 0
    data = json.loads((out / 'sweep.json').read_text())
    assert data['bases'] == ['holonomic', 'unicycle'] and data['base_lag'] == [0.0, 0.5]
    assert {(s['base'], s['controller']) for s in data['base_summary']} == {
        (b, c) for b in ('holonomic', 'unicycle') for c in ('supervisor', 'oracle')}


def test_per_base_summary() -> None:
    rows = []
    for trial, base in enumerate(('unicycle', 'unicycle', 'holonomic')):
        for name, ok in (('supervisor', trial != 1), ('oracle', True)):
            rows.append({'trial': trial, 'controller': name, 'base': base,
                         'convergence_time_s': 10.0 * (trial + 1) if ok else None,
                         'steady_rms_range_error_m': 0.01 * (trial + 1),
                         'first_reach_time_s': 5.0, 'success': ok, 'error': ''})
    table = sweep.SweepTable(rows, {'controllers': ['supervisor', 'oracle'],
                                    'bases': ['holonomic', 'unicycle'],
                                    'base_lag': [0.0, 0.5], 'base_acceleration': [0.5, 1.0]})
    per = {(s['base'], s['controller']): s for s in table.base_summary()}
    uni = per[('unicycle', 'supervisor')]
    assert uni['trials'] == 2 and uni['success_rate'] == 0.5
    assert math.isinf(uni['median_convergence_all_s'])
    assert uni['median_steady_rms_m'] == pytest.approx(0.015)
    assert per[('holonomic', 'oracle')]['median_convergence_s'] == 30.0
    text = table.markdown()
    assert '| unicycle | supervisor | 2 | 50.0 % |' in text and 'a lag of 0.0-0.5 s' in text
    assert 'base_summary' in table.summary_json()
    # Only holonomic rows: no per-base section.
    holonomic = sweep.SweepTable([{**r, 'base': 'holonomic'} for r in rows],
                                 {'controllers': ['supervisor', 'oracle']})
    assert not holonomic.has_bases() and 'Per base' not in holonomic.markdown()
    assert 'base_summary' not in holonomic.summary_json()
