"""
The real-base targets, measured: unicycle agent 0 (tag on the axle, tag ahead), lag, limits.

Usage: ``python benchmarks/bench_bases.py [--triangles N] [--seeds N] [--duration S]
[--cases ...] [--controllers supervisor oracle ekf] [--json FILE]``. For every case, triangle
and seed it runs the headless closed loop on the paper's formation (constant velocity 0.3 m/s in
a random direction), 5 cm Gaussian range noise at 50 Hz, full-circle heading uncertainty, agent 0
starting 8 m from its target with a random heading, default supervisor parameters but for the
base ones of the case, and prints per case and controller:

* ``conv5_s`` / ``conv10_s``: the time after which the range-error norm stays under 5 / 10 cm
  (the run's duration if it never does);
* ``ratio5`` / ``ratio10``: those divided by the same figure of the ``holonomic`` case on the
  same triangle and seed (the reference; run first);
* ``steady_rms_m``: the RMS of the norm over the second half of the run.

Cases (simulator ``neighbor_sim`` and supervisor settings):

==========================  =====================================================================
``holonomic``               the paper's point (reference)
``unicycle_axle``           unicycle, tag on the axle (heading tracking), heading from odometry
``unicycle_ahead``          unicycle, tag 0.2 m ahead of the axle (exact off-axis point)
``unicycle_axle_lag``       + 0.3 s lag and 1 m/s^2 in the base; ``velocity_source: odom``,
                            the supervisor's ``base_time_constant`` 0.3 and ``max_acceleration`` 1
``unicycle_ahead_lag``      the same with the tag ahead
``holonomic_lag1_command``  holonomic, 1 s lag, the supervisor as before (command-driven)
``holonomic_lag1_odom``     holonomic, 1 s lag, ``velocity_source: odom`` (no lead)
``holonomic_lag1_lead``     holonomic, 1 s lag, ``velocity_source: odom``, ``base_time_constant`` 1
==========================  =====================================================================

Targets (issue: differential-drive and real bases), checked per run in ``meets``: the unicycle
cases ``ratio5 <= 1.5`` and ``steady_rms_m <= 0.02`` (0.025 with lag); the lag cases of the
unicycle ``conv5_s <= 30``; the holonomic 1 s lag cases ``ratio10 <= 1.5``.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_keeper.baselines import make_controller  # noqa: E402
from formation_keeper.blas import limit_blas_threads  # noqa: E402
from formation_keeper.core.geometry import least_squares_target  # noqa: E402
from formation_keeper.core.metrics import convergence_time  # noqa: E402
from formation_keeper.core.scenario import formation_scenario  # noqa: E402
from formation_keeper.core.simulate import simulate  # noqa: E402
from formation_keeper.sweep import random_triangle  # noqa: E402

DEFAULT_SHAPE = np.array([[0.0, 0.0], [6.0, 0.0], [3.0, 5.0]])
AHEAD = [0.2, 0.0]
UNICYCLE = {'sim': {'agent0_model': 'unicycle'}, 'sup': {'base_type': 'unicycle'}}
LAG03 = {'sim': {'base_time_constant': 0.3, 'max_acceleration': 1.0},
         'sup': {'velocity_source': 'odom', 'base_time_constant': 0.3, 'max_acceleration': 1.0}}


def _merge(*parts: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {'sim': {}, 'sup': {}}
    for part in parts:
        for key in out:
            out[key].update(part.get(key, {}))
    return out


TAG_AHEAD = {'sim': {'tag_offset': AHEAD}, 'sup': {'tag_offset': AHEAD}}
CASES: dict[str, dict[str, dict[str, Any]]] = {
    'holonomic': _merge(),
    'unicycle_axle': _merge(UNICYCLE),
    'unicycle_ahead': _merge(UNICYCLE, TAG_AHEAD),
    'unicycle_axle_lag': _merge(UNICYCLE, LAG03),
    'unicycle_ahead_lag': _merge(UNICYCLE, TAG_AHEAD, LAG03),
    'holonomic_lag1_command': _merge({'sim': {'base_time_constant': 1.0}}),
    'holonomic_lag1_odom': _merge({'sim': {'base_time_constant': 1.0},
                                   'sup': {'velocity_source': 'odom'}}),
    'holonomic_lag1_lead': _merge({'sim': {'base_time_constant': 1.0},
                                   'sup': {'velocity_source': 'odom',
                                           'base_time_constant': 1.0}}),
}


def _meets(case: str, fig: dict[str, Any]) -> bool:
    if case.startswith('unicycle'):
        rms = 0.025 if case.endswith('_lag') else 0.02
        ok = fig['ratio5'] <= 1.5 and fig['steady_rms_m'] <= rms
        return ok and (fig['conv5_s'] <= 30.0 if case.endswith('_lag') else True)
    if case.startswith('holonomic_lag1'):
        return bool(fig['ratio10'] <= 1.5)
    return True


def run_case(case: str, triangle: int, seed: int, controller: str,
             duration: float) -> dict[str, Any]:
    """One closed-loop run; its figures (the ratios are filled in by the caller)."""
    rng = np.random.default_rng([triangle, seed, 5])
    if triangle == 0:
        shape = DEFAULT_SHAPE
        target = least_squares_target(shape, np.array([5.0, 5.0, 5.0]))
    else:
        shape, target = random_triangle(np.random.default_rng([triangle, 11]))
    direction = rng.uniform(-math.pi, math.pi)
    settings = CASES[case]
    scn, sup = formation_scenario(
        shape, target, orientation=rng.uniform(-math.pi, math.pi),
        offset=rng.uniform(-10.0, 10.0, 2),
        velocity=(0.3 * math.cos(direction), 0.3 * math.sin(direction)),
        start_distance=8.0, start_bearing=rng.uniform(0.0, 2 * math.pi),
        heading=rng.uniform(-math.pi, math.pi),
        scenario_overrides={'noise_std': 0.05, 'range_rate': 50.0,
                            'seed': 1000 * triangle + seed, **settings['sim']},
        supervisor_overrides={'heading_uncertainty': math.pi, **settings['sup']})
    factory = None if controller == 'supervisor' else (
        lambda truth: make_controller(controller, truth, sup))
    res = simulate(scn, sup, duration, controller_factory=factory)
    out: dict[str, Any] = {'triangle': triangle, 'seed': seed}
    for name, threshold in (('conv5_s', 0.05), ('conv10_s', 0.10)):
        conv = convergence_time(res.t, res.range_error, threshold)
        out[name] = duration if conv is None else float(conv)
    out['steady_rms_m'] = float(res.metrics['steady_rms_range_error_m'])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--triangles', type=int, default=3, help='triangles per case (3)')
    parser.add_argument('--seeds', type=int, default=3, help='seeds per triangle (3)')
    parser.add_argument('--duration', type=float, default=90.0, help='simulated s (90)')
    parser.add_argument('--cases', nargs='+', default=list(CASES), choices=list(CASES))
    parser.add_argument('--controllers', nargs='+', default=['supervisor', 'oracle', 'ekf'])
    parser.add_argument('--json', default=None, help='write every run to this JSON file')
    args = parser.parse_args()
    limit_blas_threads()
    cases = ['holonomic'] + [c for c in args.cases if c != 'holonomic']
    started = time.perf_counter()
    reference: dict[tuple[str, int, int], dict[str, Any]] = {}
    runs = []
    for case in cases:
        for controller in args.controllers:
            figs = []
            for tri in range(args.triangles):
                for seed in range(args.seeds):
                    fig = run_case(case, tri, seed, controller, args.duration)
                    ref = reference.setdefault((controller, tri, seed), fig)
                    for key in ('5', '10'):
                        fig[f'ratio{key}'] = fig[f'conv{key}_s'] / max(ref[f'conv{key}_s'], 1e-9)
                    figs.append(fig)
            met = sum(_meets(case, f) for f in figs)
            cells = []
            for key in ('conv5_s', 'conv10_s', 'ratio5', 'ratio10', 'steady_rms_m'):
                vals = np.array([f[key] for f in figs], dtype=float)
                cells.append(f'{key} {np.median(vals):.3g} (worst {np.max(vals):.3g})')
            print(f'{case:23s} {controller:10s} meets {met}/{len(figs)}  ' + '  '.join(cells),
                  flush=True)
            runs.append({'case': case, 'controller': controller, 'runs': figs})
    print(f'wall {time.perf_counter() - started:.0f} s')
    if args.json:
        Path(args.json).write_text(json.dumps({'cases': CASES, 'runs': runs}, indent=1))


if __name__ == '__main__':
    main()
