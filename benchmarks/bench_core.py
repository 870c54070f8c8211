"""
Headless benchmarks: cost of one supervisor update and the real-time factor of ``simulate``.

Usage: ``python benchmarks/bench_core.py [--json PATH] [--duration S]``. The update cost is
timed per call with ``perf_counter_ns`` on the default scenario's range stream (3 links at
50 Hz, one update per tick with its samples), after a warm-up; the real-time factor is
simulated seconds per wall-clock second of a whole closed-loop run on one core.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import platform
import time

import numpy as np

from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


def update_cost(duration: float) -> dict[str, float]:
    """Per-update cost in microseconds (p50, p99, mean) along a converging run."""
    sf = ScenarioFile.load(CONFIG)
    run = simulate(sf.scenario, sf.supervisor, duration)
    sup = Supervisor(sf.supervisor)
    dt = 1.0 / sf.supervisor.control_rate
    costs = []
    for i, t in enumerate(run.t):
        ranges = run.ranges_true[i] + 0.05 * np.sin(7.0 * i + np.arange(3))
        start = time.perf_counter_ns()
        for link in range(3):
            sup.add_range(link, float(t), float(ranges[link]))
        sup.update(float(t))
        costs.append(time.perf_counter_ns() - start)
    c = np.array(costs[int(5.0 / dt):]) / 1000.0
    return {'update_us_p50': float(np.percentile(c, 50)),
            'update_us_p99': float(np.percentile(c, 99)),
            'update_us_mean': float(c.mean()), 'updates': int(c.size)}


def real_time_factor(duration: float) -> dict[str, float]:
    """Simulated seconds per wall-clock second for the default scenario."""
    sf = ScenarioFile.load(CONFIG)
    start = time.perf_counter()
    simulate(sf.scenario, sf.supervisor, duration)
    elapsed = time.perf_counter() - start
    return {'simulate_duration_s': duration, 'simulate_wall_s': elapsed,
            'real_time_factor': duration / elapsed}


def machine() -> dict[str, object]:
    """What the figures were measured on."""
    load = os.getloadavg()
    return {'python': platform.python_version(), 'machine': platform.machine(),
            'cpus': os.cpu_count(), 'loadavg_1min_at_start': load[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--json', type=Path, default=None)
    parser.add_argument('--duration', type=float, default=120.0)
    args = parser.parse_args()
    out: dict[str, object] = {'machine': machine()}
    out['update'] = update_cost(args.duration)
    out['simulate'] = real_time_factor(args.duration)
    u, s = out['update'], out['simulate']
    print(f'supervisor update (3 samples + 1 tick): p50 {u["update_us_p50"]:.1f} us, '
          f'p99 {u["update_us_p99"]:.1f} us over {u["updates"]} updates')
    print(f'simulate: {s["real_time_factor"]:.0f}x real time '
          f'({s["simulate_duration_s"]:.0f} s in {s["simulate_wall_s"]:.2f} s)')
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + '\n')


if __name__ == '__main__':
    main()
