"""
The ``sweep`` sub-command: its options, and ``formation-keeper sweep`` run alone.

``formation-keeper sweep CONFIG --trials N`` (also ``python -m formation_keeper.sweep CONFIG
--trials N``) runs :func:`~formation_keeper.sweep.execution.run_sweep`, writes the output
directory (:func:`~formation_keeper.sweep.output.write_sweep`) and prints ``summary.md``.
"""

from __future__ import annotations

import argparse
from typing import Any, Callable, Sequence

from formation_keeper.core.metrics import DEFAULT_THRESHOLD
from formation_keeper.entry import run_subcommand
from formation_keeper.sweep.bases import (
    BASE_CLASSES,
    DEFAULT_BASE_ACCELERATION,
    DEFAULT_BASE_LAG,
    DEFAULT_BASES,
)
from formation_keeper.sweep.execution import run_sweep
from formation_keeper.sweep.manoeuvres import DEFAULT_MANOEUVRES, MANOEUVRE_CLASSES, MIXED
from formation_keeper.sweep.output import write_sweep
from formation_keeper.sweep.targets import SUCCESS_RMS_BOUND
from formation_keeper.sweep.trials import CONTROLLER_NAMES, DEFAULT_DURATION, VARY_KEYS


def cmd_sweep(args: argparse.Namespace) -> int:
    """The ``sweep`` sub-command."""
    table = run_sweep(args.config, args.trials, vary=args.vary,
                      controllers=args.controllers, jobs=args.jobs, seed=args.seed,
                      duration=args.duration, scheduler_address=args.scheduler,
                      progress=not args.no_progress, threshold=args.threshold,
                      rms_bound=args.rms_bound, manoeuvres=args.manoeuvres,
                      bases=args.bases, base_lag=args.base_lag,
                      base_acceleration=args.base_acceleration)
    files = write_sweep(table, args.out)
    print(table.markdown())
    print('wrote ' + ', '.join(str(f) for f in files))
    return 0


def register(subparsers: Any, func: Callable[[argparse.Namespace], int] = cmd_sweep) -> None:
    """Add ``sweep CONFIG --trials N ...`` to the ``formation-keeper`` sub-commands."""
    p = subparsers.add_parser('sweep', help='randomised trials of every controller: table, '
                              'summary, plots')
    p.add_argument('config', help='scenario parameters file (neighbor_sim + supervisor)')
    p.add_argument('--trials', type=int, required=True, help='number of random scenarios')
    p.add_argument('--vary', default=','.join(VARY_KEYS),
                   help='what to randomise, comma-separated: ' + ','.join(VARY_KEYS)
                   + ' (default all; "none" for nothing)')
    p.add_argument('--controllers', nargs='+', default=[','.join(CONTROLLER_NAMES)],
                   help='controllers to run (space- or comma-separated): '
                   + ', '.join(CONTROLLER_NAMES) + ' (default all)')
    p.add_argument('--manoeuvres', nargs='+', default=list(DEFAULT_MANOEUVRES),
                   help='how the formations move, each trial drawing one of the classes '
                   '(space- or comma-separated): ' + ', '.join(MANOEUVRE_CLASSES)
                   + f', or {MIXED} for all (default: straight, the motion of CONFIG)')
    p.add_argument('--bases', nargs='+', default=list(DEFAULT_BASES),
                   help="agent 0's base, each trial drawing one (space- or comma-separated): "
                   + ', '.join(BASE_CLASSES) + f', or {MIXED} for both (default: holonomic, '
                   "the paper's point); a unicycle draws its tag (on the axle or 0.1-0.3 m "
                   'ahead), its lag and its acceleration limit, and the supervisor knows them')
    p.add_argument('--base-lag', nargs=2, metavar=('LO', 'HI'),
                   default=[f'{v:g}' for v in DEFAULT_BASE_LAG],
                   help="range of a unicycle's first-order lag, s (default "
                   + ' '.join(f'{v:g}' for v in DEFAULT_BASE_LAG) + ')')
    p.add_argument('--base-acceleration', nargs=2, metavar=('LO', 'HI'),
                   default=[f'{v:g}' for v in DEFAULT_BASE_ACCELERATION],
                   help="range of a unicycle's acceleration limit, m/s^2 (default "
                   + ' '.join(f'{v:g}' for v in DEFAULT_BASE_ACCELERATION) + '; 0 0 for none)')
    p.add_argument('--jobs', type=int, default=None,
                   help='local worker processes (default: the number of CPUs)')
    p.add_argument('--out', default='sweep', help='output directory (./sweep)')
    p.add_argument('--seed', type=int, default=0, help='seed of the draws (0)')
    p.add_argument('--duration', type=float, default=DEFAULT_DURATION,
                   help=f'simulated seconds per run ({DEFAULT_DURATION:g})')
    p.add_argument('--threshold', type=float, default=DEFAULT_THRESHOLD,
                   help=f'convergence threshold on the range-error norm, m '
                   f'({DEFAULT_THRESHOLD:g})')
    p.add_argument('--rms-bound', type=float, default=SUCCESS_RMS_BOUND,
                   help=f'largest steady RMS of a success, m ({SUCCESS_RMS_BOUND:g})')
    p.add_argument('--scheduler', default=None, metavar='ADDRESS',
                   help='run the trials on the Dask scheduler at ADDRESS (tcp://host:port)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=func)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``sweep`` alone (``python -m formation_keeper.sweep``), as the CLI does."""
    return run_subcommand('sweep', register, argv)
