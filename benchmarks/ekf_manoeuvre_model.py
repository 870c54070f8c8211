"""
The EKF bank's models on the sweep's manoeuvre classes: the measurement that chose its default.

Runs the EKF bank with each of the tunings below on the same trials of every manoeuvre class
(``make_trials(..., manoeuvres=(class,))`` around ``config/default.yaml``, all five dimensions
varied, seed 0, 120 s) and prints, per tuning and class, the success rate, the median steady
RMS range error and, for steps and stop-and-go, the median peak after a manoeuvre: the table
of :mod:`formation_keeper.baselines.ekf`'s docstring (whose straight column of the first and
last rows is ``--trials 20 --classes straight``). With the repository on ``PYTHONPATH``:

    python benchmarks/ekf_manoeuvre_model.py [--trials 6] [--classes straight,arc] [--jobs 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from formation_keeper.baselines.ekf import (
    CONSTANT_VELOCITY_TUNING,
    DEFAULT_TUNING,
    EkfController,
    EkfTuning,
)
from formation_keeper.blas import limit_blas_threads
from formation_keeper.core.metrics import manoeuvre_response
from formation_keeper.core.path import formation_motion
from formation_keeper.core.simulate import simulate
from formation_keeper.sweep.manoeuvres import MANOEUVRE_CLASSES
from formation_keeper.sweep.targets import SETTLED_FRACTION, SUCCESS_RMS_BOUND
from formation_keeper.sweep.trials import BaseScenario, DEFAULT_DURATION, make_trials, VARY_KEYS

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'default.yaml'
_NO_MANOEUVRE = {'turn_rate_sigma': 0.0, 'turn_rate_noise': 0.0, 'manoeuvre_velocity_noise': 0.0}
#: The models compared, in the order of the table.
TUNINGS: dict[str, EkfTuning] = {
    'constant velocity (the first)': CONSTANT_VELOCITY_TUNING,
    'velocity noise 1e-4, heading 1e-3': dataclasses.replace(DEFAULT_TUNING, **_NO_MANOEUVRE),
    'velocity noise 1e-2': dataclasses.replace(CONSTANT_VELOCITY_TUNING, velocity_noise=1e-2),
    'constant turn alone': dataclasses.replace(CONSTANT_VELOCITY_TUNING, turn_rate_sigma=0.05,
                                               turn_rate_noise=1e-5),
    'constant turn + noise + detection': DEFAULT_TUNING,
}


def _run(job: tuple[str, str, int]) -> tuple[str, str, bool, float, float | None]:
    """One EKF run: (tuning, class, success, steady RMS, peak after a manoeuvre)."""
    tuning, name, index = job
    base = BaseScenario.from_file(CONFIG)
    trial = make_trials(base, index + 1, VARY_KEYS, 0, ['ekf'], manoeuvres=(name,))[index]
    scn, sup = trial.configs()
    run = simulate(scn, sup, DEFAULT_DURATION,
                   controller=EkfController(sup, TUNINGS[tuning]))
    m = run.metrics
    conv, rms = m['convergence_time_s'], m['steady_rms_range_error_m']
    ok = (conv is not None and conv <= (1.0 - SETTLED_FRACTION) * DEFAULT_DURATION
          and rms <= SUCCESS_RMS_BOUND)
    response = manoeuvre_response(run.t, run.range_error,
                                  formation_motion(scn).onsets(DEFAULT_DURATION))
    return tuning, name, ok, rms, response['peak_after_manoeuvre_m']


def main() -> None:
    """Run every tuning on the trials and print the table (cm, per cent)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--trials', type=int, default=6, help='trials per class (6)')
    parser.add_argument('--classes', default=','.join(MANOEUVRE_CLASSES))
    parser.add_argument('--jobs', type=int, default=2)
    args = parser.parse_args()
    classes = [c for c in args.classes.split(',') if c]
    jobs = [(t, c, i) for t in TUNINGS for c in classes for i in range(args.trials)]
    with ProcessPoolExecutor(args.jobs, initializer=limit_blas_threads) as pool:
        results = list(pool.map(_run, jobs))
    print('| model | ' + ' | '.join(classes) + ' |')
    print('| --- |' + ' --- |' * len(classes))
    for tuning in TUNINGS:
        cells: list[str] = []
        for name in classes:
            rows: list[Any] = [r for r in results if r[0] == tuning and r[1] == name]
            cell = (f'{100 * np.median([r[3] for r in rows]):.2f} cm, '
                    f'{100 * np.mean([r[2] for r in rows]):.0f} %')
            peaks = [r[4] for r in rows if r[4] is not None]
            if peaks:
                cell += f' (peak {100 * np.median(peaks):.0f} cm)'
            cells.append(cell)
        print(f'| {tuning} | ' + ' | '.join(cells) + ' |')
    print(f'{args.trials} trials per class; median steady RMS, success, median peak after a '
          f'manoeuvre; {len(results)} runs')


if __name__ == '__main__':
    main()
