r"""
Extremum seeking on the range cost: the classic model-free range-only baseline.

Knows: the desired distances ``d_i``, the control period and the speed limit -- and the ranges,
nothing else (no shape, no heading, no velocity). It minimises

.. math::

    J(x_0) = \sum_i (y_i^2 - d_i^2)^2 \,/\, s, \qquad s = 4 \sum_i d_i^2,

(the ``e_i`` of eq. 7; ``s`` makes the mean curvature of ``J`` at the target 1, so one gain
suits every formation) by moving agent 0 along a circular dither of two orthogonal sinusoids in
its own frame, ``p(t) = a [sin wt, cos wt]``, and reading the gradient off the response:

1. high-pass ``J`` with ``K = 2`` comb sections, ``J_hp = (1 - mean_T)^2 J``, where ``mean_T``
   is the moving average over one dither period ``T = 2 pi / w`` (a whole number of control
   periods: the frequency is rounded so). Each section removes one more power of a trend, so the
   ramp and the curvature of ``J`` along the agent's own approach do not leak into the
   demodulator;
2. demodulate: ``g = (2 / a) J_hp(t) [sin wt, cos wt]``, whose mean is ``grad J`` (in agent
   0's frame, so its heading does not matter);
3. low-pass: ``g_bar = mean_T(g)``, a comb filter with nulls at ``w`` and every harmonic;
4. integrate: a PI law ``u = v_hat - k_p g_bar``, ``d v_hat / dt = -k_i g_bar``. The integral
   term ``v_hat`` learns the formation velocity (a pure integrator, ``u = -k g``, trails a target
   moving at ``|v|`` by ``|v| / k``: 2 m on the standard triangle with the gain below).

Two schedules keep the classic structure working over 1-30 m. The dither radius follows the
distance to the target that ``J`` implies, ``r = sqrt(2 mean_T(J))`` (exact to first order near
the target, where ``J`` has mean curvature 1): ``a = 0.1 r`` within ``[2, 8] cm``, smoothed over
two periods. The gains are scaled by ``clip(r / 0.3 m, 0.25, 1)``: full gain on the approach,
a quarter near the target, where the range noise dominates the gradient estimate. The command is
``u`` (clipped to ``max_speed - a_max w`` so the dither always fits) plus the dither velocity
``(a_{k+1} s_{k+1} - a_k s_k) / h``, which puts the held-command position exactly on the dither
at every tick. Until every link has delivered a range it commands zero.

Tuning (:data:`DEFAULT_TUNING`), measured on the standard triangle (``config/default.yaml``: 5 cm
noise, 50 Hz, 8 m start, ``|v| = 0.36`` m/s, 120 s runs, seeds 1-4); docs/benchmarks.md has the
figures. What was tried and why it is not the default:

* first-order high- and low-pass filters (the textbook ES): far from the target ``|grad J|``
  is 1000x the dither's signal; the filters' leakage at ``w`` rotated the gradient estimate and
  drove the agent away (error 8 m -> 57 m in 120 s) -- a failure of time-scale separation, not
  of tuning. A single comb section still diverged (the curvature of ``J`` along a 2 m/s path
  leaks); two sections plus the dither-radius schedule converge;
* a fixed 2 cm dither: the same divergence (the signal is too small far away);
* ``k_i = 0``: a 2 m lag behind the moving target; ``k_i <= 0.02/s^2``: 0.2-1 m steady RMS;
* ``k_p`` 0.1-1.5/s, ``k_i`` 0.01-0.4/s^2, minimum radius 1-3 cm, ratio 0.05-0.2, 1 or 2 Hz:
  the best without the gain schedule (``k_p = 0.8``, ``k_i = 0.15``, 2 Hz) reaches a steady RMS
  of 4.6-7.4 cm and never settles inside 5 cm; the gain schedule brings it to 3.1-4.5 cm,
  inside 5 cm for good only after 112-119 s.

Without noise and without the gain schedule the steady error is the dither's own, about
``1.2 a`` (2.4 cm at ``a = 2`` cm), reached after 45 s from 8 m; the schedule slows that final
approach (noise-free: inside 5 cm for good after 84 s) in exchange for the noisy case above.
The limits are structural: ``w`` at most a fifth of the slowest control rate swept (10 Hz ->
2 Hz), ``a w`` within the speed budget, ``a`` well under the 5 cm threshold, and the gradient
averaged over many periods against the noise. Deterministic (no random numbers).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.types import Command, Status, Verdict

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EsTuning:
    """
    Design constants of the extremum-seeking controller.

    Attributes
    ----------
    amplitude : dither radius ``a``, m.
    frequency : dither frequency ``w / 2 pi``, Hz (rounded so that a period is a whole number
        of control periods, at least :data:`MIN_SAMPLES_PER_PERIOD`).
    gain : proportional gain ``k_p`` on the normalised gradient, 1/s.
    integral_gain : integral gain ``k_i``, 1/s^2 (0 = pure integrator ES).
    highpass_order : number ``K`` of comb sections of the high-pass ``(1 - mean_T)^K``.
    max_amplitude : largest dither radius, m (far from the target).
    amplitude_ratio : the dither radius is this fraction of the distance to the target that
        ``J`` implies, ``sqrt(2 mean_T(J))``, kept in ``[amplitude, max_amplitude]``.
    gain_distance : below this implied distance, m, both gains shrink in proportion (down to
        ``gain_floor`` times their value): more averaging of the noise near the target
        (0 = no schedule).
    gain_floor : smallest fraction of the gains kept by the schedule.

    """

    amplitude: float = 0.02
    frequency: float = 2.0
    gain: float = 0.8
    integral_gain: float = 0.15
    highpass_order: int = 2
    max_amplitude: float = 0.08
    amplitude_ratio: float = 0.1
    gain_distance: float = 0.3
    gain_floor: float = 0.25


#: Fewest control ticks per dither period (the demodulator must see a sinusoid).
MIN_SAMPLES_PER_PERIOD = 5

#: Time constant of the dither-radius schedule, in dither periods.
AMPLITUDE_PERIODS = 2.0

#: The tuning chosen by measurement (see the module docstring).
DEFAULT_TUNING = EsTuning()


class ExtremumSeekingController:
    """
    Sinusoidal-dither extremum seeking on ``J = sum (y_i^2 - d_i^2)^2`` (see the module).

    Knows: the desired distances, the control rate and ``max_speed`` of ``config``; the ranges.
    """

    def __init__(self, config: SupervisorConfig, tuning: EsTuning = DEFAULT_TUNING) -> None:
        self.tuning = tuning
        self.desired = np.array(config.desired_distances, dtype=float)
        self.scale = 4.0 * float(np.sum(self.desired ** 2))
        self.period = 1.0 / config.control_rate
        self.max_speed = config.max_speed
        self.samples = max(MIN_SAMPLES_PER_PERIOD,
                           round(config.control_rate / tuning.frequency))
        self.omega = 2.0 * math.pi / (self.samples * self.period)
        dither_speed = max(tuning.amplitude, tuning.max_amplitude) * self.omega
        if self.max_speed > 0.0 and dither_speed >= self.max_speed:
            raise ValueError(f'dither speed {dither_speed:.3g} m/s leaves nothing of max_speed '
                             f'{self.max_speed} m/s')
        self.seek_limit = self.max_speed - dither_speed if self.max_speed > 0.0 else math.inf
        self.held = np.full(self.desired.shape[0], math.nan)
        # (1 - MA)^K high-pass: K comb sections, each subtracting its input's period average.
        self._highpass = [_MovingAverage(self.samples) for _ in range(tuning.highpass_order)]
        self._lowpass = _MovingAverage(self.samples)
        self._grad = np.zeros(2)     # period-averaged gradient estimate
        self._vhat = np.zeros(2)     # integral term (learns the formation velocity)
        self._tick = 0
        self._scale = 1.0            # gain schedule factor
        self._amp = max(tuning.amplitude, tuning.max_amplitude)
        self._amp_blend = 1.0 - math.exp(-1.0 / (AMPLITUDE_PERIODS * self.samples))

    @property
    def frequency(self) -> float:
        """The dither frequency actually used, Hz."""
        return self.omega / (2.0 * math.pi)

    def cost(self, ranges: FloatArray) -> float:
        """The normalised cost ``J = sum (y_i^2 - d_i^2)^2 / s``."""
        e = np.square(ranges) - np.square(self.desired)
        return float(np.dot(e, e)) / self.scale

    def add_range(self, link: int, t: float, value: float) -> str:
        """Hold the latest valid range of ``link``."""
        if not math.isfinite(value) or value <= 0.0:
            return Verdict.INVALID
        self.held[link] = value
        return Verdict.ACCEPTED

    def _dither(self, tick: int) -> FloatArray:
        angle = 2.0 * math.pi * (tick % self.samples) / self.samples
        return np.array([math.sin(angle), math.cos(angle)])

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """One tick: high-pass ``J``, demodulate, average, integrate, add the dither velocity."""
        if ranges is not None:
            for i, y in enumerate(ranges):
                if not math.isnan(y):
                    self.add_range(i, t, float(y))
        tun = self.tuning
        h = self.period
        if not np.all(np.isfinite(self.held)):
            return Command(t, np.zeros(2), Status.WAITING)
        # The dither phase counts ticks, so the demodulator and the motion share one clock.
        phase = self._dither(self._tick)
        amp = self._amp
        value: float | None = self.cost(self.held)
        level: float | None = None
        for section in self._highpass:
            mean = section.push(value)
            if level is None:
                level = mean
            value = None if mean is None else float(section.last - mean)
            if value is None:
                break
        if value is not None:
            grad = self._lowpass.push((2.0 / amp) * value * phase)
            if grad is not None:
                self._grad = np.asarray(grad)
                self._vhat = _clip(self._vhat - self._scale * tun.integral_gain * h
                                   * self._grad, self.seek_limit)
        if level is not None:
            distance = math.sqrt(2.0 * max(level, 0.0))
            if tun.gain_distance > 0.0:
                self._scale = min(1.0, max(tun.gain_floor, distance / tun.gain_distance))
            wanted = tun.amplitude_ratio * distance
            wanted = min(max(wanted, tun.amplitude), max(tun.amplitude, tun.max_amplitude))
            self._amp += self._amp_blend * (wanted - amp)
        seek = _clip(self._vhat - self._scale * tun.gain * self._grad, self.seek_limit)
        saturated = bool(np.linalg.norm(seek) >= self.seek_limit)
        dither = (self._amp * self._dither(self._tick + 1) - amp * phase) / h
        self._tick += 1
        return Command(t, seek + dither, Status.OK, saturated=saturated)


class _MovingAverage:
    """Mean of the last ``size`` values pushed (``None`` until ``size`` have come)."""

    def __init__(self, size: int) -> None:
        self.values: deque[Any] = deque(maxlen=size)
        self.total: Any = 0.0
        self.last: Any = 0.0

    def push(self, value: Any) -> Any:
        values = self.values
        if len(values) == values.maxlen:
            self.total = self.total - values[0]
        values.append(value)
        self.total = self.total + value
        self.last = value
        if len(values) < (values.maxlen or 0):
            return None
        return self.total / len(values)


def _clip(vector: FloatArray, limit: float) -> FloatArray:
    norm = float(np.linalg.norm(vector))
    if norm > limit:
        return vector * (limit / norm)
    return vector
