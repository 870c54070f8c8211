"""
The sweep table and its statistics: per-controller summary, targets, breakdown, summary.md.

:class:`SweepTable` holds one row per (trial, controller) (the columns of
:mod:`formation_keeper.sweep.columns`) and what produced them. It computes the per-controller
summary (success and convergence rates, convergence times, steady RMS), the acceptance
targets of :mod:`formation_keeper.sweep.targets`, the success rate by quartile of each varied
parameter, the per-class summary of a sweep with manoeuvres (the same figures and the response
to the manoeuvres, per class and controller), the per-base summary of a sweep with bases (the
same figures per base and controller), and the text of ``summary.md`` and ``sweep.json``; it
reads and writes ``sweep.csv`` and writes ``sweep.parquet``.
:func:`wilson_interval` gives the 95 % interval of a success rate.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.sweep.columns import COLUMNS, TEXT_COLUMNS
from formation_keeper.sweep.targets import SETTLED_FRACTION, Target, TARGETS

FloatArray = NDArray[np.float64]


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

    def manoeuvres(self) -> list[str]:
        """Manoeuvre classes in the table, in the order they were asked for."""
        return self._classes('manoeuvre', 'manoeuvres')

    def bases(self) -> list[str]:
        """Bases in the table, in the order they were asked for."""
        return self._classes('base', 'bases')

    def _classes(self, column: str, asked_key: str) -> list[str]:
        """The values of a class column, in the order ``meta[asked_key]`` asked for them."""
        asked = list(self.meta.get(asked_key, ()))
        seen = {r[column] for r in self.rows if r.get(column)}
        return [m for m in asked if m in seen] + sorted(seen - set(asked))

    def column(self, name: str, controller: str | None = None,
               manoeuvre: str | None = None, base: str | None = None) -> list[Any]:
        """
        The values of one column (of one controller's rows, of one class, of one base), in
        trial order.
        """
        return [r.get(name) for r in self.rows
                if (controller is None or r['controller'] == controller)
                and (manoeuvre is None or r.get('manoeuvre') == manoeuvre)
                and (base is None or r.get('base') == base)]

    def numeric(self, name: str, controller: str | None = None,
                manoeuvre: str | None = None, base: str | None = None) -> FloatArray:
        """A numeric column as floats (None -> NaN)."""
        return np.array([math.nan if v is None or v == '' else float(v)
                         for v in self.column(name, controller, manoeuvre, base)], dtype=float)

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: trials, success and convergence rates, convergence times, RMS."""
        return [self._statistics(c) for c in self.controllers()]

    def class_summary(self) -> list[dict[str, Any]]:
        """
        Per manoeuvre class and controller: the figures of :meth:`summary`, and the response.

        The response to the manoeuvres, over the runs that have one (an onset after their first
        reach of the threshold): the median and the largest ``peak_after_manoeuvre_m``, the
        median and the largest ``recovery_time_s`` (inf: not back under 10 cm by the end), over
        the runs that have them.
        """
        out = []
        for m in self.manoeuvres():
            for c in self.controllers():
                entry = {'manoeuvre': m, **self._statistics(c, m)}
                if not entry['trials']:
                    continue
                peak = self.numeric('peak_after_manoeuvre_m', c, m)
                recovery = self.numeric('recovery_time_s', c, m)
                peak, recovery = peak[~np.isnan(peak)], recovery[~np.isnan(recovery)]
                entry.update({
                    'with_manoeuvres': int(peak.size),
                    'median_peak_after_manoeuvre_m': _median(peak),
                    'worst_peak_after_manoeuvre_m': float(peak.max()) if peak.size else math.nan,
                    'median_recovery_s': _median(recovery),
                    'worst_recovery_s': float(recovery.max()) if recovery.size else math.nan})
                out.append(entry)
        return out

    def base_summary(self) -> list[dict[str, Any]]:
        """Per base and controller: the figures of :meth:`summary`."""
        return [{'base': b, **stats} for b in self.bases() for c in self.controllers()
                if (stats := self._statistics(c, base=b))['trials']]

    def _statistics(self, c: str, manoeuvre: str | None = None,
                    base: str | None = None) -> dict[str, Any]:
        """The :meth:`summary` figures of controller ``c`` (on the trials of one class, base)."""
        success = np.array([bool(v) for v in self.column('success', c, manoeuvre, base)])
        conv = self.numeric('convergence_time_s', c, manoeuvre, base)
        censored = np.where(np.isnan(conv), math.inf, conv)
        rms = self.numeric('steady_rms_range_error_m', c, manoeuvre, base)
        finite = conv[~np.isnan(conv)]
        reach = self.numeric('first_reach_time_s', c, manoeuvre, base)
        return {
            'controller': c, 'trials': int(success.size),
            'success_rate': float(success.mean()) if success.size else math.nan,
            'converged_rate': float(np.mean(~np.isnan(conv))) if conv.size else math.nan,
            'median_convergence_s': _median(finite),
            'p95_convergence_s': _percentile(finite, 95),
            'median_convergence_all_s': _median(censored),
            'median_first_reach_s': _median(reach[~np.isnan(reach)]),
            'median_steady_rms_m': _median(rms[~np.isnan(rms)]),
            'p95_steady_rms_m': _percentile(rms[~np.isnan(rms)], 95),
            'errors': int(sum(1 for v in self.column('error', c, manoeuvre, base) if v))}

    def has_manoeuvres(self) -> bool:
        """Whether the table has a class other than ``straight`` (its per-class section)."""
        return bool(set(self.manoeuvres()) - {'straight'})

    def has_bases(self) -> bool:
        """Whether the table has a base other than ``holonomic`` (its per-base section)."""
        return bool(set(self.bases()) - {'holonomic'})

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

    def requirements(self, targets: Sequence[Target] = TARGETS
                     ) -> list[tuple[str, str, bool | None]]:
        """
        The acceptance targets (:data:`~formation_keeper.sweep.targets.TARGETS`).

        One ``(what, measured, met)`` per target whose controllers are all in the table, in the
        order of ``targets``.
        """
        summary = {s['controller']: s for s in self.summary()}
        out: list[tuple[str, str, bool | None]] = []
        for target in targets:
            if target.controller not in summary or (target.versus is not None
                                                    and target.versus not in summary):
                continue
            value = summary[target.controller][target.metric]
            if target.versus is None:
                out.append((target.description, _quantity(value, target.unit),
                            target.met(value)))
                continue
            other = summary[target.versus][target.metric]
            ratio = value / other
            paired = self.paired_ratio(target.controller, target.versus)
            out.append((target.description,
                        f'{_quantity(value, target.unit)} vs {_quantity(other, target.unit)}: '
                        f'{ratio:.2f}x (paired median {paired:.2f}x)', target.met(ratio)))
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
                 *_summary_header()]
        lines += [_summary_row(s) for s in self.summary()]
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
        if self.has_manoeuvres():
            lines += self.class_markdown()
        if self.has_bases():
            lines += self.base_markdown()
        return '\n'.join(lines)

    def class_markdown(self) -> list[str]:
        """The per-class section of summary.md (:meth:`class_summary`), as lines."""
        lines = ['## Per manoeuvre class', '',
                 'Manoeuvres drawn from: ' + ', '.join(self.meta.get('manoeuvres', ()))
                 + '. Peak after manoeuvre: the largest range-error norm after an onset once '
                 'the run has first reached the threshold; recovery: the time from an onset '
                 'back under 10 cm (worst onset of the run; the last onset left out if the '
                 'end of the run cuts its return short); median and worst over the runs with '
                 'such an onset (runs: how many), inf = not back by the end.', '',
                 '| manoeuvre | controller | trials | success | converged | '
                 'median conv., all (s) | median first reach (s) | median steady RMS (m) | '
                 'runs | median peak after manoeuvre (m) | worst peak (m) | '
                 'median recovery (s) | worst recovery (s) |',
                 '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |']
        for s in self.class_summary():
            lines.append(
                f'| {s["manoeuvre"]} | {s["controller"]} | {s["trials"]} | '
                f'{100 * s["success_rate"]:.1f} % | {100 * s["converged_rate"]:.1f} % | '
                f'{_fmt(s["median_convergence_all_s"])} | {_fmt(s["median_first_reach_s"])} | '
                f'{_fmt(s["median_steady_rms_m"], 4)} | {s["with_manoeuvres"]} | '
                f'{_fmt(s["median_peak_after_manoeuvre_m"], 4)} | '
                f'{_fmt(s["worst_peak_after_manoeuvre_m"], 4)} | '
                f'{_fmt(s["median_recovery_s"], 1)} | {_fmt(s["worst_recovery_s"], 1)} |')
        lines.append('')
        return lines

    def base_markdown(self) -> list[str]:
        """The per-base section of summary.md (:meth:`base_summary`), as lines."""
        lag = self.meta.get('base_lag', ('?', '?'))
        acceleration = self.meta.get('base_acceleration', ('?', '?'))
        lines = ['## Per base', '',
                 'Bases drawn from: ' + ', '.join(self.meta.get('bases', ())) + '. A unicycle '
                 'has its tag on the axle or 0.1-0.3 m ahead (column tag_x), a lag of '
                 f'{lag[0]}-{lag[1]} s and an acceleration limit of {acceleration[0]}-'
                 f'{acceleration[1]} m/s^2, known to the supervisor; a holonomic base is the '
                 "paper's point. The baselines drive the same base.", '',
                 *_summary_header('base')]
        lines += [_summary_row(s, 'base') for s in self.base_summary()]
        lines.append('')
        return lines

    def summary_json(self) -> str:
        """sweep.json: what produced the table, the per-controller summary and the targets."""
        meta = {**self.meta, 'summary': self.summary(),
                'requirements': [list(r) for r in self.requirements()]}
        if self.has_manoeuvres():
            meta['class_summary'] = self.class_summary()
        if self.has_bases():
            meta['base_summary'] = self.base_summary()
        return json.dumps(meta, indent=2, default=str) + '\n'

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
                  'wall_time_s', 'speed_mps', 'radius_m', 'turn_deg', 'period_s', 'stop_s',
                  'peak_after_manoeuvre_m', 'recovery_time_s', 'tag_x', 'base_lag_s',
                  'base_acceleration'):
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
    if key in TEXT_COLUMNS:
        return value
    if value == '':
        return None
    if value in ('True', 'False'):
        return value == 'True'
    number = float(value)
    return int(number) if key in ('trial', 'seed', 'switches', 'gated_samples',
                                  'manoeuvres_counted') else number


def _summary_header(*first: str) -> list[str]:
    """The header of a table of :meth:`SweepTable.summary` rows, after the columns ``first``."""
    names = [*first, 'controller', 'trials', 'success', 'converged', 'median conv. (s)',
             'p95 conv. (s)', 'median conv., all (s)', 'median first reach (s)',
             'median steady RMS (m)', 'p95 steady RMS (m)', 'errors']
    return ['| ' + ' | '.join(names) + ' |', '| ' + ' | '.join('---' for _ in names) + ' |']


def _summary_row(s: dict[str, Any], *first: str) -> str:
    """One row of that table: the summary figures ``s``, after its values of ``first``."""
    cells = [*(str(s[k]) for k in first), s['controller'], str(s['trials']),
             f'{100 * s["success_rate"]:.1f} %', f'{100 * s["converged_rate"]:.1f} %',
             _fmt(s['median_convergence_s']), _fmt(s['p95_convergence_s']),
             _fmt(s['median_convergence_all_s']), _fmt(s['median_first_reach_s']),
             _fmt(s['median_steady_rms_m'], 4), _fmt(s['p95_steady_rms_m'], 4), str(s['errors'])]
    return '| ' + ' | '.join(cells) + ' |'


def _median(values: FloatArray) -> float:
    return float(np.median(values)) if values.size else math.nan


def _percentile(values: FloatArray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else math.nan


def _quantity(value: float, unit: str) -> str:
    """A target's figure as measured: a fraction in per cent (``unit`` '%'), else with its unit."""
    return f'{100 * value:.1f} %' if unit == '%' else f'{value:.2f} {unit}'


def _fmt(value: float, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if math.isinf(value):
        return 'inf'
    return f'{value:.{digits}f}'


def wilson_interval(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``p`` over ``n`` trials (95 % for 1.96)."""
    if n == 0:
        return 0.0, 1.0
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
