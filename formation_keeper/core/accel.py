r"""
The acceleration member (beyond the paper): a second-order internal model beside E.

The paper's estimator E (eqs. 25-26) models a formation at constant velocity: ``Q = [q_1 q_2]``
with ``q_2 = G (u_0 - v)`` constant when ``u = 0``. This member extends the model by the
velocity's rate, ``q_3 = -G a`` with ``a`` the formation's acceleration (docs/algorithm.md
Sec. 10.2):

.. math::

    \dot q_1 = q_2, \quad \dot q_2 = q_3 + G u, \quad \dot q_3 = 0
    \qquad\Longleftrightarrow\qquad \dot Q = Q A_3 + G u c_3,

with the 3 x 3 shift ``A_3``, ``b_3 = [1, 0, 0]^T`` and ``c_3 = [0, 1, 0]``. Its estimator has the
paper's form, ``Z_1' = Z_1 A + e f`` and ``Z_2' = Z_2 A + u c_3`` with ``A = A_3 - b_3 f`` (a triple
pole at ``-POLE_FACTOR lambda``), and the same error equation ``R' = R A + (e - q_1) f`` for
``R = Z_1 + G Z_2 - Q``: R decays whatever drives the loop, as long as ``Z_2`` is driven by the
rate actually applied. The certainty-equivalence law is eq. 27 with ``k = [-p^2, -2p, -1]``: the
last entry cancels the estimated acceleration, the others place the double pole of
``q_1`` at ``-p``.

:class:`AccelerationMember` holds the states and integrates them exactly over a step with ``e``
and the applied rate held; it has no view on when it is in charge (the supervisor's selection,
:class:`AccelerationSelector`, decides).
"""

from __future__ import annotations

from collections import OrderedDict
import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm, solve_continuous_lyapunov

from formation_keeper.core.config import SupervisorConfig

FloatArray = NDArray[np.float64]

ORDER = 3
A3 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
B3 = np.array([1.0, 0.0, 0.0])
C3 = np.array([0.0, 1.0, 0.0])
# Transitions kept per step length.
CACHE_SIZE = 32


def triple_pole_gains(pole: float) -> tuple[FloatArray, FloatArray]:
    """
    ``(f, k)`` of the acceleration member (docs/algorithm.md Sec. 10.2).

    ``A = A_3 - b_3 f`` has characteristic polynomial ``s^3 + f_1 s^2 + f_2 s + f_3 =
    (s + pole)^3``; ``k = [-pole^2, -2 pole, -1]`` gives ``q_1'' = -2 pole q_1' - pole^2 q_1``
    once the estimated acceleration is cancelled.
    """
    f = np.array([3.0 * pole, 3.0 * pole ** 2, pole ** 3])
    k = np.array([-pole ** 2, -2.0 * pole, -1.0])
    return f, k


class AccelerationMember:
    """
    The estimator and controller of the constant-acceleration model, for ``n_e`` error rows.

    States ``Z_1`` (n_e x 3) and ``Z_2`` (2 x 3), shared by every rung: ``margins`` are the
    lambdas of its designs from fast to slow (poles at ``-pole_factor lambda``), ``rung`` the
    one in use (a change of rung changes ``f`` and ``k``, not the states: R stays continuous,
    as for the gain schedule, docs/algorithm.md Sec. 10). ``filter_time`` is the time constant
    of the low-passed acceleration estimate that the selection reads.
    """

    def __init__(self, n_e: int, margins: list[float], filter_time: float,
                 pole_factor: float = 1.5) -> None:
        self.n_e = n_e
        self.margins = list(margins)
        self.filter_time = filter_time
        self._designs = []
        for margin in self.margins:
            f, k = triple_pole_gains(pole_factor * margin)
            self._designs.append((f, k, A3 - np.outer(B3, f)))
        self._caches: list[OrderedDict[float, tuple[FloatArray, FloatArray, FloatArray]]] = \
            [OrderedDict() for _ in self.margins]
        self._noise_gains = [self._unit_noise(i) for i in range(len(self.margins))]
        self.reset()

    @property
    def slowest(self) -> int:
        """The index of the slowest design."""
        return len(self.margins) - 1

    def reset(self) -> None:
        """States and the filtered acceleration to zero, the slowest design."""
        self.z1 = np.zeros((self.n_e, ORDER))
        self.z2 = np.zeros((2, ORDER))
        self.accel = np.zeros(2)
        self.rung = self.slowest

    def match_readout(self, e: FloatArray) -> None:
        """``Z_1 b_3 = e``, as E at the start (docs/algorithm.md Sec. 9.7)."""
        self.z1[:, 0] = e

    def shift_readout(self, delta: FloatArray) -> None:
        """Shift ``Z_1 b_3`` by ``delta`` (after an outage or a reshape, Secs. 9.8, 9.10)."""
        self.z1[:, 0] += delta

    def _transition(self, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``exp(A h)`` and the responses of a row to a unit input through ``f`` and ``c_3``."""
        cache = self._caches[self.rung]
        tr = cache.get(h)
        if tr is None:
            f, _, a = self._designs[self.rung]
            aug = np.zeros((ORDER + 2, ORDER + 2))
            aug[:ORDER, :ORDER] = a
            aug[ORDER, :ORDER] = f
            aug[ORDER + 1, :ORDER] = C3
            full = expm(aug * h)
            tr = (full[:ORDER, :ORDER], full[ORDER, :ORDER], full[ORDER + 1, :ORDER])
            cache[h] = tr
            if len(cache) > CACHE_SIZE:
                cache.popitem(last=False)
        return tr

    def step(self, h: float, e: FloatArray, ubar: FloatArray, g_pinv: FloatArray) -> None:
        """
        Advance by ``h`` with ``e`` and the applied rate ``ubar`` held (exact), and the
        acceleration estimate's low-pass filter (read through ``g_pinv``, i.e. ``Ĝ^+``).
        """
        phi, gf, gc = self._transition(h)
        self.z1 = self.z1 @ phi + np.outer(e, gf)
        self.z2 = self.z2 @ phi + np.outer(ubar, gc)
        a = min(1.0, h / self.filter_time)
        self.accel += a * (self.acceleration(g_pinv) - self.accel)

    def estimate(self, g_pinv: FloatArray) -> FloatArray:
        """``Ĝ^+ (Z_1 + Ĝ Z_2)``: the estimate of ``G^{-1} Q = [x̄_0, u_0 - v, -a]`` (2 x 3)."""
        return g_pinv @ self.z1 + self.z2

    def rate(self, g_pinv: FloatArray) -> FloatArray:
        """The certainty-equivalence rate ``u = Ĝ^+ (Z_1 + Ĝ Z_2) k`` (eq. 27, this model)."""
        return self.estimate(g_pinv) @ self._designs[self.rung][1]

    def acceleration(self, g_pinv: FloatArray) -> FloatArray:
        """The raw estimate of the formation's acceleration in agent 0's frame (m/s^2)."""
        return -self.estimate(g_pinv)[:, 2]

    def _unit_noise(self, rung: int) -> float:
        """
        Stationary variance of the filtered acceleration per unit of white noise on a row of
        ``Ĝ^+ e`` (two-sided spectral density 1 m^2 s) with design ``rung``: the Lyapunov
        equation of the row ``[z_1, filter]``, ``z_1' = z_1 A + eps f``, the filter on
        ``-z_1 c_3^T``.
        """
        f, _, a = self._designs[rung]
        n = ORDER + 1
        gen = np.zeros((n, n))       # column convention: x' = gen x + g eps
        gen[:ORDER, :ORDER] = a.T
        gen[ORDER, 2] = -1.0 / self.filter_time
        gen[ORDER, ORDER] = -1.0 / self.filter_time
        g = np.zeros(n)
        g[:ORDER] = f
        cov = solve_continuous_lyapunov(gen, -np.outer(g, g))
        return float(cov[ORDER, ORDER])

    def accel_variance(self, density: float) -> float:
        """
        Predicted variance (m^2/s^4, both components) of the filtered acceleration estimate
        with the design in use when the offset estimate ``Ĝ^+ e`` carries white noise of
        spectral density ``density`` (m^2 s, summed over its components); NaN if unknown.
        """
        return math.nan if math.isnan(density) else density * self._noise_gains[self.rung]


class AccelerationSelector:
    """
    When the acceleration member commands, and with which of its designs (docs/algorithm.md
    Sec. 10.2): monitored signals with hysteresis, as S chooses among its candidates.

    * Take charge (on the fastest design) on station when the filtered acceleration estimate
      exceeds ``sigmas`` times its predicted noise and ``floor``; on station means the gain
      schedule off the paper's approach gains, or the slow offset inside ``enter_radius`` for
      ``hold_time`` without saturation.
    * In charge: back to the fastest design when the fast offset estimate leaves its noise
      (a manoeuvre: ``manoeuvre_sigmas``, ``manoeuvre_radius``, as the station schedule's
      detector); one design faster while the slow offset exceeds ``drift_radius``; one design
      slower once the slow offset has stayed inside half of it for ``rung_time`` times
      lambda_fastest / lambda of the design.
    * Hand back to the constant-velocity model from the slowest design once the acceleration
      estimate has stayed below :data:`HAND_BACK` times its limit for ``calm_time``; at once if
      the offset exceeds ``exit_radius``. :meth:`update` says which happened (the supervisor
      then restarts the gain schedule's ladder: the member's velocity noise is no start for
      the slow fine gains).
    """

    # The hand-back limit, relative to the take-over one (hysteresis).
    HAND_BACK = 0.6

    def __init__(self, sigmas: float, floor: float, calm_time: float, rung_time: float,
                 drift_radius: float, manoeuvre_sigmas: float, manoeuvre_radius: float,
                 exit_radius: float, filter_time: float, fast_time: float,
                 enter_radius: float, hold_time: float) -> None:
        self.sigmas = sigmas
        self.floor = floor
        self.calm_time = calm_time
        self.rung_time = rung_time
        self.drift_radius = drift_radius
        self.manoeuvre_sigmas = manoeuvre_sigmas
        self.manoeuvre_radius = manoeuvre_radius
        self.exit_radius = exit_radius
        self.filter_time = filter_time
        self.fast_time = fast_time
        self.enter_radius = enter_radius
        self.hold_time = hold_time
        self.takeovers = 0
        self.reset()

    def reset(self) -> None:
        """Not in charge, no timers, filters empty."""
        self.active = False
        self._calm_since = math.nan
        self._rung_since = math.nan
        self._near_since = math.nan
        self._slow = np.full(2, math.nan)
        self._fast = np.zeros(2)

    def _held(self, attr: str, t: float, inside: bool, duration: float) -> bool:
        since = getattr(self, attr)
        if not inside:
            setattr(self, attr, math.nan)
            return False
        if math.isnan(since):
            setattr(self, attr, t)
            since = t
        return t - since >= duration

    def update(self, t: float, h: float, offset: FloatArray, member: AccelerationMember,
               accel_variance: float, fast_variance: float, on_station: bool,
               saturated: bool) -> bool:
        """
        Decide after a step ``h`` ending at ``t`` from the offset estimate ``Ĝ^+ e`` and the
        member's filtered acceleration; set the member's design; return whether it commands.
        """
        if math.isnan(self._slow[0]):
            self._slow = offset.copy()
            self._fast = offset.copy()
        else:
            self._slow += min(1.0, h / self.filter_time) * (offset - self._slow)
            self._fast += min(1.0, h / self.fast_time) * (offset - self._fast)
        var = 0.0 if math.isnan(accel_variance) else accel_variance
        limit2 = max(self.floor ** 2, self.sigmas ** 2 * var)
        size2 = float(member.accel @ member.accel)
        distance = float(np.hypot(*self._slow))
        if not self.active:
            # On station: the schedule's word, or the slow offset inside enter_radius for
            # hold_time without saturation (the member's own way in, as the tracking gains').
            near = self._held('_near_since', t, distance <= self.enter_radius and not saturated,
                              self.hold_time)
            if (on_station or near) and size2 > limit2:
                self.active = True
                self.takeovers += 1
                member.rung = 0
                self._calm_since = math.nan
                self._rung_since = math.nan
            return self.active
        if distance > self.exit_radius:
            self.active = False
            member.rung = member.slowest
            return False
        fvar = 0.0 if math.isnan(fast_variance) else fast_variance
        fast2 = float(self._fast @ self._fast)
        if member.rung > 0 and fast2 > max(self.manoeuvre_radius ** 2,
                                           self.manoeuvre_sigmas ** 2 * fvar):
            member.rung = 0
            self._rung_since = math.nan
            self._calm_since = math.nan
            return True
        if member.rung > 0 and distance > self.drift_radius:
            member.rung -= 1
            self._rung_since = math.nan
            return True
        if member.rung < member.slowest:
            wait = self.rung_time * member.margins[0] / member.margins[member.rung]
            if self._held('_rung_since', t, distance <= 0.5 * self.drift_radius, wait):
                member.rung += 1
                self._rung_since = math.nan
            return True
        if self._held('_calm_since', t, size2 <= self.HAND_BACK ** 2 * limit2, self.calm_time):
            self.active = False
            self._calm_since = math.nan
        return self.active


def accel_margins(config: SupervisorConfig) -> list[float]:
    """The acceleration member's lambdas from fast to slow: geometric, ``accel_ladder_steps``
    between ``accel_fast_margin`` and ``accel_estimator_margin``."""
    fast, slow = max(config.accel_fast_margin, config.accel_estimator_margin), \
        config.accel_estimator_margin
    steps = config.accel_ladder_steps if fast > slow else -1
    return [fast * (slow / fast) ** (i / (steps + 1)) for i in range(steps + 2)]
