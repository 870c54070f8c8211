"""
The manoeuvre targets, measured: arcs, heading steps, stop-and-go, rotating formations.

Usage: ``python benchmarks/bench_manoeuvres.py [--config FILE] [--triangles N] [--seeds N]
[--duration S] [--controllers supervisor oracle ekf] [--json FILE]``. For every class, triangle
and seed it runs the headless closed loop (5 cm Gaussian range noise, 50 Hz, full-circle heading
uncertainty, agent 0 starting 5-10 m from its target, the supervisor parameters of ``--config``:
config/default.yaml, the defaults, by default; ``--set track_estimator_margin=0`` for the fine
mode alone) and prints, per class and controller, the figures the targets are stated in:

* ``arc`` (radius 10-20 m, 0.5 m/s, translating), ``arc_slow`` (radius 10-40 m, 0.2-0.4 m/s,
  translating: the rest of the target's "radius >= 10 m at <= 0.5 m/s", accelerations of
  1-16 mm/s^2 against arc's 12.5-25) and ``arc_rotating`` (radius 15-25 m, 0.4 m/s,
  ``formation_rotates``): steady RMS of the range-error norm (second half of the run) and the
  time of the first entry under 10 cm;
* ``steps`` (45 degrees turned over 1 s every 10 s, 0.4 m/s) and ``stop_go`` (0.6 m/s, 10 s
  moving, 3 s stopped): after each manoeuvre that starts once the run is under 10 cm, the peak
  of the norm before the next one and the time until it is back under 10 cm for good (within
  that window); and the RMS over the run after the first entry under 10 cm;
* ``straight`` (0.36 m/s, the paper's case): the same as arcs.

Triangles are drawn as the sweep draws them (``formation_keeper.sweep.random_triangle``) after
the first one, which is the default triangle. A controller's row ``meets`` says whether every
run of the class met its targets. Plain prints and a JSON file; no plots.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import time
from typing import Any

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_keeper.baselines import make_controller  # noqa: E402
from formation_keeper.blas import limit_blas_threads  # noqa: E402
from formation_keeper.core.config import ScenarioFile  # noqa: E402
from formation_keeper.core.scenario import formation_scenario  # noqa: E402
from formation_keeper.core.simulate import simulate  # noqa: E402
from formation_keeper.sweep import random_triangle  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'
THRESHOLD = 0.10      # m: "under 10 cm"
QUARTER = math.pi / 4

# The targets per class.
TARGETS = {
    'straight': {'steady_rms_m': 0.03, 'first_10cm_s': 40.0},
    'arc': {'steady_rms_m': 0.03, 'first_10cm_s': 40.0},
    'arc_slow': {'steady_rms_m': 0.03, 'first_10cm_s': 40.0},
    'arc_rotating': {'steady_rms_m': 0.10},
    'steps': {'peak_m': 0.4, 'recovery_s': 6.0, 'rms_after_first_m': 0.10},
    'stop_go': {'peak_m': 0.4, 'recovery_s': 6.0, 'rms_after_first_m': 0.10},
}


def _path(kind: str, rng: np.random.Generator) -> tuple[list[float], bool, bool, list[float]]:
    """``(path_segments, path_repeat, formation_rotates, manoeuvre onsets)`` of a class."""
    side = 1.0 if rng.random() < 0.5 else -1.0
    if kind == 'straight':
        return [1000.0, 0.36, 0.0], False, False, []
    if kind == 'arc':
        radius = rng.uniform(10.0, 20.0)
        return [1000.0, 0.5, side * 0.5 / radius], False, False, []
    if kind == 'arc_slow':
        radius, speed = rng.uniform(10.0, 40.0), rng.uniform(0.2, 0.4)
        return [1000.0, speed, side * speed / radius], False, False, []
    if kind == 'arc_rotating':
        radius = rng.uniform(15.0, 25.0)
        return [1000.0, 0.4, side * 0.4 / radius], False, True, []
    if kind == 'steps':
        turn = QUARTER  # over 1 s
        onsets = [9.0 + 10.0 * k for k in range(100)]
        return [9.0, 0.4, 0.0, 1.0, 0.4, side * turn, 9.0, 0.4, 0.0, 1.0, 0.4, -side * turn], \
            True, False, onsets
    if kind == 'stop_go':
        onsets = sorted([10.0 + 13.0 * k for k in range(100)]
                        + [13.0 + 13.0 * k for k in range(100)])
        return [10.0, 0.6, 0.0, 3.0, 0.0, 0.0], True, False, onsets
    raise ValueError(kind)


def _figures(t: np.ndarray, err: np.ndarray, onsets: list[float]) -> dict[str, Any]:
    below = np.nonzero(err < THRESHOLD)[0]
    first = float(t[below[0]]) if below.size else math.inf
    half = t >= 0.5 * t[-1]
    out: dict[str, Any] = {
        'first_10cm_s': first,
        'steady_rms_m': float(np.sqrt(np.mean(err[half] ** 2))),
        'rms_after_first_m': (float(np.sqrt(np.mean(err[t >= first] ** 2)))
                              if below.size else math.inf)}
    if onsets:
        # Per manoeuvre once the run is under 10 cm: the peak before the next one, and the
        # time from its onset to the end of its last excursion over 10 cm before the next
        # onset; an excursion still going on at the next onset counts whole (to its end,
        # inf if the run ends above).
        peaks, recoveries = [], []
        above = err >= THRESHOLD
        n = len(err)
        for a, b in zip(onsets, onsets[1:]):
            if a < first or b > t[-1]:
                continue        # before the first convergence, or cut by the end of the run
            idx = np.nonzero((t >= a) & (t < b))[0]
            if not idx.size:
                continue
            peaks.append(float(err[idx].max()))
            hits = idx[above[idx]]
            if not hits.size:
                recoveries.append(0.0)
                continue
            end = int(hits[-1]) + 1
            while end < n and above[end]:
                end += 1
            recoveries.append(float(t[end] - a) if end < n else math.inf)
        out['peak_m'] = max(peaks) if peaks else math.inf
        out['recovery_s'] = max(recoveries) if recoveries else math.inf
        out['manoeuvres'] = len(peaks)
    return out


def run_case(kind: str, triangle: int, seed: int, controller: str, duration: float,
             base: ScenarioFile) -> dict[str, Any]:
    """One closed-loop run of a class; its figures."""
    rng = np.random.default_rng([triangle, seed, 7])
    if triangle == 0:
        shape = np.array(base.supervisor.nominal_neighbor_positions)
        target = None
    else:
        shape, target = random_triangle(np.random.default_rng([triangle, 11]))
    if target is None:
        from formation_keeper.core.geometry import least_squares_target
        target = least_squares_target(shape, np.array(base.supervisor.desired_distances))
    segments, repeat, rotates, onsets = _path(kind, rng)
    heading = rng.uniform(-math.pi, math.pi)
    direction = rng.uniform(-math.pi, math.pi)
    sup_over = {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in vars(base.supervisor).items()
                if k not in ('neighbor_names', 'desired_distances',
                             'nominal_neighbor_positions', 'target_side')}
    scn, sup = formation_scenario(
        shape, target, orientation=rng.uniform(-math.pi, math.pi),
        offset=rng.uniform(-10.0, 10.0, 2),
        velocity=(math.cos(direction), math.sin(direction)),
        start_distance=rng.uniform(5.0, 10.0), start_bearing=rng.uniform(0.0, 2 * math.pi),
        heading=heading,
        scenario_overrides={'noise_std': 0.05, 'range_rate': 50.0, 'seed': 1000 * triangle + seed,
                            'path_segments': segments, 'path_repeat': repeat,
                            'formation_rotates': rotates},
        supervisor_overrides={**sup_over, 'heading_uncertainty': math.pi})
    res = simulate(scn, sup, duration,
                   controller_factory=lambda truth: make_controller(controller, truth, sup))
    return _figures(res.t, res.range_error, onsets)


def _meets(kind: str, fig: dict[str, Any]) -> bool:
    return all(fig.get(k, math.inf) <= bound for k, bound in TARGETS[kind].items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--config', default=str(CONFIG),
                        help='parameters file whose supervisor section is used '
                        '(config/default.yaml)')
    parser.add_argument('--triangles', type=int, default=3, help='triangles per class (3)')
    parser.add_argument('--seeds', type=int, default=3, help='seeds per triangle (3)')
    parser.add_argument('--duration', type=float, default=120.0, help='simulated s (120)')
    parser.add_argument('--classes', nargs='+', default=list(TARGETS), choices=list(TARGETS))
    parser.add_argument('--controllers', nargs='+', default=['supervisor', 'oracle', 'ekf'])
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='override a supervisor parameter (repeatable), e.g. '
                        'track_estimator_margin=0')
    parser.add_argument('--json', default=None, help='write every run to this JSON file')
    args = parser.parse_args()
    limit_blas_threads()
    overrides = {}
    for item in args.set:
        name, _, value = item.partition('=')
        overrides[name.strip()] = yaml.safe_load(value)
    base = ScenarioFile.load(args.config, {'supervisor': overrides})
    runs = []
    started = time.perf_counter()
    for kind in args.classes:
        for controller in args.controllers:
            figs = [run_case(kind, tri, seed, controller, args.duration, base)
                    for tri in range(args.triangles) for seed in range(args.seeds)]
            runs.append({'class': kind, 'controller': controller, 'config': args.config,
                         'overrides': overrides, 'runs': figs})
            keys = [k for k in figs[0] if k != 'manoeuvres']
            cells = []
            for k in keys:
                vals = np.array([f[k] for f in figs], dtype=float)
                cells.append(f'{k} median {np.median(vals):.3f} worst {np.max(vals):.3f}')
            met = sum(_meets(kind, f) for f in figs)
            print(f'{kind:12s} {controller:10s} meets {met}/{len(figs)}  ' + '  '.join(cells),
                  flush=True)
    print(f'wall {time.perf_counter() - started:.0f} s')
    if args.json:
        Path(args.json).write_text(json.dumps({'targets': TARGETS, 'runs': runs}, indent=1))


if __name__ == '__main__':
    main()
