"""The sweep on real bases (``--bases``): the draws, the options, the per-base table and plot."""

from __future__ import annotations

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
