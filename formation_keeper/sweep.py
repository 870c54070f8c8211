"""
Randomised trials around a scenario: every controller on the same draws, a table, plots.

``formation-keeper sweep CONFIG --trials N`` draws ``N`` scenarios around the one in ``CONFIG``
(a parameters file with ``neighbor_sim`` and ``supervisor`` sections) and runs each controller
(``supervisor``, ``oracle``, ``extremum_seeking``, ``ekf``; :mod:`formation_keeper.baselines`)
on every one of them. What is varied (``--vary``, default all):

==========  ===================================================================================
heading     agent 0's heading (unknown to the supervisor), uniform on the full circle
noise       Gaussian range noise, standard deviation uniform in [0, 10] cm
start       start 1-30 m from the target (uniform), at a uniform bearing
formation   a random non-degenerate triangle (sides 2-8 m, smallest angle >= 20 deg,
            ``sigma_min(G) / sigma_max(G) >= 0.2``) with a random target 1-6 m from its centroid
            (every desired distance >= 1 m), at a random orientation; the supervisor's nominal
            shape is the true one
rate        range rate = control rate, uniform in [10, 100] Hz
==========  ===================================================================================

Every trial draws every value, varied or not, in one fixed order from
``numpy.random.default_rng([seed, trial])``, so a trial is the same whatever is varied, however
many jobs run it and on which machine. What is not varied comes from ``CONFIG``; the desired
distances are always the exact ones of the trial's target (``formation_scenario``), so a file's
rounded distances do not add a miss-alignment. The duration is fixed (:data:`DEFAULT_DURATION`):
a 30 m start at 2 m/s takes 15 s, the rest is settling and the steady half.

**Success** of a run: converged (the truth-based range-error norm enters the threshold, 5 cm,
and stays there to the end of the run) early enough to have stayed inside for at least the last
:data:`SETTLED_FRACTION` of the run (30 s of 120 s: a run that slips back in just before the end
has not settled), and the steady RMS (second half of the run) is at most
:data:`SUCCESS_RMS_BOUND` (5 cm; ``--rms-bound``).

Trials run in local processes (``ProcessPoolExecutor``, ``--jobs``, default ``os.cpu_count()``)
or, with ``--scheduler ADDRESS``, on a Dask distributed cluster. Outputs in ``--out``:
``sweep.csv`` (one row per trial and controller: the scenario parameters, every metric of
``simulate``, ``success``, ``first_reach_time_s``, ``wall_time_s``), ``sweep.parquet`` (if
pyarrow is installed), ``summary.md`` and the plots ``success_rate.png``,
``convergence_time.png``, ``steady_rms.png`` and ``success_by_parameter.png``.
"""

from __future__ import annotations

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
import csv
from dataclasses import dataclass, field
from functools import partial
import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import ScenarioConfig, ScenarioFile, SupervisorConfig
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.geometry import least_squares_target, rotation
from formation_keeper.core.metrics import DEFAULT_THRESHOLD
from formation_keeper.core.scenario import formation_scenario

FloatArray = NDArray[np.float64]

#: What ``--vary`` may name, in the order the values are drawn.
VARY_KEYS = ('heading', 'noise', 'start', 'formation', 'rate')
#: Controllers a sweep may run (factories in :data:`formation_keeper.baselines.CONTROLLERS`).
CONTROLLER_NAMES = ('supervisor', 'oracle', 'extremum_seeking', 'ekf')
#: Simulated seconds per run.
DEFAULT_DURATION = 120.0
#: Largest steady RMS range error of a successful run, m.
SUCCESS_RMS_BOUND = 0.05
#: A successful run has been inside the threshold for at least this fraction of it (the end).
SETTLED_FRACTION = 0.25
#: Ranges of the varied parameters.
NOISE_MAX = 0.10            # m
START_MIN, START_MAX = 1.0, 30.0      # m
RATE_MIN, RATE_MAX = 10.0, 100.0      # Hz
SIDE_MIN, SIDE_MAX = 2.0, 8.0         # m, random triangles
MIN_ANGLE = math.radians(20.0)        # smallest interior angle of a random triangle
MIN_CONDITION = 0.2                   # sigma_min / sigma_max of G for a random triangle
TARGET_MIN, TARGET_MAX = 1.0, 6.0     # m, target distance from the centroid
MIN_DESIRED = 1.0                     # m, smallest desired distance of a random target
#: Columns of the scenario parameters in the table, before the metrics.
PARAMETER_COLUMNS = ('trial', 'controller', 'seed', 'heading_rad', 'noise_std_m',
                     'start_distance_m', 'start_bearing_rad', 'rate_hz', 'orientation_rad',
                     'shape', 'target', 'desired_distances', 'g_condition', 'duration_s_set')
#: The metrics keys of ``simulate`` (their order in the table).
METRIC_COLUMNS = ('converged', 'convergence_time_s', 'threshold_m', 'initial_range_error_m',
                  'peak_range_error_m', 'final_range_error_m', 'steady_rms_range_error_m',
                  'switches', 'gated_samples', 'duration_s', 'ghat_stayed_in_parameter_set')
#: Columns the sweep adds.
EXTRA_COLUMNS = ('success', 'first_reach_time_s', 'wall_time_s', 'error')
COLUMNS = PARAMETER_COLUMNS + METRIC_COLUMNS + EXTRA_COLUMNS


# ------------------------------------------------------------------------------ trials
@dataclass(frozen=True)
class BaseScenario:
    """The scenario of ``CONFIG`` taken apart into what a trial may vary."""

    scenario: ScenarioConfig
    supervisor: SupervisorConfig
    shape: tuple[tuple[float, float], ...]
    target: tuple[float, float]
    orientation: float
    offset: tuple[float, float]
    start_distance: float
    start_bearing: float

    @classmethod
    def from_file(cls, path: str | Path) -> 'BaseScenario':
        """Load ``path`` and fit its true formation as a rotated, shifted nominal shape."""
        sf = ScenarioFile.load(path)
        shape = np.array(sf.supervisor.nominal_neighbor_positions, dtype=float)
        world = np.array(sf.scenario.neighbor_positions, dtype=float)
        if shape.shape != world.shape:
            raise FormationKeeperError(f'{path}: the supervisor and neighbor_sim sections '
                                       'name different numbers of neighbours')
        # 2-D Procrustes: world ~ shape R^T + offset.
        cs, cw = shape.mean(axis=0), world.mean(axis=0)
        a, b = shape - cs, world - cw
        angle = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                           float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
        offset = cw - rotation(angle) @ cs
        target = least_squares_target(shape, np.array(sf.supervisor.desired_distances))
        target_world = rotation(angle) @ target + offset
        rel = np.array(sf.scenario.agent0_position) - target_world
        return cls(sf.scenario, sf.supervisor, tuple((float(x), float(y)) for x, y in shape),
                   (float(target[0]), float(target[1])), angle,
                   (float(offset[0]), float(offset[1])), float(np.hypot(*rel)),
                   math.atan2(float(rel[1]), float(rel[0])))


@dataclass(frozen=True)
class Trial:
    """One randomised scenario, with everything needed to build and run it."""

    index: int
    seed: int
    heading: float
    noise_std: float
    start_distance: float
    start_bearing: float
    rate: float
    orientation: float
    shape: tuple[tuple[float, float], ...]
    target: tuple[float, float]
    base: BaseScenario
    controllers: tuple[str, ...]
    duration: float
    threshold: float
    rms_bound: float

    def configs(self) -> tuple[ScenarioConfig, SupervisorConfig]:
        """The (truth, supervisor) pair of this trial."""
        base = self.base
        scn = base.scenario
        sup = base.supervisor
        scenario_overrides = {
            'range_rate': self.rate, 'noise_std': self.noise_std, 'seed': self.seed,
            'noise_bound': scn.noise_bound, 'outlier_rate': scn.outlier_rate,
            'outlier_min': scn.outlier_min, 'outlier_max': scn.outlier_max,
            'dropout_rate': scn.dropout_rate, 'range_bias': list(scn.range_bias)}
        skip = {'neighbor_names', 'desired_distances', 'nominal_neighbor_positions',
                'target_side'}
        supervisor_overrides: dict[str, Any] = {}
        for name in SupervisorConfig.__dataclass_fields__:
            if name in skip:
                continue
            value = getattr(sup, name)
            supervisor_overrides[name] = list(value) if isinstance(value, tuple) else value
        supervisor_overrides['control_rate'] = self.rate
        supervisor_overrides['stale_timeout'] = max(sup.stale_timeout, 2.0 / self.rate)
        return formation_scenario(
            np.array(self.shape), np.array(self.target), orientation=self.orientation,
            offset=base.offset, velocity=scn.formation_velocity,
            start_distance=self.start_distance, start_bearing=self.start_bearing,
            heading=self.heading, scenario_overrides=scenario_overrides,
            supervisor_overrides=supervisor_overrides)

    def parameters(self) -> dict[str, Any]:
        """The scenario columns of this trial's rows."""
        shape = np.array(self.shape)
        g = 2.0 * (shape[-1][None, :] - shape[:-1])
        s = np.linalg.svd(g, compute_uv=False)
        desired = np.linalg.norm(shape - np.array(self.target)[None, :], axis=1)
        return {'trial': self.index, 'seed': self.seed, 'heading_rad': self.heading,
                'noise_std_m': self.noise_std, 'start_distance_m': self.start_distance,
                'start_bearing_rad': self.start_bearing, 'rate_hz': self.rate,
                'orientation_rad': self.orientation,
                'shape': ' '.join(f'{v:.4f}' for v in shape.ravel()),
                'target': ' '.join(f'{v:.4f}' for v in self.target),
                'desired_distances': ' '.join(f'{v:.4f}' for v in desired),
                'g_condition': float(s[-1] / s[0]), 'duration_s_set': self.duration}


def random_triangle(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """
    A non-degenerate triangle and a target for it (formation frame).

    Sides in [SIDE_MIN, SIDE_MAX], every angle >= MIN_ANGLE, ``sigma_min(G) / sigma_max(G)``
    of eq. 13 >= MIN_CONDITION; the target 1-6 m from the centroid at a uniform bearing with
    every desired distance >= MIN_DESIRED. Rejection sampling (a few draws on average).
    """
    while True:
        pts = rng.uniform(0.0, SIDE_MAX, size=(3, 2))
        sides = np.array([np.linalg.norm(pts[i] - pts[(i + 1) % 3]) for i in range(3)])
        if sides.min() < SIDE_MIN or sides.max() > SIDE_MAX:
            continue
        a, b, c = sides
        angles = np.arccos(np.clip([(b * b + c * c - a * a) / (2 * b * c),
                                    (a * a + c * c - b * b) / (2 * a * c),
                                    (a * a + b * b - c * c) / (2 * a * b)], -1.0, 1.0))
        if angles.min() < MIN_ANGLE:
            continue
        g = 2.0 * (pts[-1][None, :] - pts[:-1])
        s = np.linalg.svd(g, compute_uv=False)
        if s[-1] / s[0] < MIN_CONDITION:
            continue
        pts = pts - pts.mean(axis=0)
        break
    while True:
        radius = rng.uniform(TARGET_MIN, TARGET_MAX)
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        target = radius * np.array([math.cos(bearing), math.sin(bearing)])
        if np.linalg.norm(pts - target[None, :], axis=1).min() >= MIN_DESIRED:
            return pts, target


def make_trials(base: BaseScenario, trials: int, vary: Sequence[str], seed: int,
                controllers: Sequence[str], duration: float = DEFAULT_DURATION,
                threshold: float = DEFAULT_THRESHOLD,
                rms_bound: float = SUCCESS_RMS_BOUND) -> list[Trial]:
    """Draw ``trials`` scenarios around ``base`` (see the module docstring for the ranges)."""
    out = []
    varied = set(vary)
    for i in range(trials):
        rng = np.random.default_rng([seed, i])
        heading = rng.uniform(-math.pi, math.pi)
        noise = rng.uniform(0.0, NOISE_MAX)
        start = rng.uniform(START_MIN, START_MAX)
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        formation_rng = np.random.default_rng(rng.integers(2**63))
        orientation = rng.uniform(-math.pi, math.pi)
        rate = rng.uniform(RATE_MIN, RATE_MAX)
        noise_seed = int(rng.integers(1, 2**31 - 1))
        shape: tuple[tuple[float, float], ...] = base.shape
        target = base.target
        if 'formation' in varied:
            pts, tgt = random_triangle(formation_rng)
            shape = tuple((float(x), float(y)) for x, y in pts)
            target = (float(tgt[0]), float(tgt[1]))
        else:
            orientation = base.orientation
        out.append(Trial(
            index=i, seed=noise_seed,
            heading=heading if 'heading' in varied else base.scenario.agent0_heading,
            noise_std=noise if 'noise' in varied else base.scenario.noise_std,
            start_distance=start if 'start' in varied else base.start_distance,
            start_bearing=bearing if 'start' in varied else base.start_bearing,
            rate=rate if 'rate' in varied else base.supervisor.control_rate,
            orientation=orientation, shape=shape, target=target, base=base,
            controllers=tuple(controllers), duration=duration, threshold=threshold,
            rms_bound=rms_bound))
    return out


def run_trial(trial: Trial) -> list[dict[str, Any]]:
    """Run every controller of ``trial`` on its scenario; one row per controller."""
    from formation_keeper.baselines import make_controller
    from formation_keeper.core.simulate import simulate

    params = trial.parameters()
    rows = []
    try:
        scn, sup = trial.configs()
    except FormationKeeperError as exc:
        return [{**params, 'controller': name, 'success': False, 'error': str(exc)}
                for name in trial.controllers]
    for name in trial.controllers:
        row: dict[str, Any] = {**params, 'controller': name}
        started = time.perf_counter()
        try:
            result = simulate(scn, sup, trial.duration, threshold=trial.threshold,
                              controller_factory=partial(make_controller, name, config=sup))
        except Exception as exc:  # a crash of one controller must not lose the sweep
            row.update(success=False, error=f'{type(exc).__name__}: {exc}')
            rows.append(row)
            continue
        m = result.metrics
        row.update({k: m[k] for k in METRIC_COLUMNS})
        below = np.nonzero(result.range_error <= trial.threshold)[0]
        row['first_reach_time_s'] = float(result.t[below[0]]) if below.size else None
        rms = m['steady_rms_range_error_m']
        conv = m['convergence_time_s']
        settled = conv is not None and conv <= (1.0 - SETTLED_FRACTION) * trial.duration
        row['success'] = bool(settled and rms is not None and rms <= trial.rms_bound)
        row['wall_time_s'] = time.perf_counter() - started
        row['error'] = ''
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------- table
@dataclass
class SweepTable:
    """One row per (trial, controller), plus what produced them."""

    rows: list[dict[str, Any]]
    meta: dict[str, Any] = field(default_factory=dict)

    def controllers(self) -> list[str]:
        """Controllers in the table, in the order they were asked for."""
        asked = list(self.meta.get('controllers', ()))
        seen = {r['controller'] for r in self.rows}
        return [c for c in asked if c in seen] + sorted(seen - set(asked))

    def column(self, name: str, controller: str | None = None) -> list[Any]:
        """The values of one column (of one controller's rows), in trial order."""
        return [r.get(name) for r in self.rows
                if controller is None or r['controller'] == controller]

    def numeric(self, name: str, controller: str | None = None) -> FloatArray:
        """A numeric column as floats (None -> NaN)."""
        return np.array([math.nan if v is None or v == '' else float(v)
                         for v in self.column(name, controller)], dtype=float)

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: trials, success and convergence rates, convergence times, RMS."""
        out = []
        for c in self.controllers():
            success = np.array([bool(v) for v in self.column('success', c)])
            conv = self.numeric('convergence_time_s', c)
            censored = np.where(np.isnan(conv), math.inf, conv)
            rms = self.numeric('steady_rms_range_error_m', c)
            finite = conv[~np.isnan(conv)]
            reach = self.numeric('first_reach_time_s', c)
            out.append({
                'controller': c, 'trials': int(success.size),
                'success_rate': float(success.mean()) if success.size else math.nan,
                'converged_rate': float(np.mean(~np.isnan(conv))) if conv.size else math.nan,
                'median_convergence_s': _median(finite),
                'p95_convergence_s': _percentile(finite, 95),
                'median_convergence_all_s': _median(censored),
                'median_first_reach_s': _median(reach[~np.isnan(reach)]),
                'median_steady_rms_m': _median(rms[~np.isnan(rms)]),
                'p95_steady_rms_m': _percentile(rms[~np.isnan(rms)], 95),
                'errors': int(sum(1 for v in self.column('error', c) if v))})
        return out

    def paired_ratio(self, numerator: str, denominator: str) -> float:
        """Median over trials of conv. time ratio (non-converged = inf; NaN if none)."""
        a = self._by_trial(numerator)
        b = self._by_trial(denominator)
        ratios = [a[t] / b[t] for t in a if t in b and math.isfinite(b[t]) and b[t] > 0.0]
        return _median(np.array(ratios)) if ratios else math.nan

    def _by_trial(self, controller: str) -> dict[int, float]:
        return {int(r['trial']): (math.inf if r.get('convergence_time_s') is None
                                  else float(r['convergence_time_s']))
                for r in self.rows if r['controller'] == controller}

    def requirements(self) -> list[tuple[str, str, bool | None]]:
        """The supervisor's targets: (what, measured, met) -- None where not measurable."""
        summary = {s['controller']: s for s in self.summary()}
        out: list[tuple[str, str, bool | None]] = []
        sup = summary.get('supervisor')
        if sup is None:
            return out
        out.append(('supervisor success rate >= 99 %', f'{100 * sup["success_rate"]:.1f} %',
                    sup['success_rate'] >= 0.99))
        orc = summary.get('oracle')
        if orc is not None:
            ratio = sup['median_convergence_all_s'] / orc['median_convergence_all_s']
            out.append(("supervisor median convergence <= 3x the oracle's",
                        f'{sup["median_convergence_all_s"]:.2f} s vs '
                        f'{orc["median_convergence_all_s"]:.2f} s: {ratio:.2f}x '
                        f'(paired median {self.paired_ratio("supervisor", "oracle"):.2f}x)',
                        bool(ratio <= 3.0)))
        es = summary.get('extremum_seeking')
        if es is not None:
            ratio = es['median_convergence_all_s'] / sup['median_convergence_all_s']
            paired = self.paired_ratio('extremum_seeking', 'supervisor')
            out.append(('supervisor >= 10x faster than extremum seeking (medians)',
                        f'{es["median_convergence_all_s"]:.2f} s vs '
                        f'{sup["median_convergence_all_s"]:.2f} s: {ratio:.2f}x '
                        f'(paired median {paired:.2f}x)',
                        bool(ratio >= 10.0)))
        return out

    def breakdown(self, bins: int = 4) -> list[dict[str, Any]]:
        """Success rate per controller in quantile bins of every varied parameter."""
        columns = {'heading': 'heading_rad', 'noise': 'noise_std_m',
                   'start': 'start_distance_m', 'formation': 'g_condition', 'rate': 'rate_hz'}
        out = []
        for key in self.meta.get('vary', ()):
            col = columns[key]
            values = self.numeric(col)
            if values.size == 0 or np.all(values == values[0]):
                continue
            edges = np.quantile(values, np.linspace(0.0, 1.0, bins + 1))
            for lo, hi in zip(edges[:-1], edges[1:]):
                entry: dict[str, Any] = {'parameter': col, 'low': float(lo), 'high': float(hi)}
                for c in self.controllers():
                    v = self.numeric(col, c)
                    s = np.array([bool(x) for x in self.column('success', c)])
                    inside = (v >= lo) & ((v <= hi) if hi == edges[-1] else (v < hi))
                    entry[c] = float(s[inside].mean()) if inside.any() else math.nan
                out.append(entry)
        return out

    def markdown(self) -> str:
        """summary.md: the per-controller table, the targets and the breakdown."""
        meta = self.meta
        lines = [f'# Sweep of {meta.get("config", "?")}', '',
                 f'{meta.get("trials", "?")} trials, seed {meta.get("seed", "?")}, varied: '
                 f'{", ".join(meta.get("vary", ())) or "nothing"}; {meta.get("duration", "?")} s '
                 f'per run; threshold {meta.get("threshold", "?")} m; success = converged, '
                 f'inside the threshold for at least the last {100 * SETTLED_FRACTION:.0f} % '
                 f'of the run, and steady RMS <= {meta.get("rms_bound", "?")} m; '
                 f'{meta.get("wall_time_s", 0.0):.0f} s wall on {meta.get("workers", "?")}.', '',
                 '| controller | trials | success | converged | median conv. (s) | '
                 'p95 conv. (s) | median conv., all (s) | median first reach (s) | '
                 'median steady RMS (m) | p95 steady RMS (m) | errors |',
                 '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |']
        for s in self.summary():
            lines.append(
                f'| {s["controller"]} | {s["trials"]} | {100 * s["success_rate"]:.1f} % | '
                f'{100 * s["converged_rate"]:.1f} % | {_fmt(s["median_convergence_s"])} | '
                f'{_fmt(s["p95_convergence_s"])} | {_fmt(s["median_convergence_all_s"])} | '
                f'{_fmt(s["median_first_reach_s"])} | '
                f'{_fmt(s["median_steady_rms_m"], 4)} | {_fmt(s["p95_steady_rms_m"], 4)} | '
                f'{s["errors"]} |')
        lines += ['', 'Convergence time: when the error enters the threshold for good; median '
                  'and p95 of the converged runs, and "all" counting a run that never converged '
                  'as infinitely slow. First reach: when the error first enters the threshold '
                  '(median over the runs that reach it).', '']
        req = self.requirements()
        if req:
            lines += ['| target | measured | met |', '| --- | --- | --- |']
            for what, measured, met in req:
                lines.append(f'| {what} | {measured} | '
                             f'{"n/a" if met is None else ("yes" if met else "NO")} |')
            lines.append('')
        rows = self.breakdown()
        if rows:
            names = self.controllers()
            lines += ['Success rate by quartile of each varied parameter:', '',
                      '| parameter | range | ' + ' | '.join(names) + ' |',
                      '| --- | --- | ' + ' | '.join('---' for _ in names) + ' |']
            for r in rows:
                lines.append(f'| {r["parameter"]} | [{r["low"]:.3g}, {r["high"]:.3g}] | '
                             + ' | '.join(f'{100 * r[c]:.1f} %' for c in names) + ' |')
            lines.append('')
        return '\n'.join(lines)

    def write_csv(self, path: Path) -> Path:
        """Write the rows to ``path`` (CSV, the columns of :data:`COLUMNS`)."""
        with path.open('w', newline='') as f:
            writer = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction='ignore')
            writer.writeheader()
            for r in self.rows:
                writer.writerow({k: ('' if r.get(k) is None else r.get(k)) for k in COLUMNS})
        return path

    def write_parquet(self, path: Path) -> Path | None:
        """Write the rows to ``path`` if pyarrow is importable (else return None)."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return None
        data = {k: [r.get(k) for r in self.rows] for k in COLUMNS}
        for k in ('convergence_time_s', 'first_reach_time_s', 'steady_rms_range_error_m',
                  'wall_time_s'):
            data[k] = [None if v is None else float(v) for v in data[k]]
        pq.write_table(pa.table(data), path)
        return path

    @classmethod
    def read_csv(cls, path: Path, meta: dict[str, Any] | None = None) -> 'SweepTable':
        """Read a ``sweep.csv`` back (numbers as floats, booleans as bools, '' as None)."""
        rows = []
        with Path(path).open(newline='') as f:
            for raw in csv.DictReader(f):
                row: dict[str, Any] = {}
                for k, v in raw.items():
                    row[k] = _parse(k, v)
                rows.append(row)
        return cls(rows, dict(meta or {}))


def _parse(key: str, value: str) -> Any:
    if key in ('controller', 'shape', 'target', 'desired_distances', 'error'):
        return value
    if value == '':
        return None
    if value in ('True', 'False'):
        return value == 'True'
    number = float(value)
    return int(number) if key in ('trial', 'seed', 'switches', 'gated_samples') else number


def _median(values: FloatArray) -> float:
    return float(np.median(values)) if values.size else math.nan


def _percentile(values: FloatArray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else math.nan


def _fmt(value: float, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if math.isinf(value):
        return 'inf'
    return f'{value:.{digits}f}'


# ------------------------------------------------------------------------------ running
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


def run_sweep(config_path: str | Path, trials: int,
              vary: str | Sequence[str] = VARY_KEYS,
              controllers: str | Sequence[str] = CONTROLLER_NAMES,
              jobs: int | None = None, seed: int = 0, duration: float = DEFAULT_DURATION,
              scheduler_address: str | None = None, progress: bool = True,
              threshold: float = DEFAULT_THRESHOLD,
              rms_bound: float = SUCCESS_RMS_BOUND) -> SweepTable:
    """
    Run ``trials`` randomised scenarios around ``config_path`` with every controller.

    ``vary`` and ``controllers`` are names (or comma-separated strings) from
    :data:`VARY_KEYS` and :data:`CONTROLLER_NAMES`. Trials run in ``jobs`` local processes
    (default ``os.cpu_count()``; 1 = in this process) or on the Dask scheduler at
    ``scheduler_address``. Raises :class:`FormationKeeperError` for user mistakes. The rows
    come back sorted by (trial, controller order).
    """
    vary_keys = parse_list(vary, VARY_KEYS, '--vary')
    names = parse_list(controllers, CONTROLLER_NAMES, '--controllers')
    if not names:
        raise FormationKeeperError('--controllers: name at least one controller')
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
                             rms_bound)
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
            'threshold': threshold, 'rms_bound': rms_bound, 'workers': workers,
            'wall_time_s': time.perf_counter() - started}
    return SweepTable(rows, meta)


# -------------------------------------------------------------------------------- plots
def write_plots(table: SweepTable, out: Path) -> list[Path]:
    """success_rate.png, convergence_time.png, steady_rms.png, success_by_parameter.png."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = table.controllers()
    summary = {s['controller']: s for s in table.summary()}
    files = []

    fig, ax = plt.subplots(figsize=(6, 4))
    rates = [100 * summary[c]['success_rate'] for c in names]
    lows, highs = [], []
    for c in names:
        lo, hi = _wilson(summary[c]['success_rate'], summary[c]['trials'])
        lows.append(max(0.0, 100 * (summary[c]['success_rate'] - lo)))
        highs.append(max(0.0, 100 * (hi - summary[c]['success_rate'])))
    ax.bar(names, rates, yerr=[lows, highs], capsize=6, color='tab:blue')
    for i, r in enumerate(rates):
        ax.text(i, r + 1, f'{r:.1f} %', ha='center', va='bottom')
    ax.set_ylim(0, 110)
    ax.set_ylabel('success rate (%), 95 % Wilson interval')
    ax.set_title(f'{table.meta.get("trials", "?")} trials')
    fig.tight_layout()
    files.append(out / 'success_rate.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    for column, fname, xlabel, bound in (
            ('convergence_time_s', 'convergence_time.png',
             'convergence time to the threshold (s)', None),
            ('steady_rms_range_error_m', 'steady_rms.png',
             'steady RMS range error, second half (m)', table.meta.get('rms_bound'))):
        fig, ax = plt.subplots(figsize=(7, 4))
        for c in names:
            v = table.numeric(column, c)
            total = v.size
            v = np.sort(v[np.isfinite(v) & (v > 0)])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / max(total, 1), where='post',
                        label=f'{c} ({100 * v.size / max(total, 1):.0f} % shown)')
        if bound:
            ax.axvline(bound, color='k', ls='--', lw=1, label='success bound')
        ax.set_xscale('log')
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel('fraction of trials (ECDF)')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / fname)
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)

    rows = table.breakdown()
    params = list(dict.fromkeys(r['parameter'] for r in rows))
    if params:
        fig, axes = plt.subplots(1, len(params), figsize=(3.2 * len(params), 3.4),
                                 squeeze=False, sharey=True)
        for ax, p in zip(axes[0], params):
            sub = [r for r in rows if r['parameter'] == p]
            mids = [0.5 * (r['low'] + r['high']) for r in sub]
            for c in names:
                ax.plot(mids, [100 * r[c] for r in sub], 'o-', label=c)
            ax.set_xlabel(p)
            ax.grid(True, alpha=0.3)
        axes[0][0].set_ylabel('success rate (%) per quartile')
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        files.append(out / 'success_by_parameter.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def _wilson(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def write_sweep(table: SweepTable, out: str | Path) -> list[Path]:
    """Write sweep.csv, sweep.parquet (if pyarrow), summary.md, sweep.json and the plots."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [table.write_csv(out / 'sweep.csv')]
    parquet = table.write_parquet(out / 'sweep.parquet')
    if parquet is not None:
        files.append(parquet)
    (out / 'summary.md').write_text(table.markdown())
    files.append(out / 'summary.md')
    meta = {**table.meta, 'summary': table.summary(),
            'requirements': [list(r) for r in table.requirements()]}
    (out / 'sweep.json').write_text(json.dumps(meta, indent=2, default=str) + '\n')
    files.append(out / 'sweep.json')
    files += write_plots(table, out)
    return files


# ---------------------------------------------------------------------------------- CLI
def cmd_sweep(args: argparse.Namespace) -> int:
    """The ``sweep`` sub-command."""
    table = run_sweep(args.config, args.trials, vary=args.vary,
                      controllers=args.controllers, jobs=args.jobs, seed=args.seed,
                      duration=args.duration, scheduler_address=args.scheduler,
                      progress=not args.no_progress, threshold=args.threshold,
                      rms_bound=args.rms_bound)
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
    from formation_keeper.cli import main as cli_main
    return cli_main(['sweep', *(sys.argv[1:] if argv is None else argv)])


if __name__ == '__main__':
    raise SystemExit(main())


__all__ = ['BaseScenario', 'CONTROLLER_NAMES', 'SweepTable', 'Trial', 'VARY_KEYS',
           'make_trials', 'register', 'run_sweep', 'run_trial', 'write_sweep']
