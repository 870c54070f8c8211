"""
Measure candidate defaults of the design constants on the standard triangle.

Each candidate (lambda, lambda_0, tau_D) runs the shipped scenario (config/default.yaml: 5 cm
Gaussian noise at 50 Hz, a full-circle heading prior, a start 8 m from the target) for 60 s at
eight (heading, seed) pairs, plus a 120 s run with 5 % NLOS outliers and 20 % dropouts. It prints
the worst convergence time to 5 cm, the worst steady RMS, the worst peak/initial ratio and the
NLOS steady RMS. Usage: ``python benchmarks/tune_defaults.py [--grid]``.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import itertools
import math
from pathlib import Path

from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'
CASES = ((2.0, 1), (-2.5, 2), (0.0, 3), (4.0, 4), (1.0, 5), (3.0, 6), (5.0, 7), (-1.0, 8))
CANDIDATES = ((1.0, 0.3, 1.0), (0.8, 0.3, 1.0), (0.6, 0.3, 1.0), (0.6, 0.2, 1.0),
              (0.6, 0.15, 1.0), (0.6, 0.2, 0.5), (0.6, 0.2, 2.0), (0.5, 0.25, 1.0))


def evaluate(lam: float, lam0: float, dwell: float) -> dict[str, float]:
    """Worst-case figures of one candidate over CASES, and its NLOS run."""
    sf = ScenarioFile.load(CONFIG)
    sup = dc.replace(sf.supervisor, estimator_margin=lam, convergence_rate=lam0,
                     dwell_time=dwell, computation_time=min(0.1, dwell))
    conv, rms, ratio = [], [], []
    for heading, seed in CASES:
        scn = dc.replace(sf.scenario, agent0_heading=heading, seed=seed)
        m = simulate(scn, sup, 60.0).metrics
        conv.append(m['convergence_time_s'] if m['converged'] else math.inf)
        rms.append(m['steady_rms_range_error_m'])
        ratio.append(m['peak_range_error_m'] / m['initial_range_error_m'])
    nlos = dc.replace(sf.scenario, outlier_rate=0.05, dropout_rate=0.2, seed=11)
    m = simulate(nlos, sup, 120.0).metrics
    return {'conv_worst': max(conv), 'conv_median': sorted(conv)[len(conv) // 2],
            'rms_worst': max(rms), 'peak_ratio_worst': max(ratio),
            'nlos_rms': m['steady_rms_range_error_m']}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--grid', action='store_true',
                        help='a full grid instead of the listed candidates (slow)')
    args = parser.parse_args()
    cands = CANDIDATES
    if args.grid:
        cands = tuple(c for c in itertools.product((0.5, 0.6, 0.8, 1.0), (0.15, 0.2, 0.3),
                                                   (0.5, 1.0, 2.0)) if c[1] < c[0])
    print('| lambda | lambda_0 | tau_D | conv. median (s) | conv. worst (s) | steady RMS worst '
          '(m) | peak / initial worst | NLOS+dropout steady RMS (m) |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- |')
    for lam, lam0, dwell in cands:
        r = evaluate(lam, lam0, dwell)
        print(f'| {lam} | {lam0} | {dwell} | {r["conv_median"]:.1f} | {r["conv_worst"]:.1f} | '
              f'{r["rms_worst"]:.4f} | {r["peak_ratio_worst"]:.2f} | {r["nlos_rms"]:.4f} |',
              flush=True)


if __name__ == '__main__':
    main()
