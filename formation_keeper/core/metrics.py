"""
Truth-based run metrics: the keys of ``metrics.json``, and the response to manoeuvres.

:func:`run_metrics` gives the keys of ``metrics.json``; :func:`manoeuvre_response`, the
sweep's figures of how a run answers the formation's manoeuvres (the onsets of
:mod:`formation_keeper.core.path`), from the same time series.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DEFAULT_THRESHOLD = 0.05
#: The range-error norm a run must be back under after a manoeuvre, m.
RECOVERY_RADIUS = 0.10


def convergence_time(t: FloatArray, err: FloatArray, threshold: float) -> float | None:
    """Earliest time after which ``err`` stays <= ``threshold`` to the end (None if never)."""
    above = np.nonzero(err > threshold)[0]
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    if last == err.size - 1:
        return None
    return float(t[last + 1])


def run_metrics(t: FloatArray, err: FloatArray, switches: int, gated: int,
                ghat_in_set: bool, threshold: float = DEFAULT_THRESHOLD) -> dict[str, Any]:
    """
    The metrics of a run from its range-error norm ``err`` sampled at times ``t``.

    ``steady_rms_range_error_m`` is the RMS over the second half of the run.
    """
    conv = convergence_time(t, err, threshold)
    half = err[t >= t[0] + 0.5 * (t[-1] - t[0])]
    return {
        'converged': conv is not None,
        'convergence_time_s': conv,
        'threshold_m': threshold,
        'initial_range_error_m': float(err[0]),
        'peak_range_error_m': float(np.max(err)),
        'final_range_error_m': float(err[-1]),
        'steady_rms_range_error_m': float(np.sqrt(np.mean(half**2))) if half.size else None,
        'switches': int(switches),
        'gated_samples': int(gated),
        'duration_s': float(t[-1] - t[0]),
        'ghat_stayed_in_parameter_set': bool(ghat_in_set),
    }


def manoeuvre_response(t: FloatArray, err: FloatArray, onsets: FloatArray,
                       threshold: float = DEFAULT_THRESHOLD,
                       radius: float = RECOVERY_RADIUS) -> dict[str, Any]:
    """
    How a run answers manoeuvres: the largest error after them and the slowest way back.

    Only the ``onsets`` after the run first reached ``threshold`` count (before that it is
    still converging); each opens a window that lasts to the next onset (or the end of the
    run). Returns

    * ``manoeuvres_counted``: the number of counted onsets;
    * ``peak_after_manoeuvre_m``: the largest ``err`` in their windows;
    * ``recovery_time_s``: the longest, over the counted onsets, of the time from an onset back
      under ``radius``: 0 if ``err`` stays within ``radius`` through its window, else from the
      onset to the first sample at or under ``radius`` after the first one above it in the
      window (which may lie beyond the window); ``inf`` if the run ends before that -- except
      after the last onset, whose return the end of the run may cut short: it is then left
      out (censored).

    Both figures are None when no onset counts (never reached, or no manoeuvre after); the
    recovery also when the only counted onset is censored.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    reached = np.nonzero(err <= threshold)[0]
    counted = np.asarray(onsets, dtype=float)
    if reached.size:
        counted = counted[counted > t[reached[0]]]
    else:
        counted = counted[:0]
    if counted.size == 0:
        return {'manoeuvres_counted': 0, 'peak_after_manoeuvre_m': None,
                'recovery_time_s': None}
    starts = np.searchsorted(t, counted, side='left')
    ends = np.append(starts[1:], t.size)
    peak = 0.0
    recovery: float | None = None
    last = counted.size - 1
    for k, (onset, start, end) in enumerate(zip(counted, starts, ends)):
        window = err[start:end]
        if window.size == 0:
            continue
        peak = max(peak, float(window.max()))
        out = np.nonzero(window > radius)[0]
        if out.size == 0:
            back_after = 0.0
        else:
            first_out = start + int(out[0])
            back = np.nonzero(err[first_out:] <= radius)[0]
            if back.size == 0 and k == last:
                continue                       # censored by the end of the run
            back_after = (math.inf if back.size == 0
                          else float(t[first_out + int(back[0])]) - float(onset))
        recovery = back_after if recovery is None else max(recovery, back_after)
    return {'manoeuvres_counted': int(counted.size), 'peak_after_manoeuvre_m': peak,
            'recovery_time_s': recovery}
