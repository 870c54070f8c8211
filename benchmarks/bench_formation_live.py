"""
Live formations over DDS on this machine: CPU per follower and the supervisors' ticks.

Usage::

    python benchmarks/bench_formation_live.py [--followers 1 3 6 9 12] [--duration 30] \
        [--record] [--json out.json]
    python benchmarks/bench_formation_live.py --six straight|arc --duration 90 [--runs 3]

``--param NAME:=VALUE`` passes a parameter to every supervisor (``tick_on_range:=false``: the
control timer alone, 50 ticks/s).

``--six`` runs ``formation-keeper launch`` of ``config/six_robots.yaml`` (``straight``: with
its ``path_segments`` emptied) with the recorder, then ``analyze`` of the bag: each follower's
time to stay under 10 cm and 5 cm, steady RMS, whether the replay reproduced its commands, and
the CPU line of the launcher.

For each N it writes a formation file of three leaders (the triangle of
``config/six_robots.yaml``, moving straight at 0.3 m/s) and N followers, each ranging to the
three leaders at 50 Hz per link (one hop: a supervisor's cost depends on its links, not on who
they are), each 3 m from its target. It starts ``formation_sim`` and one ``supervisor`` per
follower as separate processes on a private domain with localhost discovery, exactly as
``formation-keeper launch`` does (``--record`` adds the recorder), waits until every supervisor
ticks, lets them run ``--warm-up`` s and then measures for ``--duration`` s:

* each supervisor's CPU (``utime + stime`` of its process from ``/proc/<pid>/stat`` over the
  window, % of one core), the simulator's (and the recorder's);
* each supervisor's ticks from its input log ``~/inputs`` (one record per tick: the tick's
  node-clock time and index): ticks per second, the largest interval between ticks, and the
  *late* ticks, intervals longer than 1.5 control periods (30 ms at 50 Hz: a tick that came
  half a period or more after its due time; with ``tick_on_range`` the control timer ticks
  after any period without a range, so the intervals stay at or under one period when the
  process keeps up); records missing from the log (index gaps) are counted too;
* the 1-minute load average before and after (the machine is shared: other jobs' load shows
  there).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
from pathlib import Path
import re
import sys
import tempfile
import time
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from formation_keeper.launcher import (  # noqa: E402
    child_environment,
    LaunchedProcess,
    node_command,
    pick_domain,
    proc_cpu_seconds,
)

SIX = ROOT / 'config' / 'six_robots.yaml'
LEADERS = {'l1': (0.0, 0.0), 'l2': (0.0, 4.0), 'l3': (-3.4641, 2.0)}
OFFSET = (20.0, 10.0)
CONTROL_RATE = 50.0
LATE = 1.5           # an interval longer than this many control periods is a late tick
START_DISTANCE = 3.0
STARTUP_TIMEOUT = 60.0


def formation_file(count: int, path: Path) -> Path:
    """Write a formation of three leaders and ``count`` one-hop followers to ``path``."""
    names = list(LEADERS)
    shape = np.array(list(LEADERS.values()))
    followers = [f'f{k + 1}' for k in range(count)]
    positions, sections = [], {}
    for k, name in enumerate(followers):
        # Targets on a grid ahead of the leaders, 3.5-12 m from them.
        target = np.array([3.5 + 2.5 * (k % 4), -4.0 + 3.0 * (k // 4)])
        angle = 2.0 * math.pi * k / max(count, 1)
        start = target + START_DISTANCE * np.array([math.cos(angle), math.sin(angle)])
        positions += [float(v) for v in start + OFFSET]
        sections[f'/{name}/supervisor'] = {'ros__parameters': {
            'neighbor_names': names,
            'desired_distances': [float(np.linalg.norm(target - p)) for p in shape],
            'nominal_neighbor_positions': [float(v) for v in shape.ravel()],
            'heading_uncertainty': 3.14159, 'geometry_tolerance': 0.05}}
    doc = {'/**/neighbor_sim': {'ros__parameters': {
        'neighbor_names': names,
        'neighbor_positions': [float(v) for v in (shape + OFFSET).ravel()],
        'formation_velocity': [0.3, 0.0], 'range_rate': 50.0, 'noise_std': 0.05, 'seed': 1,
        'follower_names': followers, 'follower_positions': positions}}, **sections}
    # rcl's parser refuses YAML aliases: write every list out.
    dumper = type('NoAliases', (yaml.SafeDumper,), {'ignore_aliases': lambda *_: True})
    path.write_text(yaml.dump(doc, Dumper=dumper, sort_keys=False))
    return path


def _load() -> float:
    return os.getloadavg()[0]


def measure(count: int, duration: float, warm_up: float, record: bool,
            workdir: Path, params: list[str] | None = None) -> dict[str, Any]:
    """Run one formation of ``count`` followers and return its figures."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from formation_keeper.core.inputbatch import message_records
    from formation_keeper.core.inputlog import decode_inputs

    config = formation_file(count, workdir / f'formation_{count}.yaml')
    domain = pick_domain()
    env = child_environment(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    load_before = _load()
    log = open(workdir / f'formation_{count}.log', 'w')  # noqa: SIM115 - closed below
    children: dict[str, LaunchedProcess] = {}
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    node = rclpy.create_node('bench_formation_live', context=ctx,
                             start_parameter_services=False)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    names = [f'f{k + 1}' for k in range(count)]
    ticks: dict[str, list[tuple[float, int]]] = {n: [] for n in names}
    window = {'on': False}

    def on_inputs(name: str, msg: Float64MultiArray) -> None:
        for record_ in message_records(msg):
            tick = decode_inputs(list(record_))
            if window['on'] or not ticks[name]:
                ticks[name].append((tick.t, tick.tick))

    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    for name in names:
        node.create_subscription(Float64MultiArray, f'/{name}/supervisor/inputs',
                                 lambda msg, name=name: on_inputs(name, msg), qos)
    try:
        base = ['--ros-args', '--params-file', str(config)]
        if record:
            children['recorder'] = LaunchedProcess.start(
                'recorder', node_command('recorder') + base
                + ['-p', f'bag_path:={workdir / f"bag_{count}"}'], env, out=log)
        children['formation_sim'] = LaunchedProcess.start(
            'formation_sim', node_command('formation_sim')
            + ['--ros-args', '-p', f'formation_file:={config}'], env, out=log)
        for name in names:
            extra = [a for p in params or [] for a in ('-p', p)]
            children[name] = LaunchedProcess.start(
                name, node_command('supervisor') + base + ['-r', f'__ns:=/{name}'] + extra,
                env, out=log)
        end = time.monotonic() + STARTUP_TIMEOUT + 5.0 * count
        while time.monotonic() < end and not all(ticks.values()):
            executor.spin_once(timeout_sec=0.05)
            dead = [n for n, p in children.items() if not p.running()]
            if dead:
                log.flush()
                raise RuntimeError(f'{", ".join(dead)} exited early: '
                                   + Path(log.name).read_text()[-2000:])
        if not all(ticks.values()):
            raise RuntimeError(f'not every supervisor ticked within the start-up timeout; '
                               f'see {log.name}')
        end = time.monotonic() + warm_up
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        for series in ticks.values():
            series.clear()
        cpu0 = {n: proc_cpu_seconds(p.pid) for n, p in children.items()}
        wall0 = time.monotonic()
        window['on'] = True
        end = wall0 + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        cpu1 = {n: proc_cpu_seconds(p.pid) for n, p in children.items()}
        wall = time.monotonic() - wall0
        window['on'] = False
        # The input log comes in batches of 0.1 s: take in the ones still on their way.
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        for proc in children.values():
            proc.stop()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        log.close()
    cpu = {n: 100.0 * (cpu1[n] - cpu0[n]) / wall for n in children}
    per = {}
    period = 1.0 / CONTROL_RATE
    for name in names:
        t = np.array([tk[0] for tk in ticks[name]])
        index = np.array([tk[1] for tk in ticks[name]])
        t_window = t[t <= t[0] + wall] if t.size else t
        gaps = np.diff(t_window)
        per[name] = {
            'cpu_percent': cpu[name],
            'ticks': int(t_window.size),
            'ticks_per_s': float(t_window.size / wall),
            'max_interval_ms': float(gaps.max() * 1e3) if gaps.size else None,
            'p99_interval_ms': float(np.percentile(gaps, 99) * 1e3) if gaps.size else None,
            'late_ticks': int(np.count_nonzero(gaps > LATE * period)),
            'missing_records': int(np.count_nonzero(np.diff(index) != 1)),
        }
    sup = [per[n]['cpu_percent'] for n in names]
    return {
        'followers': count, 'window_s': wall, 'domain': domain, 'params': params or [],
        'load_1min_before': load_before, 'load_1min_after': _load(),
        'supervisor_cpu_percent_mean': float(np.mean(sup)),
        'supervisor_cpu_percent_max': float(np.max(sup)),
        'supervisors_cpu_percent_total': float(np.sum(sup)),
        'formation_sim_cpu_percent': cpu['formation_sim'],
        'recorder_cpu_percent': cpu.get('recorder'),
        'late_ticks_total': sum(p['late_ticks'] for p in per.values()),
        'ticks_total': sum(p['ticks'] for p in per.values()),
        'max_interval_ms': max(p['max_interval_ms'] or 0.0 for p in per.values()),
        'missing_records_total': sum(p['missing_records'] for p in per.values()),
        'per_follower': per,
    }


def _print(result: dict[str, Any]) -> None:
    rec = result['recorder_cpu_percent']
    print(f'N = {result["followers"]:2d}: supervisor CPU mean '
          f'{result["supervisor_cpu_percent_mean"]:.1f} % (max '
          f'{result["supervisor_cpu_percent_max"]:.1f} %, all '
          f'{result["supervisors_cpu_percent_total"]:.0f} %), formation_sim '
          f'{result["formation_sim_cpu_percent"]:.1f} %'
          + (f', recorder {rec:.1f} %' if rec is not None else '')
          + f'; ticks {result["ticks_total"]}, late {result["late_ticks_total"]}, max interval '
          f'{result["max_interval_ms"]:.1f} ms, missing records '
          f'{result["missing_records_total"]}; load {result["load_1min_before"]:.2f} -> '
          f'{result["load_1min_after"]:.2f}', flush=True)


CPU_LINE = re.compile(r'\[launcher\] CPU over ([0-9.]+) s \(% of one core\): (.*), load average')


def six(path: str, duration: float, runs: int, workdir: Path) -> list[dict[str, Any]]:
    """
    ``formation-keeper launch config/six_robots.yaml --bag`` (``path`` straight: its
    ``path_segments`` emptied) and ``analyze`` of the bag at 10 and 5 cm, ``runs`` times.
    """
    from formation_keeper.analysis.report import analyze
    from formation_keeper.launcher import run_launch
    doc = yaml.safe_load(SIX.read_text())
    if path == 'straight':
        doc['/**/neighbor_sim']['ros__parameters']['path_segments'] = []
    dumper = type('NoAliases', (yaml.SafeDumper,), {'ignore_aliases': lambda *_: True})
    config = workdir / f'six_{path}.yaml'
    config.write_text(yaml.dump(doc, Dumper=dumper, sort_keys=False))
    results = []
    for run in range(runs):
        bag = workdir / f'six_{path}_{run}'
        out = io.StringIO()
        load_before = _load()
        code = run_launch(config, duration, bag, True, out=out)
        load_after = _load()
        text = out.getvalue()
        (workdir / f'launch_{path}_{run}.log').write_text(text)
        if code != 0:
            raise RuntimeError(f'launch failed ({code}): {text[-3000:]}')
        cpu = CPU_LINE.search(text)
        shares = ({k: float(v) for k, v in (item.rsplit(' ', 1) for item in
                                            cpu.group(2).split(', '))} if cpu else {})
        result: dict[str, Any] = {'path': path, 'run': run, 'duration_s': duration,
                                  'load_1min_before': load_before,
                                  'load_1min_after': load_after, 'cpu_percent': shares}
        for threshold in (0.1, 0.05):
            metrics = analyze(bag, workdir / f'analysis_{path}_{run}_{threshold}',
                              threshold=threshold)
            result[f'under_{threshold:g}'] = {
                name: m['convergence_time_s'] for name, m in metrics['followers'].items()}
            result[f'formation_under_{threshold:g}'] = metrics['formation'][
                'convergence_time_s']
            result['steady_rms_m'] = {name: m['steady_rms_range_error_m']
                                      for name, m in metrics['followers'].items()}
            result['reproduced'] = {name: m['replay'].get('reproduced')
                                    for name, m in metrics['followers'].items()}
        print(json.dumps(result), flush=True)
        results.append(result)
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark for every N (or the six robots) and print (and write) the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--followers', type=int, nargs='+', default=[1, 3, 6, 9, 12])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='measurement window per N (s); with --six, the run (s)')
    parser.add_argument('--warm-up', type=float, default=5.0,
                        help='seconds between the first tick of every supervisor and the window')
    parser.add_argument('--record', action='store_true', help='also run the recorder')
    parser.add_argument('--six', choices=('straight', 'arc'), default=None,
                        help='instead: launch config/six_robots.yaml (straight: without its '
                        'arc) with the recorder and analyze the bag, --runs times')
    parser.add_argument('--runs', type=int, default=1, help='with --six: how many runs')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='a parameter for every supervisor (e.g. tick_on_range:=false)')
    parser.add_argument('--keep', default=None,
                        help='with --six: keep the files, bags and analyses in this new directory')
    parser.add_argument('--json', default=None, help='write the figures to this file')
    args = parser.parse_args(argv)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    if args.six is not None:
        if args.keep:
            Path(args.keep).mkdir(parents=True, exist_ok=True)
            found = six(args.six, args.duration, args.runs, Path(args.keep))
        else:
            with tempfile.TemporaryDirectory(prefix='bench_formation_six_') as tmp:
                found = six(args.six, args.duration, args.runs, Path(tmp))
        if args.json:
            Path(args.json).write_text(json.dumps({'cpus': os.cpu_count(), 'six': found},
                                                  indent=2) + '\n')
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix='bench_formation_live_') as tmp:
        for count in args.followers:
            result = measure(count, args.duration, args.warm_up, args.record, Path(tmp),
                             args.param)
            _print(result)
            results.append(result)
            time.sleep(2.0)
    out = {'cpus': os.cpu_count(), 'record': args.record, 'duration_s': args.duration,
           'params': args.param,
           'control_rate_hz': CONTROL_RATE, 'late_factor': LATE, 'results': results}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
