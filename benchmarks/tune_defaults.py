"""
Measure candidate defaults of the design constants on the standard triangle.

For each (lambda, lambda_0, tau_D, hysteresis) candidate: 5 cm Gaussian noise at 50 Hz, a
full-circle heading prior, starts 8 m from the target at several headings and seeds. Prints
median/worst convergence time to 5 cm, steady RMS and peak/initial ratio, plus an NLOS+dropout
case. Usage: ``python benchmarks/tune_defaults.py [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import itertools
import math
from pathlib import Path

import numpy as np

from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


def run(candidate: dict, headings: list[float], seeds: list[int], duration: float,
        nlos: bool) -> dict:
    sf = ScenarioFile.load(CONFIG)
    sup = dc.replace(sf.supervisor, **candidate)
    conv, rms, ratio = [], [], []
    for heading, seed in itertools.product(headings, seeds):
        scn = dc.replace(sf.scenario, agent0_heading=heading, seed=seed)
        if nlos:
            scn = dc.replace(scn, outlier_rate=0.05, dropout_rate=0.2)
        m = simulate(scn, sup, duration).metrics
        conv.append(m['convergence_time_s'] if m['converged'] else math.inf)
        rms.append(m['steady_rms_range_error_m'])
        ratio.append(m['peak_range_error_m'] / m['initial_range_error_m'])
    return {'conv_median': float(np.median(conv)), 'conv_worst': float(np.max(conv)),
            'rms_median': float(np.median(rms)), 'rms_worst': float(np.max(rms)),
            'peak_ratio_worst': float(np.max(ratio))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args()
    lambdas = [0.6, 0.8, 1.0]
    lambda0s = [0.2, 0.3]
    dwell = [0.5, 1.0, 2.0]
    hyst = [0.0, 0.02]
    headings = [0.0, 2.0, -2.5, 4.0]
    seeds = [1, 2] if args.quick else [1, 2, 3]
    print('lambda lambda0 tauD hyst | conv_med conv_worst rms_med rms_worst peak_ratio | '
          'NLOS rms_worst')
    for lam, lam0, td, h in itertools.product(lambdas, lambda0s, dwell, hyst):
        if lam0 >= lam:
            continue
        cand = {'estimator_margin': lam, 'convergence_rate': lam0, 'dwell_time': td,
                'computation_time': min(0.1, td), 'switch_hysteresis': h}
        r = run(cand, headings, seeds, 60.0, False)
        rn = run(cand, headings[:2], seeds[:1], 120.0, True)
        print(f'{lam:5.2f} {lam0:5.2f} {td:4.1f} {h:4.2f} | {r["conv_median"]:6.2f} '
              f'{r["conv_worst"]:6.2f} {r["rms_median"]:.4f} {r["rms_worst"]:.4f} '
              f'{r["peak_ratio_worst"]:.2f} | {rn["rms_worst"]:.4f}', flush=True)


if __name__ == '__main__':
    main()
