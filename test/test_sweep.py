"""The randomised sweep: draws, local and Dask runs, the table, the summary and the plots."""

from __future__ import annotations

import ast
import math
from pathlib import Path
import subprocess
import sys

import pytest

from formation_keeper import sweep
from formation_keeper.core.errors import FormationKeeperError

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


def test_small_sweep_through_the_cli_writes_table_summary_and_plots(tmp_path: Path,
                                                                      capsys) -> None:  # noqa: ANN001
    """6 trials x every controller on 2 processes, as ``formation-keeper sweep`` runs them."""
    out = tmp_path / 'sweep'
    code = sweep.main([str(CONFIG), '--trials', '6', '--jobs', '2', '--duration', '30',
                       '--out', str(out), '--seed', '3', '--no-progress'])
    assert code == 0
    for name in ('sweep.csv', 'summary.md', 'sweep.json', 'success_rate.png',
                 'convergence_time.png', 'steady_rms.png', 'success_by_parameter.png'):
        assert (out / name).stat().st_size > 0, name
    table = sweep.SweepTable.read_csv(out / 'sweep.csv', {'controllers': list(
        sweep.CONTROLLER_NAMES), 'vary': list(sweep.VARY_KEYS)})
    assert len(table.rows) == 6 * len(sweep.CONTROLLER_NAMES) == 24
    assert sorted({r['trial'] for r in table.rows}) == list(range(6))
    assert table.controllers() == list(sweep.CONTROLLER_NAMES)
    for row in table.rows:
        assert row['error'] is None or row['error'] == ''
        assert set(sweep.METRIC_COLUMNS) <= set(row)
        assert 1.0 <= row['start_distance_m'] <= 30.0
        assert 0.0 <= row['noise_std_m'] <= 0.10
        assert 10.0 <= row['rate_hz'] <= 100.0
    oracle = [r for r in table.rows if r['controller'] == 'oracle']
    assert all(r['converged'] for r in oracle)   # (30 s is too short for a steady half)
    assert all(isinstance(r['success'], bool) for r in table.rows)
    summary = (out / 'summary.md').read_text()
    assert '| supervisor | 6 |' in summary and 'extremum_seeking' in summary
    assert 'supervisor success rate' in summary
    # The default base is the paper's point: no per-base section, no per-base plot.
    assert 'Per base' not in summary and not (out / 'bases.png').exists()
    assert {(r['base'], r['tag_x'], r['base_lag_s'], r['base_acceleration'])
            for r in table.rows} == {('holonomic', 0.0, 0.0, 0.0)}
    assert 'Sweep of' in capsys.readouterr().out
    pytest.importorskip('pyarrow')
    import pyarrow.parquet as pq
    assert pq.read_table(out / 'sweep.parquet').num_rows == 24


def test_trials_are_reproducible_and_independent_of_what_else_varies() -> None:
    base = sweep.BaseScenario.from_file(CONFIG)
    a = sweep.make_trials(base, 5, sweep.VARY_KEYS, seed=1, controllers=['oracle'])
    b = sweep.make_trials(base, 5, sweep.VARY_KEYS, seed=1, controllers=['oracle'])
    only = sweep.make_trials(base, 5, ('heading',), seed=1, controllers=['oracle'])
    assert [t.parameters() for t in a] == [t.parameters() for t in b]
    assert [t.heading for t in a] == [t.heading for t in only]
    assert all(t.noise_std == base.scenario.noise_std for t in only)
    assert all(t.shape == base.shape for t in only)
    # The fitted base is the file's scenario: 8 m start, the file's heading.
    assert base.start_distance == pytest.approx(8.0, abs=1e-3)
    assert base.orientation == pytest.approx(0.5, abs=1e-3)
    scn, sup = only[0].configs()
    assert scn.agent0_heading == pytest.approx(a[0].heading)
    assert sup.desired_distances == pytest.approx(base.supervisor.desired_distances, abs=1e-3)
    assert not scn.tick_on_range


def test_trials_keep_the_ticks_on_arrival_of_the_base(tmp_path: Path) -> None:
    """A base file with tick_on_range (headless model of the node's ticks) sweeps with it."""
    config = tmp_path / 'ticks.yaml'
    config.write_text(CONFIG.read_text().replace('    seed: 1\n',
                                                 '    seed: 1\n    tick_on_range: true\n', 1))
    base = sweep.BaseScenario.from_file(config)
    assert base.scenario.tick_on_range
    (trial,) = sweep.make_trials(base, 1, sweep.VARY_KEYS, seed=1, controllers=['oracle'])
    assert trial.configs()[0].tick_on_range


def test_random_triangles_are_not_degenerate() -> None:
    import numpy as np
    rng = np.random.default_rng(0)
    for _ in range(200):
        pts, target = sweep.random_triangle(rng)
        g = 2.0 * (pts[-1][None, :] - pts[:-1])
        s = np.linalg.svd(g, compute_uv=False)
        assert s[-1] / s[0] >= sweep.MIN_CONDITION
        assert np.linalg.norm(pts - target[None, :], axis=1).min() >= sweep.MIN_DESIRED


def test_sweep_on_a_dask_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip('dask.distributed')
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  protocol='tcp://', host='127.0.0.1',
                                  dashboard_address=None) as cluster:
        table = sweep.run_sweep(CONFIG, 2, controllers=('supervisor', 'oracle'),
                                duration=15.0, scheduler_address=cluster.scheduler_address,
                                progress=False)
    assert [(r['trial'], r['controller']) for r in table.rows] == [
        (0, 'supervisor'), (0, 'oracle'), (1, 'supervisor'), (1, 'oracle')]
    local = sweep.run_sweep(CONFIG, 2, controllers=('supervisor', 'oracle'), duration=15.0,
                            jobs=1, progress=False)
    for r, s in zip(table.rows, local.rows):
        assert r['final_range_error_m'] == s['final_range_error_m']


@pytest.mark.parametrize('kwargs, match', [
    ({'vary': 'heading,wind'}, "unknown key 'wind'"),
    ({'controllers': ('supervisor', 'pid')}, "unknown key 'pid'"),
    ({'trials': 0}, 'trials'),
    ({'jobs': 0}, 'jobs'),
    ({'duration': -1.0}, 'duration'),
    ({'manoeuvres': ('arc', 'loop')}, "--manoeuvres: unknown key 'loop'"),
    ({'manoeuvres': ()}, '--manoeuvres: name at least one'),
])
def test_user_mistakes_are_formation_keeper_errors(kwargs: dict, match: str) -> None:
    args = {'config_path': CONFIG, 'trials': 1, 'progress': False, 'jobs': 1, **kwargs}
    with pytest.raises(FormationKeeperError, match=match):
        sweep.run_sweep(**args)


def test_cli_reports_a_bad_vary_key_without_a_traceback(capsys) -> None:  # noqa: ANN001
    code = sweep.main([str(CONFIG), '--trials', '2', '--vary', 'heading,colour'])
    assert code == 2
    err = capsys.readouterr().err
    assert 'unknown key' in err and 'Traceback' not in err


def test_cli_reports_an_unknown_manoeuvre_class_naming_the_option(capsys) -> None:  # noqa: ANN001
    code = sweep.main([str(CONFIG), '--trials', '2', '--manoeuvres', 'arc', 'zigzag'])
    assert code == 2
    err = capsys.readouterr().err
    assert "--manoeuvres: unknown key 'zigzag'" in err and 'mixed' in err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1


def test_register_adds_the_sweep_subcommand() -> None:
    import argparse
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest='command')
    sweep.register(sub)
    args = parser.parse_args(['sweep', 'c.yaml', '--trials', '4', '--vary', 'noise,rate',
                              '--controllers', 'oracle', 'supervisor', '--scheduler',
                              'tcp://127.0.0.1:8786'])
    assert args.trials == 4 and args.vary == 'noise,rate'
    assert sweep.parse_list(args.controllers, sweep.CONTROLLER_NAMES, 'c') == (
        'oracle', 'supervisor')
    assert args.scheduler == 'tcp://127.0.0.1:8786' and callable(args.func)
    assert args.manoeuvres == ['straight']
    args = parser.parse_args(['sweep', 'c.yaml', '--trials', '4', '--manoeuvres', 'arc,steps',
                              'mixed'])
    assert args.manoeuvres == ['arc,steps', 'mixed']


def test_summary_statistics_and_targets() -> None:
    rows = []
    for trial in range(4):
        for name, conv in (('supervisor', 10.0 + trial), ('oracle', 4.0),
                           ('extremum_seeking', None if trial % 2 else 150.0)):
            rows.append({'trial': trial, 'controller': name, 'convergence_time_s': conv,
                         'steady_rms_range_error_m': 0.01, 'first_reach_time_s': conv,
                         'success': conv is not None, 'error': '', 'noise_std_m': 0.01 * trial})
    table = sweep.SweepTable(rows, {'controllers': list(sweep.CONTROLLER_NAMES),
                                    'vary': ['noise']})
    summary = {s['controller']: s for s in table.summary()}
    assert summary['supervisor']['median_convergence_s'] == pytest.approx(11.5)
    assert summary['extremum_seeking']['success_rate'] == 0.5
    assert math.isinf(summary['extremum_seeking']['median_convergence_all_s'])
    met = {what: ok for what, _, ok in table.requirements()}
    assert met['supervisor success rate >= 99 %'] is True
    assert met["supervisor median convergence <= 3x the oracle's"] is True
    assert table.paired_ratio('supervisor', 'oracle') == pytest.approx(11.5 / 4.0)
    assert 'noise_std_m' in table.markdown()


# The modules of formation_keeper/sweep, each importing only modules before it.
SWEEP_LAYERS = ('columns', 'targets', 'manoeuvres', 'bases', 'trials', 'table', 'execution',
                'plots', 'output', 'cli', '__main__', '__init__')


def _imported_modules(tree: ast.Module) -> set[str]:
    """Every module an ``import`` anywhere in ``tree`` may load (nested, TYPE_CHECKING too)."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                base = '.'.join(['formation_keeper', 'sweep'][:3 - node.level] + [base]).strip('.')
            found.add(base)
            found.update(f'{base}.{alias.name}' for alias in node.names)
    return found


def test_sweep_modules_import_one_way_and_never_the_cli() -> None:
    """No cycle inside the package, no import of formation_keeper.cli, nor of the package."""
    package = Path(sweep.__file__).parent
    trees = {p.stem: ast.parse(p.read_text()) for p in package.glob('*.py')}
    assert set(trees) == set(SWEEP_LAYERS)
    for name, tree in trees.items():
        imported = _imported_modules(tree)
        assert not {m for m in imported if m == 'formation_keeper.cli'
                    or m.startswith('formation_keeper.cli.')}, name
        inner = {m.split('.')[2] for m in imported
                 if m.startswith('formation_keeper.sweep.') and m.split('.')[2] in trees}
        earlier = set(SWEEP_LAYERS[:SWEEP_LAYERS.index(name)])
        assert inner <= earlier, f'{name} imports {sorted(inner - earlier)}'
        if name != '__init__':
            assert 'formation_keeper.sweep' not in imported, name
    proc = subprocess.run([sys.executable, '-c', 'import sys, formation_keeper.sweep; '
                           'print("formation_keeper.cli" in sys.modules)'],
                          capture_output=True, text=True, timeout=60, check=True)
    assert proc.stdout.strip() == 'False'


def test_manoeuvre_draws_are_in_range_and_make_their_paths() -> None:
    """Each class's parameters lie in the issue's ranges and give the path the class names."""
    from formation_keeper.core.path import formation_motion
    from formation_keeper.sweep import manoeuvres as man
    base = sweep.BaseScenario.from_file(CONFIG)
    heading0 = math.atan2(0.2, 0.3)      # the file's formation_velocity (0.3, 0.2)
    default = sweep.make_trials(base, 40, sweep.VARY_KEYS, seed=2, controllers=['oracle'])
    signs = {name: set() for name in man.MANOEUVRE_CLASSES}
    for name in man.MANOEUVRE_CLASSES:
        trials = sweep.make_trials(base, 40, sweep.VARY_KEYS, seed=2, controllers=['oracle'],
                                   manoeuvres=(name,))
        for trial, before in zip(trials, default):
            m = trial.manoeuvre
            assert m.name == name
            # The rest of the trial does not depend on the manoeuvre.
            assert trial.heading == before.heading and trial.shape == before.shape
            assert trial.seed == before.seed and trial.noise_std == before.noise_std
            scn, _ = trial.configs()
            assert scn.path_segments == m.segments and scn.path_repeat == m.repeat
            assert scn.formation_rotates == m.rotates
            row = trial.parameters()
            assert row['manoeuvre'] == name and row['rotates'] == m.rotates
            if name == 'straight':
                assert m.segments == () and not m.rotates
                assert m.speed == pytest.approx(math.hypot(0.3, 0.2))
                continue
            assert formation_motion(scn).heading0 == pytest.approx(heading0)
            assert [float(v) for v in row['path_segments'].split()] == pytest.approx(
                [v for seg in m.segments for v in seg], rel=1e-5)
            if name in ('arc', 'rotating'):
                ((duration, speed, rate),) = m.segments
                lo, hi = man.ARC_RADIUS if name == 'arc' else man.ROTATING_RADIUS
                assert lo <= m.radius <= hi and lo >= (10.0 if name == 'arc' else 15.0)
                assert speed == m.speed <= (0.5 if name == 'arc' else 0.4) and speed >= 0.2
                assert duration == trial.duration and not m.repeat
                assert abs(rate) == pytest.approx(speed / m.radius)
                assert m.rotates == (name == 'rotating')
                assert m.turn_deg == pytest.approx(math.degrees(rate * duration))
                signs[name].add(rate > 0)
            elif name == 'steps':
                s = m.speed
                assert 0.2 <= s <= 0.4 and m.repeat and not m.rotates and m.period == 20.0
                turn = m.segments[1][2]
                assert m.segments == ((9.0, s, 0.0), (1.0, s, turn), (9.0, s, 0.0),
                                      (1.0, s, -turn))
                assert abs(turn) == pytest.approx(math.pi / 4) and abs(m.turn_deg) == 45.0
                signs[name].add(turn > 0)
            else:
                s, stop = m.speed, m.stop
                assert 0.2 <= s <= 0.6 and 2.0 <= stop <= 5.0 and m.repeat
                assert m.segments == ((10.0, s, 0.0), (stop, 0.0, 0.0))
                assert m.period == pytest.approx(10.0 + stop) and not m.rotates
    assert all(signs[n] == {True, False} for n in ('arc', 'steps', 'rotating'))


def test_mixed_draws_every_class_with_the_parameters_of_each() -> None:
    base = sweep.BaseScenario.from_file(CONFIG)
    mixed = sweep.make_trials(base, 50, sweep.VARY_KEYS, seed=0, controllers=['oracle'],
                              manoeuvres=sweep.MANOEUVRE_CLASSES)
    counts = {n: sum(t.manoeuvre.name == n for t in mixed) for n in sweep.MANOEUVRE_CLASSES}
    assert all(4 <= c <= 18 for c in counts.values()), counts
    # A trial that draws an arc among five classes has the arc it has with arcs alone.
    arcs = sweep.make_trials(base, 50, sweep.VARY_KEYS, seed=0, controllers=['oracle'],
                             manoeuvres=('arc',))
    for a, b in zip(mixed, arcs):
        if a.manoeuvre.name == 'arc':
            assert a.manoeuvre == b.manoeuvre
    # The default is the base's motion, whatever the file: config/manoeuvres.yaml's zigzag.
    zigzag = sweep.BaseScenario.from_file(CONFIG.parent / 'manoeuvres.yaml')
    (trial,) = sweep.make_trials(zigzag, 1, (), seed=0, controllers=['oracle'])
    assert trial.manoeuvre.name == 'straight'
    assert trial.configs()[0].path_segments == zigzag.scenario.path_segments


def test_a_mixed_sweep_reports_per_class(tmp_path: Path) -> None:
    """5 short trials of two classes: rows with their manoeuvre, the per-class section, plot."""
    out = tmp_path / 'mixed'
    code = sweep.main([str(CONFIG), '--trials', '5', '--jobs', '1', '--duration', '40',
                       '--controllers', 'oracle', '--manoeuvres', 'steps,stop_go',
                       '--out', str(out), '--no-progress'])
    assert code == 0
    table = sweep.SweepTable.read_csv(out / 'sweep.csv', {'controllers': ['oracle'],
                                                          'manoeuvres': ['steps', 'stop_go']})
    assert {r['manoeuvre'] for r in table.rows} <= {'steps', 'stop_go'}
    for row in table.rows:
        assert not row['error']
        assert row['manoeuvres_counted'] >= 2
        assert row['peak_after_manoeuvre_m'] < 0.05 and row['recovery_time_s'] == 0.0
        assert isinstance(row['path_segments'], str) and row['path_repeat'] is True
    summary = (out / 'summary.md').read_text()
    assert '## Per manoeuvre class' in summary and '| steps | oracle |' in summary
    assert (out / 'manoeuvre_classes.png').stat().st_size > 0
    assert 'class_summary' in (out / 'sweep.json').read_text()


def test_per_class_summary() -> None:
    rows = []
    for trial, (cls, peak, recovery) in enumerate([
            ('steps', 0.2, 1.0), ('steps', 0.4, math.inf), ('steps', None, None),
            ('arc', None, None)]):
        for name, ok in (('supervisor', trial % 2 == 0), ('oracle', True)):
            rows.append({'trial': trial, 'controller': name, 'manoeuvre': cls,
                         'convergence_time_s': 10.0 if ok else None,
                         'steady_rms_range_error_m': 0.01 * (trial + 1),
                         'first_reach_time_s': 5.0, 'success': ok, 'error': '',
                         'peak_after_manoeuvre_m': peak if name == 'supervisor' else 0.0,
                         'recovery_time_s': recovery if name == 'supervisor' else 0.0})
    table = sweep.SweepTable(rows, {'controllers': ['supervisor', 'oracle'],
                                    'manoeuvres': ['arc', 'steps']})
    assert table.manoeuvres() == ['arc', 'steps'] and table.has_manoeuvres()
    per = {(s['manoeuvre'], s['controller']): s for s in table.class_summary()}
    steps = per[('steps', 'supervisor')]
    assert steps['trials'] == 3 and steps['success_rate'] == pytest.approx(2 / 3)
    assert steps['median_steady_rms_m'] == pytest.approx(0.02)
    assert math.isinf(steps['median_convergence_all_s']) is False
    assert steps['with_manoeuvres'] == 2
    assert steps['median_peak_after_manoeuvre_m'] == pytest.approx(0.3)
    assert steps['worst_peak_after_manoeuvre_m'] == pytest.approx(0.4)
    assert math.isinf(steps['worst_recovery_s']) and math.isinf(steps['median_recovery_s'])
    arc = per[('arc', 'supervisor')]
    assert arc['trials'] == 1 and arc['success_rate'] == 0.0 and arc['with_manoeuvres'] == 0
    assert math.isnan(arc['median_peak_after_manoeuvre_m'])
    assert math.isinf(arc['median_convergence_all_s'])
    text = table.markdown()
    assert '| steps | supervisor | 3 | 66.7 % |' in text and '| inf |' in text
    # A sweep of the base's motion alone has no per-class section.
    straight = sweep.SweepTable([{**r, 'manoeuvre': 'straight'} for r in rows],
                                {'controllers': ['supervisor', 'oracle'],
                                 'manoeuvres': ['straight']})
    assert not straight.has_manoeuvres() and 'Per manoeuvre class' not in straight.markdown()
