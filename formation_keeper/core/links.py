"""
Sample intake: the range links, their gates, their books, and the error vector they hold.

Ranges arrive per link at their own times, some lost, some duplicated, some outliers
(docs/algorithm.md Sec. 6). Each valid sample goes through its link's innovation gate
(:mod:`formation_keeper.core.gate`) and, if accepted, becomes the *held* range of that link:
the zero-order hold between samples. :meth:`RangeLinks.error` turns the held ranges into the
error ``e`` of eq. 7, differenced as in eq. 13 (n >= 3) or not (n = 2, eq. 17).

Two things of a sample beyond its value (docs/algorithm.md Sec. 9.10): the link's calibration,
``range = (raw - offset) * scale`` (``range_offsets``, ``range_scales``), applied first, so the
bounds, the gate and the hold all see corrected ranges; and the noise variance its sender
reports (``sensor_msgs/Range.variance``, m^2 of the raw range; 0 = unknown), whose standard
deviation, corrected by the scale, floors the gate's residual scale for that sample and the
link's noise in :meth:`RangeLinks.error_covariance`. A negative or non-finite variance is bad
data: counted (``bad_variance``) and taken as unknown.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.gate import RangeGate
from formation_keeper.core.types import Verdict

FloatArray = NDArray[np.float64]

# After this many consecutive samples stamped older than a link's last one, the sender's clock
# is taken to have restarted (a driver restart, a clock step) and its new stamps are adopted.
STAMP_RESTART_COUNT = 10


@dataclass
class LinkStats:
    """Book-keeping for one range link."""

    received: int = 0
    invalid: int = 0
    accepted: int = 0
    gated: int = 0
    out_of_order: int = 0
    last_time: float = -math.inf
    last_stamp: float = 0.0
    stamp_run: int = 0
    held: float = math.nan
    bad_variance: int = 0
    sigma: float = 0.0        # reported noise (m) of the held sample, 0 = unknown


class RangeLinks:
    """
    The ``n`` range links of agent 0: validity, order, gate, hold, and the error they give.

    ``min_range`` and ``max_range`` bound a valid (corrected) sample; ``desired`` are the
    distances ``d_i`` of eq. 5; ``gates`` one :class:`~formation_keeper.core.gate.RangeGate` per
    link; ``offsets`` and ``scales`` the calibration per link (empty: none).
    """

    def __init__(self, desired: Sequence[float], min_range: float, max_range: float,
                 gates: Sequence[RangeGate], offsets: Sequence[float] = (),
                 scales: Sequence[float] = ()) -> None:
        self.n = len(desired)
        self.min_range = min_range
        self.max_range = max_range
        self.gates = list(gates)
        self._desired_sq = [d * d for d in desired]
        self.stats = [LinkStats() for _ in range(self.n)]
        # None: the raw ranges as they are (bit for bit what they were before calibration).
        self._calibration = (list(offsets) or [0.0] * self.n, list(scales) or [1.0] * self.n) \
            if offsets or scales else None

    def set_desired(self, desired: Sequence[float]) -> None:
        """New desired distances ``d_i`` (a reshaping while running, Sec. 9.10)."""
        self._desired_sq = [d * d for d in desired]

    def reset(self, clear_counters: bool = False) -> None:
        """Forget the held ranges, times and tracks; the counters survive unless asked."""
        if clear_counters:
            self.stats = [LinkStats() for _ in range(self.n)]
        else:
            for s in self.stats:
                s.last_time = -math.inf
                s.last_stamp = 0.0
                s.held = math.nan
                s.sigma = 0.0
        for g in self.gates:
            g.reset()

    def offer(self, link: int, t: float, value: float, stamp: float = 0.0,
              variance: float = 0.0) -> Verdict:
        """
        Offer one range sample of ``link`` taken at time ``t``; return its verdict.

        ``stamp`` is the sender's own time of the sample (a message header), 0 if unknown: a
        sample whose stamp is not newer than the link's last is a duplicate or a late resend.
        ``variance`` is its noise variance as the sender reports it (m^2, 0 = unknown; negative
        or not finite: counted as bad and taken as unknown).
        """
        stats = self.stats[link]
        stats.received += 1
        if variance != 0.0 and not 0.0 < variance < math.inf:
            stats.bad_variance += 1
            variance = 0.0
        if self._calibration is not None:
            offsets, scales = self._calibration
            value = (value - offsets[link]) * scales[link]
            variance *= scales[link] * scales[link]
        if stamp > 0.0:
            if stamp <= stats.last_stamp and stats.stamp_run < STAMP_RESTART_COUNT:
                stats.stamp_run += 1
                stats.out_of_order += 1
                return Verdict.OUT_OF_ORDER
            # Newer, or the sender's clock restarted (a run of older stamps): adopt it.
            stats.last_stamp = stamp
            stats.stamp_run = 0
        if not (math.isfinite(value) and math.isfinite(t)) or not (
                self.min_range <= value <= self.max_range):
            stats.invalid += 1
            return Verdict.INVALID
        if t < stats.last_time:
            stats.out_of_order += 1
            return Verdict.OUT_OF_ORDER
        sigma = math.sqrt(variance)
        held = self.gates[link].offer(t, value, sigma)
        if held is None:
            stats.gated += 1
            return Verdict.GATED
        stats.accepted += 1
        stats.last_time = t
        stats.held = held
        stats.sigma = sigma
        return Verdict.ACCEPTED

    def complete(self) -> bool:
        """Whether every link holds a valid range (the supervisor can start)."""
        return all(math.isfinite(s.held) for s in self.stats)

    def stale(self, t: float, timeout: float) -> bool:
        """Whether some link's last accepted sample is older than ``timeout`` at ``t``."""
        return any(t - s.last_time > timeout for s in self.stats)

    def ages(self, t: float) -> tuple[float, ...]:
        """Age of each link's last accepted sample at ``t`` (``inf`` before the first)."""
        return tuple(float(t - s.last_time) if math.isfinite(s.last_time) else math.inf
                     for s in self.stats)

    def error_covariance(self) -> FloatArray | None:
        """
        Covariance of the noise on ``e`` (eq. 7, differenced as eq. 13), per sample (m^4).

        ``e_i = y_i^2 - d_i^2`` has noise ``2 y_i eps_i``; each link's noise standard deviation
        ``sigma_i`` is its gate's running mean absolute residual (about sigma for Gaussian
        noise: ``test_gate_scale_estimates_the_range_noise``), or the noise its sender reports
        for the held sample if that is larger (Sec. 9.10). Differencing against the last link
        adds its variance to every entry. None until every link has a noise figure and a sample
        period (always with the gates off: the station schedule then learns the noise alone).
        """
        var = []
        for s, g in zip(self.stats, self.gates):
            sigma = max(g.scale, s.sigma)
            if not (g.period > 0.0 and sigma > 0.0):
                return None     # no residual yet, or the tracker just restarted
            var.append(4.0 * (sigma * s.held) ** 2)
        if len(var) == 2:
            return np.diag(var)
        return np.diag(var[:-1]) + var[-1]

    def _periods(self) -> list[float] | None:
        """The links' sample periods (s), or None until every gate has one."""
        periods = [g.period for g in self.gates]
        return periods if all(p > 0.0 for p in periods) else None

    def sample_period(self) -> float:
        """The mean of the links' sample periods (s; NaN until every gate has one)."""
        periods = self._periods()
        return math.nan if periods is None else sum(periods) / len(periods)

    def slowest_period(self) -> float:
        """The longest of the links' sample periods (s; NaN until every gate has one)."""
        periods = self._periods()
        return math.nan if periods is None else max(periods)

    def error(self) -> FloatArray:
        """
        ``e`` of eq. 7 from the held ranges: ``y_i^2 - d_i^2``, differenced for n >= 3.

        The same as :func:`formation_keeper.core.geometry.error_vector` (a test checks it),
        in plain floats: it runs at every tick.
        """
        sq = [s.held * s.held - d2 for s, d2 in zip(self.stats, self._desired_sq)]
        if len(sq) == 2:
            return np.array(sq)
        last = sq[-1]
        return np.array([v - last for v in sq[:-1]])
