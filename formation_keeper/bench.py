"""
Benchmarks in one JSON: the supervisor's update cost, the simulator's speed, DDS and recorder.

``formation-keeper bench [--out results.json] [--quick]`` measures

* **update cost**: the wall time of one control tick of the supervisor -- every ``add_range``
  of the tick (3 links at 50 Hz with the 50 Hz control loop: 3 samples) plus ``update`` --
  timed with ``perf_counter_ns`` inside a closed-loop run of ``config/default.yaml`` that
  converges, after a warm-up (:data:`WARMUP_S`); p50, p99, mean and max in microseconds;
* **real-time factor**: simulated seconds per wall-clock second of a whole headless
  ``simulate`` run of the same scenario on one core;
* if the files exist, ``benchmarks/bench_latency.py`` (DDS latency: a range to the first
  ``cmd_vel`` that reflects it, beside a bare rclpy echo, and both processes' CPU, with their
  ratios to the echo of the same run) and ``benchmarks/bench_recorder.py`` (recorder
  throughput), each run as a subprocess with ``--json FILE`` and merged under its name (with
  ``--quick``: the script's ``--quick`` or the short settings of :data:`QUICK_ARGS`, each only
  if its ``--help`` lists the flag);

and writes them with a description of the machine (CPU model and count, Python, numpy, load
average before and after) so that runs on different days and machines can be compared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import platform
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Command
from formation_keeper.entry import run_subcommand

FloatArray = NDArray[np.float64]

#: Source tree root (``benchmarks/`` and ``config/`` live here in a checkout).
ROOT = Path(__file__).resolve().parents[1]
#: Seconds of each timed run that are warm-up (caches, the approach) and not counted.
WARMUP_S = 5.0
#: Simulated seconds of the timed runs (full / --quick).
DURATION_S = 120.0
QUICK_DURATION_S = 30.0
#: External benchmark scripts, by result key.
EXTERNAL = {'dds_latency': 'bench_latency.py', 'recorder_throughput': 'bench_recorder.py'}
#: Reduced arguments for --quick, each used only if the script's --help lists its flag.
QUICK_ARGS = {'bench_latency.py': (('--duration', '3'),),
              'bench_recorder.py': (('--sizes', '1024'), ('--seconds', '1'))}
#: Wall-clock limit of one external benchmark, s (full / --quick).
EXTERNAL_TIMEOUT_S = 1800.0
QUICK_EXTERNAL_TIMEOUT_S = 300.0


def default_config() -> Path:
    """``config/default.yaml``: the installed share directory's, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory('formation_keeper')) / 'config' / 'default.yaml'
        if path.exists():
            return path
    except Exception:  # not installed with ament: use the checkout
        pass
    return ROOT / 'config' / 'default.yaml'


class TimedSupervisor:
    """
    A :class:`Supervisor` that times every control tick: its ``add_range`` calls and ``update``.

    The simulator calls ``add_range`` for each sample due, then ``update``; the time of those
    calls is summed per tick (the simulator's own work between them is not counted).
    """

    def __init__(self, supervisor: Supervisor) -> None:
        self.supervisor = supervisor
        self.ticks_ns: list[int] = []
        self.samples: list[int] = []
        self._pending_ns = 0
        self._pending_samples = 0

    def add_range(self, link: int, t: float, value: float) -> str:
        """Offer one sample (timed)."""
        start = time.perf_counter_ns()
        verdict = self.supervisor.add_range(link, t, value)
        self._pending_ns += time.perf_counter_ns() - start
        self._pending_samples += 1
        return verdict

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """One control tick (timed, with the samples offered since the last one)."""
        start = time.perf_counter_ns()
        command = self.supervisor.update(t, ranges)
        self.ticks_ns.append(self._pending_ns + time.perf_counter_ns() - start)
        self.samples.append(self._pending_samples)
        self._pending_ns = 0
        self._pending_samples = 0
        return command


def update_cost(duration: float = DURATION_S, config: str | Path | None = None,
                warmup: float = WARMUP_S) -> dict[str, Any]:
    """
    Cost of one supervisor tick (add_range x samples + update), microseconds.

    Measured along a closed-loop run of ``config`` (default: config/default.yaml) that
    converges; the first ``warmup`` seconds are not counted.
    """
    sf = ScenarioFile.load(config or default_config())
    timed = TimedSupervisor(Supervisor(sf.supervisor))
    run = simulate(sf.scenario, sf.supervisor, duration, controller=timed)
    keep = run.t >= warmup
    costs = np.array(timed.ticks_ns, dtype=float)[keep] / 1000.0
    samples = np.array(timed.samples)[keep]
    return {'update_us_p50': float(np.percentile(costs, 50)),
            'update_us_p99': float(np.percentile(costs, 99)),
            'update_us_mean': float(costs.mean()), 'update_us_max': float(costs.max()),
            'updates': int(costs.size), 'samples_per_tick_mean': float(samples.mean()),
            'control_rate_hz': sf.supervisor.control_rate,
            'range_rate_hz': sf.scenario.range_rate, 'warmup_s': warmup,
            'run_converged': bool(run.metrics['converged']),
            'run_convergence_time_s': run.metrics['convergence_time_s']}


def real_time_factor(duration: float = DURATION_S, config: str | Path | None = None
                     ) -> dict[str, float]:
    """Simulated seconds per wall-clock second of a headless run of ``config``."""
    sf = ScenarioFile.load(config or default_config())
    start = time.perf_counter()
    simulate(sf.scenario, sf.supervisor, duration)
    elapsed = time.perf_counter() - start
    return {'simulate_duration_s': duration, 'simulate_wall_s': elapsed,
            'real_time_factor': duration / elapsed}


def _cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.lower().startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def machine() -> dict[str, Any]:
    """What the figures are measured on."""
    load = os.getloadavg() if hasattr(os, 'getloadavg') else (math.nan,) * 3
    usable: int | None
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    import scipy
    return {'python': platform.python_version(),
            'implementation': platform.python_implementation(),
            'platform': platform.platform(), 'machine': platform.machine(),
            'cpu_model': _cpu_model(), 'cpu_count': os.cpu_count(), 'cpus_usable': usable,
            'numpy': np.__version__, 'scipy': scipy.__version__,
            'loadavg_1_5_15': [float(x) for x in load],
            'time_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}


def run_external(script: Path, quick: bool, timeout: float) -> dict[str, Any]:
    """
    Run one benchmark script with ``--json FILE``; return its JSON and how the run went.

    ``status`` is ``ok``, ``missing`` (no such file), ``failed`` (non-zero exit or no JSON) or
    ``timeout``.
    """
    if not script.exists():
        return {'status': 'missing', 'script': str(script)}
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(ROOT), env.get('PYTHONPATH')) if p)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    command = [sys.executable, str(script)]
    if quick:
        try:
            helped = subprocess.run(command + ['--help'], capture_output=True, text=True,
                                    timeout=60, env=env).stdout
        except subprocess.TimeoutExpired:
            helped = ''
        if '--quick' in helped:
            command.append('--quick')
        for flag, value in QUICK_ARGS.get(script.name, ()):
            if flag in helped:
                command += [flag, value]
    with tempfile.TemporaryDirectory(prefix='fk-bench-') as tmp:
        path = Path(tmp) / 'result.json'
        started = time.perf_counter()
        try:
            proc = subprocess.run(command + ['--json', str(path)], capture_output=True,
                                  text=True, timeout=timeout, env=env, cwd=ROOT)
        except subprocess.TimeoutExpired:
            return {'status': 'timeout', 'script': str(script), 'timeout_s': timeout}
        out: dict[str, Any] = {'script': str(script), 'command': command[1:] + ['--json', '…'],
                               'returncode': proc.returncode,
                               'wall_s': time.perf_counter() - started}
        text = path.read_text() if path.exists() else ''
        if not text.strip():
            text = proc.stdout.strip()   # a script may print its JSON instead
        try:
            out['results'] = json.loads(text)
            out['status'] = 'ok' if proc.returncode == 0 else 'failed'
        except json.JSONDecodeError:
            out['status'] = 'failed'
        if out['status'] != 'ok':
            out['stderr_tail'] = proc.stderr[-2000:]
            out['stdout_tail'] = proc.stdout[-2000:]
        return out


def latency_summary(lat: dict[str, Any]) -> str:
    """One line of ``bench_latency.py``'s figures: latencies and CPU, as ratios to the echo."""
    def ms(key: str) -> str:
        r = lat.get(key, {})
        return (f'p50 {r["p50_ms"]:.2f} ms, p99 {r["p99_ms"]:.2f} ms' if r.get('count')
                else 'no samples')
    ratio = lat.get('ratio_to_echo', {})
    key = 'supervisor_first_reflecting_command'
    cpu = lat.get('cpu_percent_of_one_core', {})
    p50, p99 = (ratio.get(f'{key}_{q}', math.nan) for q in ('p50', 'p99'))
    return (f'range -> first reflecting cmd_vel {ms(key)} (x{p50:.2f}, x{p99:.2f} the '
            f'echo\'s {ms("echo")}); CPU '
            f'supervisor {cpu.get("supervisor", math.nan):.1f} % of a core, '
            f'x{ratio.get("cpu", math.nan):.2f} the echo\'s {cpu.get("echo", math.nan):.1f} %')


def run_bench(quick: bool = False, external: bool = True, config: str | Path | None = None,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every benchmark; the document that ``bench --out`` writes."""
    duration = QUICK_DURATION_S if quick else DURATION_S
    doc: dict[str, Any] = {'machine': machine(), 'quick': quick,
                           'config': str(config or default_config())}
    doc['update'] = update_cost(duration, config)
    u = doc['update']
    log(f'supervisor tick (add_range x {u["samples_per_tick_mean"]:.1f} + update): '
        f'p50 {u["update_us_p50"]:.1f} us, p99 {u["update_us_p99"]:.1f} us over '
        f'{u["updates"]} ticks')
    doc['simulate'] = real_time_factor(duration, config)
    s = doc['simulate']
    log(f'simulate: {s["real_time_factor"]:.0f}x real time ({s["simulate_duration_s"]:.0f} s '
        f'in {s["simulate_wall_s"]:.2f} s)')
    if external:
        timeout = QUICK_EXTERNAL_TIMEOUT_S if quick else EXTERNAL_TIMEOUT_S
        for key, name in EXTERNAL.items():
            result = run_external(ROOT / 'benchmarks' / name, quick, timeout)
            doc[key] = result
            log(f'{name}: {result["status"]}')
            if key == 'dds_latency' and result['status'] == 'ok':
                log(latency_summary(result['results']))
    doc['machine']['loadavg_1_5_15_after'] = [float(x) for x in os.getloadavg()]
    return doc


def cmd_bench(args: argparse.Namespace) -> int:
    """The ``bench`` sub-command."""
    if args.config is not None and not Path(args.config).exists():
        raise FormationKeeperError(f'{args.config}: no such parameters file')
    doc = run_bench(quick=args.quick, external=not args.no_external, config=args.config)
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + '\n')
    print(f'wrote {out}')
    return 0


def register(subparsers: Any) -> None:
    """Add ``bench [--out results.json] [--quick]`` to the ``formation-keeper`` commands."""
    p = subparsers.add_parser('bench', help='update cost, simulator speed, DDS latency and '
                              'recorder throughput, as JSON')
    p.add_argument('--out', default='results.json', help='JSON file to write (results.json)')
    p.add_argument('--quick', action='store_true',
                   help=f'{QUICK_DURATION_S:g} s runs instead of {DURATION_S:g} s, and the '
                   'external benchmarks in their quick form where they have one')
    p.add_argument('--no-external', action='store_true',
                   help='skip benchmarks/bench_latency.py and bench_recorder.py')
    p.add_argument('--config', default=None,
                   help='scenario parameters file (default: config/default.yaml)')
    p.set_defaults(func=cmd_bench)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``bench`` alone (``python -m formation_keeper.bench``), as the CLI does."""
    return run_subcommand('bench', register, argv)


if __name__ == '__main__':
    raise SystemExit(main())
