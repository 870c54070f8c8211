"""
Where the supervisor's tick goes: ``timeit`` of its pieces (a developer's tool).

Usage: ``python benchmarks/bench_tick_pieces.py [--number N]``. Runs the default scenario for
20 s so that the supervisor is converged and its transitions are cached, then times, one BLAS
thread, each piece of a 50 Hz tick on that state: the exact integration of the row systems and
the monitor (``_integrate``), one ``add_range`` (with its gate), the error vector
(``intake.error``), the gain schedule (``schedule.update``), and the rest of ``update`` (the
pieces stubbed out, the switching logic idle). It
calls private methods on purpose; the figures are per call, in microseconds.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import timeit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_keeper.blas import limit_blas_threads  # noqa: E402
from formation_keeper.core.config import ScenarioFile  # noqa: E402
from formation_keeper.core.simulate import simulate  # noqa: E402
from formation_keeper.core.supervisor import Supervisor  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--number', type=int, default=20000, help='calls per piece')
    args = parser.parse_args()
    limit_blas_threads()
    sf = ScenarioFile.load(CONFIG)
    sup = Supervisor(sf.supervisor)
    simulate(sf.scenario, sf.supervisor, 20.0, controller=sup)
    h = 1.0 / sf.supervisor.control_rate
    t = sup.snapshot().t
    held = [s.held for s in sup.links]

    def per_call(func: object) -> float:
        return timeit.timeit(func, number=args.number) / args.number * 1e6  # type: ignore

    schedule = sup.schedule
    figures = {
        '_integrate (row systems + monitor)': per_call(lambda: sup._integrate(h)),
        'add_range (one sample, gate)': per_call(lambda: sup.add_range(0, t, held[0])),
        'intake.error (error vector)': per_call(sup.intake.error),
        'schedule.update (fine mode)': per_call(lambda: schedule.update(
            t, h, (0.0, 0.0), False, sup._offset_noise)),
    }
    clock = [t]

    def bare_update() -> None:
        clock[0] += h
        for s in sup.links:
            s.last_time = clock[0]
        sup.update(clock[0])

    sup._integrate = lambda step: False  # type: ignore[method-assign]
    e = sup.intake.error()
    sup.intake.error = lambda: e  # type: ignore[method-assign]
    schedule.update = lambda now, step, offset, sat, noise: False  # type: ignore[method-assign]
    sup.logic.idle = lambda dt: True  # type: ignore[method-assign]
    figures['update without the pieces above'] = per_call(bare_update)
    for name, value in figures.items():
        print(f'{name:40s} {value:7.2f} us')


if __name__ == '__main__':
    main()
