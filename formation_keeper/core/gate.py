"""
Per-link range gating against UWB non-line-of-sight outliers (docs/algorithm.md Sec. 6).

NLOS excess ranges of 0.5-3 m violate the paper's "small errors" assumption and, fed to the
estimator, excite it far more than the Gaussian noise does. Each link keeps an alpha-beta tracker
of its range; a sample whose residual against the prediction exceeds

    gate = gate_floor + gate_sigmas * scale + gate_rate * (time since the last accepted sample)

is rejected and counted (``scale`` is a running mean absolute residual of accepted samples).
A sample that comes with its noise (``sigma``, from ``sensor_msgs/Range.variance``) is not
gated on a scale below it: ``max(scale, sigma)`` stands for ``scale`` (docs/algorithm.md
Sec. 9.10), so a link whose driver reports a noisy spell is not cut off while the running scale
catches up, and a link just (re)started, whose scale is still 0, is not gated at the floor.
After ``reset_count`` consecutive rejections the tracker restarts at their median: a lasting
jump is the truth, not an outlier. Rejected samples are simply not used: the last accepted value
stays held, as for a dropout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

# Tracker gains (alpha-beta filter, roughly critically damped at 50 Hz).
ALPHA = 0.5
BETA = 0.1
# Forgetting of the residual scale.
SCALE_RATE = 0.05
# Largest rate of change of a range (m/s) the tracker believes in.
MAX_TRACKER_RATE = 10.0
# Forgetting of the link's sample period, and its floor (s). The velocity gain uses this
# period, not the gap to the previous sample: samples taken at receipt time arrive in bursts
# (two within microseconds), and dividing a residual by such a gap would fling the tracker.
PERIOD_RATE = 0.1
MIN_PERIOD = 1e-3
# A gap longer than GAP_FACTOR periods counts as GAP_FACTOR periods in the period estimate: an
# outage (the supervisor's stale spell, docs/algorithm.md Sec. 9.8) is not the link's rate, and
# one 5 s gap would otherwise make a 50 Hz link look like a 2 Hz one for the next second (and cap
# the station schedule's gains, Sec. 10.1). A link that slows down for good is still followed:
# each sample grows the estimate by up to 1 + PERIOD_RATE (GAP_FACTOR - 1), 1.9 times.
GAP_FACTOR = 10.0


@dataclass
class RangeGate:
    """Innovation gate of one link."""

    floor: float = 0.3
    sigmas: float = 5.0
    rate: float = 2.0
    reset_count: int = 10
    enabled: bool = True
    value: float = math.nan
    velocity: float = 0.0
    period: float = math.nan
    last_time: float = math.nan
    scale: float = 0.0
    accepted: int = 0
    gated: int = 0
    resets: int = 0
    _rejected: list[float] = field(default_factory=list)

    def width(self, t: float, sigma: float = 0.0) -> float:
        """Gate half-width at time ``t`` for a sample of reported noise ``sigma`` (0: none)."""
        age = max(t - self.last_time, 0.0) if math.isfinite(self.last_time) else 0.0
        return self.floor + self.sigmas * max(self.scale, sigma) + self.rate * age

    def offer(self, t: float, y: float, sigma: float = 0.0) -> float | None:
        """
        Offer a valid sample ``y`` at time ``t``; return the range to hold, or None if gated.

        ``sigma`` is the sample's own noise standard deviation when its sender reports one (m;
        0 = unknown): the floor of the residual scale for this sample. The value to hold is
        ``y`` itself when accepted, or the median of the rejected run when the tracker restarts.
        """
        if not self.enabled or not math.isfinite(self.value):
            self._accept_fresh(t, y)
            return y
        dt = max(t - self.last_time, 0.0)
        predicted = self.value + self.velocity * dt
        residual = y - predicted
        if abs(residual) <= self.width(t, sigma):
            self.value = predicted + ALPHA * residual
            if dt > 0.0:
                if math.isnan(self.period):
                    self.period = dt
                else:
                    step = min(dt, GAP_FACTOR * max(self.period, MIN_PERIOD))
                    self.period += PERIOD_RATE * (step - self.period)
                self.velocity += BETA * residual / max(self.period, MIN_PERIOD)
                self.velocity = max(-MAX_TRACKER_RATE, min(MAX_TRACKER_RATE, self.velocity))
            self.scale += SCALE_RATE * (abs(residual) - self.scale)
            self.last_time = t
            self.accepted += 1
            self._rejected.clear()
            return y
        self.gated += 1
        self._rejected.append(y)
        if len(self._rejected) >= self.reset_count:
            median = sorted(self._rejected)[len(self._rejected) // 2]
            self.resets += 1
            self._accept_fresh(t, median)
            return median
        return None

    def _accept_fresh(self, t: float, y: float) -> None:
        self.value = y
        self.velocity = 0.0
        self.last_time = t
        self.scale = 0.0
        self.accepted += 1
        self._rejected.clear()

    def reset(self) -> None:
        """Forget the track (counters are kept)."""
        self.value = math.nan
        self.velocity = 0.0
        self.period = math.nan
        self.last_time = math.nan
        self.scale = 0.0
        self._rejected.clear()
