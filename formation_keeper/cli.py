"""
The ``formation-keeper`` command (also ``python -m formation_keeper``).

Every sub-command turns user mistakes (:class:`FormationKeeperError`) into one line on stderr
and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable, Sequence

from formation_keeper import launcher
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.entry import EXIT_USER_ERROR, run_entry

__all__ = ['build_parser', 'EXIT_USER_ERROR', 'main']


def _write_table(path: Path, columns: dict[str, Any]) -> None:
    import numpy as np
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    if path.suffix == '.npz':
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in columns.items()})
    else:
        np.savetxt(path, data, delimiter=',', header=','.join(names), comments='', fmt='%.9g')


def _metrics_line(metrics: dict[str, Any]) -> str:
    """One line of the metrics.json figures a person looks at first."""
    conv = metrics['convergence_time_s']
    return (f'converged: {metrics["converged"]}'
            + (f' in {conv:.2f} s' if conv is not None else '')
            + f'; steady RMS {metrics["steady_rms_range_error_m"]:.4f} m; '
            f'final {metrics["final_range_error_m"]:.4f} m; switches {metrics["switches"]}; '
            f'gated {metrics["gated_samples"]}')


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run a headless scenario and write metrics.json, a time series and a plot."""
    import dataclasses

    import numpy as np

    from formation_keeper.analysis.plots import plot_run
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.formation import formation_sections
    from formation_keeper.core.simulate import simulate
    from formation_keeper.core.supervisor import Supervisor

    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise FormationKeeperError(f'--duration must be a positive number of seconds, got '
                                   f'{args.duration}')
    if not args.threshold > 0:
        raise FormationKeeperError(f'--threshold must be positive (m), got {args.threshold}')
    formation = formation_sections(args.config)
    if formation is not None:
        return _simulate_formation(args, formation)
    sf = ScenarioFile.load(args.config)
    scenario = sf.scenario if args.seed is None else dataclasses.replace(sf.scenario,
                                                                         seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sup = Supervisor(sf.supervisor)
    bound = sup.dwell_time_bound() if args.dwell_bound else None
    fine_bound = sup.dwell_time_bound(fine=True) if args.dwell_bound else None
    started = time.perf_counter()
    result = simulate(scenario, sf.supervisor, args.duration, threshold=args.threshold,
                      controller=sup)
    elapsed = time.perf_counter() - started
    metrics = dict(result.metrics)
    metrics['parameter_set_balls'] = len(sup.pset.balls)
    metrics['dwell_time_s'] = sf.supervisor.dwell_time
    if bound is not None:
        metrics['dwell_time_bound_s'] = bound
    if fine_bound is not None and not math.isnan(fine_bound):
        metrics['dwell_time_bound_fine_s'] = fine_bound
    metrics['real_time_factor'] = args.duration / max(elapsed, 1e-9)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    series = out / ('timeseries.npz' if args.format == 'npz' else 'timeseries.csv')
    _write_table(series, result.columns())
    speed = np.hypot(result.velocity[:, 0], result.velocity[:, 1])
    conv_txt = 'never' if metrics['convergence_time_s'] is None else \
        f'{metrics["convergence_time_s"]:.2f}'
    png = plot_run(out / 'plot.png', result.t, result.agent0, result.neighbors,
                   result.range_error, result.switch_times, speed, args.threshold,
                   title=f'{Path(args.config).name}: converged={metrics["converged"]} '
                         f'in {conv_txt} s')
    if bound is not None and sf.supervisor.dwell_time < bound:
        print(f"warning: dwell_time {sf.supervisor.dwell_time} s is below the paper's "
              f'sufficient bound {bound:.3g} s for this parameter set (the bound is '
              'conservative; the default is chosen by measurement)', file=sys.stderr)
    print(f'{_metrics_line(metrics)}; {metrics["real_time_factor"]:.0f}x real time')
    print(f'wrote {out / "metrics.json"}, {series}, {png}')
    return 0


def _simulate_formation(args: argparse.Namespace, sections: Any) -> int:
    """``simulate`` of a formation file: every follower's loop (core/formation_sim.py)."""
    from formation_keeper.analysis.plots import plot_formation
    from formation_keeper.core.formation import formation_from_sections
    from formation_keeper.core.formation_sim import simulate_formation

    if args.dwell_bound:
        raise FormationKeeperError('--dwell-bound is for single-agent files (a formation '
                                   'has one bound per follower)')
    try:
        formation = formation_from_sections(sections)
    except FormationKeeperError as exc:
        raise FormationKeeperError(f'{args.config}: {exc}') from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    result = simulate_formation(formation, args.duration, seed=args.seed,
                                threshold=args.threshold)
    elapsed = time.perf_counter() - started
    metrics = dict(result.metrics)
    metrics['formation']['real_time_factor'] = args.duration / max(elapsed, 1e-9)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    series = out / ('timeseries.npz' if args.format == 'npz' else 'timeseries.csv')
    _write_table(series, result.columns())
    total = metrics['formation']
    conv = total['convergence_time_s']
    png = plot_formation(out / 'plot.png', result, args.threshold,
                         title=f'{Path(args.config).name}: {total["followers_converged"]} of '
                               f'{total["followers"]} followers converged; the formation '
                               + ('did not' if conv is None else f'in {conv:.2f} s'))
    for name, m in metrics['followers'].items():
        print(f'{name}: {_metrics_line(m)}')
    print(f'formation (worst follower): {_metrics_line(total)}; slowest '
          f'{total["slowest_follower"]}; {total["real_time_factor"]:.0f}x real time')
    print(f'wrote {out / "metrics.json"}, {series}, {png}')
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    """Print the parameter tables (Markdown) that the README carries."""
    from formation_keeper.core.config import NEIGHBOR_SIM_NODE_PARAMETERS, SUPERVISOR_PARAMETERS
    if args.node == 'supervisor':
        specs = SUPERVISOR_PARAMETERS
        try:  # the node's own parameters need the ROS message packages
            from formation_keeper.nodes.supervisor import ALL_PARAMETERS
            specs = ALL_PARAMETERS
        except ImportError:
            print('(rclpy not importable: the node-only parameters are not listed)',
                  file=sys.stderr)
    elif args.node in ('recorder', 'range_adapter', 'formation_sim'):
        try:  # these tables live in their node modules, which need rclpy
            if args.node == 'recorder':
                from formation_keeper.nodes.recorder import RECORDER_PARAMETERS as specs
            elif args.node == 'formation_sim':
                from formation_keeper.nodes.formation_sim import ALL_PARAMETERS as specs
            else:
                from formation_keeper.nodes.range_adapter import (
                    RANGE_ADAPTER_PARAMETERS as specs,
                )
        except ImportError as exc:
            raise FormationKeeperError(
                f'the {args.node} parameters need rclpy and its message packages: '
                f'{exc}') from None
    elif args.node == 'formation':
        from formation_keeper.core.formation import FORMATION_PARAMETERS as specs
    else:
        specs = NEIGHBOR_SIM_NODE_PARAMETERS
    print(parameter_table(specs))
    return 0


def parameter_table(specs: Sequence[Any]) -> str:
    """Markdown table of a parameter spec table (name, type, default, unit, range, meaning)."""
    lines = ['| parameter | type | default | unit | range | description |',
             '| --- | --- | --- | --- | --- | --- |']
    for s in specs:
        default = s.default
        if isinstance(default, float):
            default = f'{default:.6g}'
        elif default == '':
            default = "''"
        rng = ''
        if s.minimum is not None or s.maximum is not None:
            lo = '' if s.minimum is None else f'{s.minimum:.6g}'
            hi = '' if s.maximum is None else f'{s.maximum:.6g}'
            rng = f'[{lo}, {hi}]'
        desc = s.description.replace('|', '\\|')
        lines.append(f'| `{s.name}` | {s.type} | `{default}` | {s.unit} | {rng} | {desc} |')
    return '\n'.join(lines)


def cmd_launch(args: argparse.Namespace) -> int:
    """Start the simulator, the supervisor(s) and the recorder as ROS 2 processes (launcher.py)."""
    return launcher.run_from_args(args)


def cmd_salvage(args: argparse.Namespace) -> int:
    """Make a bag left by a killed recorder valid again."""
    from formation_keeper.bag.salvage import salvage
    report = salvage(args.bag)
    print(report.summary())
    if report.tail_cut:
        print('the last record was cut by the crash; every complete message was kept')
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """Republish a bag with its recorded timing and QoS."""
    import os
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from formation_keeper.nodes.player import play
    report = play(args.bag, rate=args.rate, clock=args.clock, topics=args.topics or None,
                  loop=args.loop, wait_for_subscribers=args.wait)
    print(f'published {report.messages_published} messages in {report.wall_time:.1f} s '
          f'({report.loops} loop(s)){" - interrupted" if report.interrupted else ""}')
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Re-run the core supervisor offline on a bag's recorded inputs."""
    from formation_keeper.analysis.replay import replay, write_replay
    result = replay(args.bag, args.params)
    files = write_replay(result, args.out)
    summary = result.summary
    line = (f'replayed {summary["ticks"]} ticks from the {summary["source"]} with '
            f'{summary["parameters"]} parameters: {summary["switches"]} switches, '
            f'{summary["gated"]} gated samples')
    if summary.get('reproducible') is False and 'first_tick' in summary:
        line += (f'; the log starts at tick {summary["first_tick"]}, not 0 (the recorder joined '
                 'late): commands cannot be compared')
    if 'reproduced' in summary:
        verdict = 'reproduced' if summary['reproduced'] else 'NOT reproduced'
        line += (f'; recorded commands {verdict}'
                 f' (max difference {summary["max_command_difference_mps"]:.3g} m/s)')
    print(line)
    print('wrote ' + ', '.join(str(f) for f in files))
    if args.params is None and summary.get('reproduced') is False:
        return 1
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    """Metrics and plots of a recorded run."""
    from formation_keeper.analysis.report import analyze
    metrics = analyze(args.bag, args.out, args.params, args.threshold)
    if 'formation' in metrics:
        for name, m in metrics['followers'].items():
            print(f'{name}: {_metrics_line(m)}')
            if 'error' in m['replay']:
                print(f'warning: {name} not replayed, so no switches or gate verdicts: '
                      f'{m["replay"]["error"]}', file=sys.stderr)
        print(f'formation (worst follower, from {metrics["metrics_source"]}): '
              f'{_metrics_line(metrics["formation"])}; slowest '
              f'{metrics["formation"]["slowest_follower"]}')
    else:
        print(f'from {metrics["metrics_source"]}: {_metrics_line(metrics)}')
    if 'error' in metrics.get('replay', {}):
        print(f'warning: no replay, so no switches or gate verdicts: '
              f'{metrics["replay"]["error"]}', file=sys.stderr)
    print(f'wrote {Path(args.out) / "metrics.json"}, {Path(args.out) / "analysis.png"}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    parser = argparse.ArgumentParser(
        prog='formation-keeper',
        description='Range-only formation keeping (Cao and Morse, ECC 2007): simulate, run, '
                    'record and analyse.')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')

    p = sub.add_parser('simulate', help='run a headless scenario, write metrics, series, plot')
    p.add_argument('config', help='scenario parameters file (neighbor_sim + supervisor), or '
                                  'a formation file (neighbor_sim with follower_names + one '
                                  '/<follower>/supervisor section each)')
    p.add_argument('--duration', type=float, default=60.0, help='simulated seconds (60)')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--threshold', type=float, default=0.05,
                   help='convergence threshold on the range-error norm, m (0.05)')
    p.add_argument('--seed', type=int, default=None, help='override the scenario seed')
    p.add_argument('--format', choices=('csv', 'npz'), default='csv',
                   help='time-series format (csv)')
    p.add_argument('--dwell-bound', action='store_true',
                   help="also compute the paper's dwell-time bound (a few seconds)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('params', help='print the parameter table of a node (Markdown)')
    p.add_argument('node', choices=('supervisor', 'neighbor_sim', 'formation_sim', 'recorder',
                                    'range_adapter', 'formation'))
    p.set_defaults(func=cmd_params)

    p = sub.add_parser('launch', help='run neighbor_sim + supervisor + recorder over DDS (a '
                       'formation file: formation_sim + one supervisor per follower)')
    launcher.add_arguments(p)
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser('salvage', help='repair a bag left by a killed recorder')
    p.add_argument('bag', help='bag directory or .mcap file')
    p.set_defaults(func=cmd_salvage)

    p = sub.add_parser('play', help='republish a bag (like ros2 bag play)')
    p.add_argument('bag', help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (1.0)')
    p.add_argument('--clock', action='store_true', help='also publish /clock')
    p.add_argument('--topics', nargs='+', default=None, help='only these topics')
    p.add_argument('--loop', action='store_true', help='start again at the end')
    p.add_argument('--wait', type=float, default=1.0,
                   help='seconds to wait for subscribers before starting (1.0)')
    p.set_defaults(func=cmd_play)

    p = sub.add_parser('replay', help='re-run the supervisor offline on a bag')
    p.add_argument('bag', help='bag directory or .mcap file')
    p.add_argument('--params', default=None,
                   help='parameters file with a supervisor section (default: the recorded ones)')
    p.add_argument('--out', required=True, help='output directory')
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('analyze', help='metrics.json and plots of a bag')
    p.add_argument('bag', help='bag directory or .mcap file')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--params', default=None,
                   help='parameters file with a supervisor section (default: the recorded ones)')
    p.add_argument('--threshold', type=float, default=0.05, help='convergence threshold, m')
    p.set_defaults(func=cmd_analyze)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


def _register_sweep(sub: Any) -> None:
    from formation_keeper import sweep
    sweep.register(sub)


def _register_bench(sub: Any) -> None:
    from formation_keeper import bench
    bench.register(sub)


# Sub-commands that live in their own modules and register their own parsers.
_EXTRA_COMMANDS: list[Callable[[Any], None]] = [_register_sweep, _register_bench]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-keeper``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_entry(f'formation-keeper {args.command}', lambda: args.func(args))


if __name__ == '__main__':
    raise SystemExit(main())
