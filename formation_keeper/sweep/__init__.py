"""
Randomised trials around a scenario: every controller on the same draws, a table, plots.

``formation-keeper sweep CONFIG --trials N`` draws ``N`` scenarios around the one in ``CONFIG``
and runs each controller (``supervisor``, ``oracle``, ``extremum_seeking``, ``ekf``;
:mod:`formation_keeper.baselines`) on every one of them. One job per module, each importing
only modules above it:

==============  ===============================================================================
``columns``     the columns of the table
``targets``     the acceptance targets, as data: a successful run, the supervisor's targets
``trials``      the scenario draws (:class:`BaseScenario`, :class:`Trial`, :func:`make_trials`)
                and the runs of one trial (:func:`run_trial`)
``table``       :class:`SweepTable`: statistics, targets, ``summary.md`` and ``sweep.json``
                text, CSV and Parquet
``execution``   local processes or a Dask cluster, the progress bar (:func:`run_sweep`)
``plots``       the plots (matplotlib imported when they are drawn)
``output``      the output directory (:func:`write_sweep`)
``cli``         the ``sweep`` sub-command (:func:`register`, :func:`main`)
==============  ===============================================================================

This module only re-exports their public names.
"""

from formation_keeper.sweep.cli import main, register
from formation_keeper.sweep.columns import METRIC_COLUMNS
from formation_keeper.sweep.execution import parse_list, run_sweep
from formation_keeper.sweep.output import write_sweep
from formation_keeper.sweep.table import SweepTable
from formation_keeper.sweep.trials import (
    BaseScenario,
    CONTROLLER_NAMES,
    make_trials,
    MIN_CONDITION,
    MIN_DESIRED,
    random_triangle,
    run_trial,
    Trial,
    VARY_KEYS,
)

__all__ = ['BaseScenario', 'CONTROLLER_NAMES', 'METRIC_COLUMNS', 'MIN_CONDITION', 'MIN_DESIRED',
           'SweepTable', 'Trial', 'VARY_KEYS', 'main', 'make_trials', 'parse_list',
           'random_triangle', 'register', 'run_sweep', 'run_trial', 'write_sweep']
