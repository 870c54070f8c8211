"""Truth-based run metrics (the keys of ``metrics.json``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DEFAULT_THRESHOLD = 0.05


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
