"""
Randomised trials around a scenario: every controller on the same draws, a table, plots.

``formation-keeper sweep CONFIG --trials N`` draws ``N`` scenarios around the one in ``CONFIG``
(with ``--manoeuvres``, formations that turn, stop and go; with ``--bases``, agent 0 on a
differential drive that lags and limits its acceleration) and runs each controller
(``supervisor``, ``oracle``, ``extremum_seeking``, ``ekf``; :mod:`formation_keeper.baselines`)
on every one of them. One job per module, each importing only modules above it:

==============  ===============================================================================
``columns``     the columns of the table
``targets``     the acceptance targets, as data: a successful run, the supervisor's targets
``manoeuvres``  the manoeuvre classes: how a trial's formation moves (:func:`draw_manoeuvre`)
``bases``       the bases: what agent 0 drives in a trial (:func:`draw_base`)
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

from formation_keeper.sweep.bases import BASE_CLASSES, BaseModel, draw_base
from formation_keeper.sweep.cli import main, register
from formation_keeper.sweep.columns import METRIC_COLUMNS
from formation_keeper.sweep.execution import parse_list, run_sweep
from formation_keeper.sweep.manoeuvres import draw_manoeuvre, Manoeuvre, MANOEUVRE_CLASSES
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

__all__ = ['BASE_CLASSES', 'BaseModel', 'BaseScenario', 'CONTROLLER_NAMES', 'MANOEUVRE_CLASSES',
           'METRIC_COLUMNS', 'MIN_CONDITION', 'MIN_DESIRED', 'Manoeuvre', 'SweepTable', 'Trial',
           'VARY_KEYS', 'draw_base', 'draw_manoeuvre', 'main', 'make_trials', 'parse_list',
           'random_triangle', 'register', 'run_sweep', 'run_trial', 'write_sweep']
