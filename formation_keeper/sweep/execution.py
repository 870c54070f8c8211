"""
Running a sweep: its trials in local processes or on a Dask cluster, with a progress bar.

:func:`run_sweep` checks the options, draws the trials (:mod:`formation_keeper.sweep.trials`)
and runs them in local processes (``ProcessPoolExecutor``, ``jobs``, default
``os.cpu_count()``; one job runs them in this process) or, with ``scheduler_address``, on a
Dask distributed cluster. It returns their rows, sorted by trial and controller, as a
:class:`~formation_keeper.sweep.table.SweepTable`.
"""

from __future__ import annotations

from concurrent.futures import as_completed, ProcessPoolExecutor
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, Iterable, Iterator, Sequence

from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.metrics import DEFAULT_THRESHOLD
from formation_keeper.sweep.bases import (
    BASE_CLASSES,
    DEFAULT_BASE_ACCELERATION,
    DEFAULT_BASE_LAG,
    DEFAULT_BASES,
    MAX_BASE_ACCELERATION,
    MAX_BASE_LAG,
)
from formation_keeper.sweep.manoeuvres import (
    DEFAULT_MANOEUVRES,
    expand_classes,
    MANOEUVRE_CLASSES,
    MIXED,
)
from formation_keeper.sweep.table import SweepTable
from formation_keeper.sweep.targets import SUCCESS_RMS_BOUND
from formation_keeper.sweep.trials import (
    BaseScenario,
    CONTROLLER_NAMES,
    DEFAULT_DURATION,
    make_trials,
    run_trial,
    Trial,
    VARY_KEYS,
)


def _progress(total: int, enabled: bool) -> Any:
    """A tqdm bar if tqdm is installed, else a plain stderr bar (``update(n)``, ``close()``)."""
    if enabled:
        try:
            from tqdm import tqdm
            return tqdm(total=total, unit='trial', file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            pass
    return _PlainBar(total, enabled)


class _PlainBar:
    """A minimal progress bar on stderr."""

    WIDTH = 40

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, 0, enabled
        self.started = time.monotonic()

    def update(self, count: int = 1) -> None:
        self.done += count
        if not self.enabled:
            return
        filled = int(self.WIDTH * self.done / max(self.total, 1))
        elapsed = time.monotonic() - self.started
        eta = elapsed / self.done * (self.total - self.done) if self.done else 0.0
        sys.stderr.write(f'\r[{"#" * filled}{"." * (self.WIDTH - filled)}] '
                         f'{self.done}/{self.total} trials, {elapsed:.0f} s, ETA {eta:.0f} s')
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write('\n')
            sys.stderr.flush()


def _run_local(trials: list[Trial], jobs: int) -> Iterator[list[dict[str, Any]]]:
    if jobs == 1:
        for trial in trials:
            yield run_trial(trial)
        return
    from formation_keeper.blas import limit_blas_threads
    with ProcessPoolExecutor(max_workers=jobs, initializer=limit_blas_threads) as pool:
        futures = [pool.submit(run_trial, t) for t in trials]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _run_dask(trials: list[Trial], address: str) -> Iterator[list[dict[str, Any]]]:
    try:
        from dask.distributed import as_completed as dask_completed
        from dask.distributed import Client
    except ImportError:
        raise FormationKeeperError('--scheduler needs dask.distributed: '
                                   'pip install "dask[distributed]"') from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise FormationKeeperError(f'cannot reach the Dask scheduler at {address!r}: '
                                   f'{exc}') from None
    try:
        futures = client.map(run_trial, trials, pure=False)
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        client.close()


def parse_list(value: str | Iterable[str], valid: Sequence[str], what: str) -> tuple[str, ...]:
    """Split comma-separated names and check each against ``valid``."""
    items: list[str] = []
    for part in ([value] if isinstance(value, str) else list(value)):
        items += [p.strip() for p in part.split(',') if p.strip()]
    if items == ['none'] and what == '--vary':
        return ()
    for item in items:
        if item not in valid:
            raise FormationKeeperError(f'{what}: unknown key {item!r}; valid: '
                                       + ', '.join(valid))
    return tuple(dict.fromkeys(items))


def parse_range(values: str | Sequence[float | str], option: str, unit: str, maximum: float,
                positive: bool = False) -> tuple[float, float]:
    """
    Check ``LO HI`` of a range option (two values, or one string of them): numbers,
    ``0 <= LO <= HI <= maximum``.

    ``positive``: ``LO`` must be above 0 as well, unless the range is ``0 0`` (0 = none: a limit
    drawn near 0 would be a near-stop, not the absence of a limit).
    """
    if isinstance(values, str):
        values = values.replace(',', ' ').split()
    text = ' '.join(str(v) for v in values)
    try:
        lo, hi = (float(v) for v in values)
    except (TypeError, ValueError):
        raise FormationKeeperError(f'{option} takes two numbers LO HI ({unit}), got '
                                   f'{text!r}') from None
    if not (0.0 <= lo <= hi <= maximum):
        raise FormationKeeperError(f'{option} needs 0 <= LO <= HI <= {maximum:g} ({unit}), got '
                                   f'{text!r}')
    if positive and lo == 0.0 < hi:
        raise FormationKeeperError(f'{option}: LO must be above 0 ({unit}; "0 0" for none), '
                                   f'got {text!r}')
    return lo, hi


def run_sweep(config_path: str | Path, trials: int,
              vary: str | Sequence[str] = VARY_KEYS,
              controllers: str | Sequence[str] = CONTROLLER_NAMES,
              jobs: int | None = None, seed: int = 0, duration: float = DEFAULT_DURATION,
              scheduler_address: str | None = None, progress: bool = True,
              threshold: float = DEFAULT_THRESHOLD,
              rms_bound: float = SUCCESS_RMS_BOUND,
              manoeuvres: str | Sequence[str] = DEFAULT_MANOEUVRES,
              bases: str | Sequence[str] = DEFAULT_BASES,
              base_lag: Sequence[float | str] = DEFAULT_BASE_LAG,
              base_acceleration: Sequence[float | str] = DEFAULT_BASE_ACCELERATION
              ) -> SweepTable:
    """
    Run ``trials`` randomised scenarios around ``config_path`` with every controller.

    ``vary``, ``controllers``, ``manoeuvres`` and ``bases`` are names (or comma-separated
    strings) from :data:`VARY_KEYS`, :data:`CONTROLLER_NAMES`,
    :data:`~formation_keeper.sweep.manoeuvres.MANOEUVRE_CLASSES` and
    :data:`~formation_keeper.sweep.bases.BASE_CLASSES` (or ``mixed``: all of them);
    ``base_lag`` and ``base_acceleration`` the ranges (``LO HI``) of a unicycle's lag (s) and
    acceleration limit (m/s^2).
    Trials run in ``jobs`` local processes (default ``os.cpu_count()``; 1 = in this process) or
    on the Dask scheduler at ``scheduler_address``. Raises :class:`FormationKeeperError` for
    user mistakes. The rows come back sorted by (trial, controller order).
    """
    vary_keys = parse_list(vary, VARY_KEYS, '--vary')
    names = parse_list(controllers, CONTROLLER_NAMES, '--controllers')
    if not names:
        raise FormationKeeperError('--controllers: name at least one controller')
    classes = expand_classes(parse_list(manoeuvres, MANOEUVRE_CLASSES + (MIXED,),
                                        '--manoeuvres'))
    if not classes:
        raise FormationKeeperError('--manoeuvres: name at least one class')
    base_classes = expand_classes(parse_list(bases, BASE_CLASSES + (MIXED,), '--bases'),
                                  BASE_CLASSES)
    if not base_classes:
        raise FormationKeeperError('--bases: name at least one base')
    lag = parse_range(base_lag, '--base-lag', 's', MAX_BASE_LAG)
    acceleration = parse_range(base_acceleration, '--base-acceleration', 'm/s^2',
                               MAX_BASE_ACCELERATION, positive=True)
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise FormationKeeperError(f'--trials must be a whole number >= 1, got {trials!r}')
    if jobs is None:
        jobs = os.cpu_count() or 1
    if jobs < 1:
        raise FormationKeeperError(f'--jobs must be >= 1, got {jobs}')
    if not (duration > 0.0 and math.isfinite(duration)):
        raise FormationKeeperError(f'--duration must be a positive number of seconds, got '
                                   f'{duration}')
    if not threshold > 0.0 or not rms_bound > 0.0:
        raise FormationKeeperError('--threshold and --rms-bound must be positive (m)')
    base = BaseScenario.from_file(config_path)
    if 'formation' in vary_keys and base.scenario.n != 3:
        raise FormationKeeperError(f'--vary formation draws triangles, but {config_path} has '
                                   f'{base.scenario.n} neighbours')
    trial_list = make_trials(base, trials, vary_keys, seed, names, duration, threshold,
                             rms_bound, classes, base_classes, lag, acceleration)
    started = time.perf_counter()
    rows: list[dict[str, Any]] = []
    bar = _progress(len(trial_list), progress)
    try:
        if scheduler_address:
            source = _run_dask(trial_list, scheduler_address)
            workers = f'the Dask cluster at {scheduler_address}'
        else:
            source = _run_local(trial_list, jobs)
            workers = f'{jobs} local process(es)'
        for batch in source:
            rows += batch
            bar.update(1)
    finally:
        bar.close()
    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: (int(r['trial']), order.get(r['controller'], len(order))))
    meta = {'config': str(config_path), 'trials': trials, 'vary': list(vary_keys),
            'controllers': list(names), 'seed': seed, 'duration': duration,
            'threshold': threshold, 'rms_bound': rms_bound, 'manoeuvres': list(classes),
            'bases': list(base_classes), 'base_lag': list(lag),
            'base_acceleration': list(acceleration),
            'workers': workers,
            'wall_time_s': time.perf_counter() - started}
    return SweepTable(rows, meta)
