r"""
The acceleration member (beyond the paper): a second internal model beside E (Sec. 10.2).

The paper's estimator E (eqs. 25-26) models a formation at constant velocity: ``Q = [q_1 q_2]``
with ``q_2 = G (u_0 - v)`` constant when ``u = 0``. This member extends the model by the
velocity's rate, ``q_3 = -G a`` with ``a`` the formation's acceleration (docs/algorithm.md
Sec. 10.2):

.. math::

    \dot q_1 = q_2, \quad \dot q_2 = q_3 + G u, \quad \dot q_3 = 0
    \qquad\Longleftrightarrow\qquad \dot Q = Q A_3 + G u c_3,

with the 3 x 3 shift ``A_3``, ``b_3 = [1, 0, 0]^T`` and ``c_3 = [0, 1, 0]``. Its estimator has
the paper's form, ``Z_1' = Z_1 A + e f`` and ``Z_2' = Z_2 A + u c_3`` with ``A = A_3 - b_3 f``
(a triple pole at ``-1.5 lambda``), and the same error equation ``R' = R A + (e - q_1) f`` for
``R = Z_1 + G Z_2 - Q``: R decays whatever drives the loop, as long as ``Z_2`` is driven by
the rate actually applied. The certainty-equivalence law is eq. 27 with
``k = [-p^2, -2p, -1]``: the last entry cancels the estimated acceleration, the others place
the double pole of ``q_1`` at ``-p``.

:class:`AccelerationMember` holds the states and integrates them exactly over a step with ``e``
and the applied rate held; :class:`AccelerationSelector` decides when it commands. The
supervisor (:mod:`formation_keeper.core.supervisor`) composes them.
"""

from __future__ import annotations

from collections import OrderedDict
import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm, solve_continuous_lyapunov

FloatArray = NDArray[np.float64]

ORDER = 3
A3 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
B3 = np.array([1.0, 0.0, 0.0])
C3 = np.array([0.0, 1.0, 0.0])
# Transitions kept per step length (and design).
CACHE_SIZE = 32
# Time constant (s) of the low-pass filter on the turn rate of the acceleration estimate: the
# direction of a small estimate is noisy, and an arc turns by a radian in tens of seconds.
TURN_TIME = 20.0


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

    States ``Z_1`` (n_e x 3) and ``Z_2`` (2 x 3); ``margin`` is the lambda of its commanding
    design (a triple pole at ``-pole_factor lambda``), ``detect_margin`` that of the design it
    runs while not in charge (0: the same), ``filter_time`` the time constant of the low-passed
    acceleration estimate that the selection reads (:attr:`accel`). :attr:`margin` is the
    design in use, :attr:`command_margin` and :attr:`detect_margin` the two designs.
    """

    def __init__(self, n_e: int, margin: float, filter_time: float,
                 pole_factor: float = 1.5, detect_margin: float = 0.0) -> None:
        self.n_e = n_e
        self.filter_time = filter_time
        self.pole_factor = pole_factor
        # The commanding design and the detecting one (the same with detect_margin 0).
        self.command_margin = margin
        self.detect_margin = detect_margin if detect_margin > 0.0 else margin
        self._designs: dict[float, tuple[FloatArray, FloatArray, FloatArray, float,
                                         OrderedDict[float, tuple[FloatArray, FloatArray,
                                                                  FloatArray]]]] = {}
        self.use(self.detect_margin)
        self.reset()

    def use(self, margin: float) -> None:
        """
        Run the design of lambda ``margin`` from now on (its gains are built once, its
        transitions cached). The states are kept: ``R_3 = Z_1 + G Z_2 - Q_3`` is continuous
        across the change, as E's across a change of gains (docs/algorithm.md Sec. 10).
        """
        design = self._designs.get(margin)
        if design is None:
            f, k = triple_pole_gains(self.pole_factor * margin)
            a = A3 - np.outer(B3, f)
            design = (f, k, a, self._unit_noise(a, f), OrderedDict())
            self._designs[margin] = design
        self.margin = margin
        self.f, self.k, self.a, self._noise_gain, self._cache = design

    def reset(self) -> None:
        """States, the filtered acceleration and its turn rate to zero; the detecting design."""
        self.z1 = np.zeros((self.n_e, ORDER))
        self.z2 = np.zeros((2, ORDER))
        self.accel = np.zeros(2)
        self.turn_rate = 0.0
        self._heading = math.nan
        self.use(self.detect_margin)

    def match_readout(self, e: FloatArray) -> None:
        """``Z_1 b_3 = e``, as E at the start (docs/algorithm.md Sec. 9.7)."""
        self.z1[:, 0] = e

    def shift_readout(self, delta: FloatArray) -> None:
        """Shift ``Z_1 b_3`` by ``delta`` (after an outage or a reshape, Secs. 9.8, 9.10)."""
        self.z1[:, 0] += delta

    def _transition(self, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``exp(A h)`` and the responses of a row to a unit input through ``f`` and ``c_3``."""
        tr = self._cache.get(h)
        if tr is None:
            aug = np.zeros((ORDER + 2, ORDER + 2))
            aug[:ORDER, :ORDER] = self.a
            aug[ORDER, :ORDER] = self.f
            aug[ORDER + 1, :ORDER] = C3
            full = expm(aug * h)
            tr = (full[:ORDER, :ORDER], full[ORDER, :ORDER], full[ORDER + 1, :ORDER])
            self._cache[h] = tr
            if len(self._cache) > CACHE_SIZE:
                self._cache.popitem(last=False)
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
        if self.detect_margin < self.command_margin:
            # The turn rate of the filtered estimate (an arc's acceleration turns at the path's
            # rate), low-passed over TURN_TIME; read only to choose between two designs.
            heading = math.atan2(self.accel[1], self.accel[0])
            if not math.isnan(self._heading) and h > 0.0:
                turn = (heading - self._heading + math.pi) % (2.0 * math.pi) - math.pi
                self.turn_rate += min(1.0, h / TURN_TIME) * (turn / h - self.turn_rate)
            self._heading = heading

    def turn_offset(self, margin: float) -> float:
        """
        The offset (m) that the design of lambda ``margin`` would leave on an arc turning at
        the estimated :attr:`turn_rate` with the filtered acceleration: ``10 omega |a| / p^3``
        (``p`` its pole; ``10 (omega/p)^3 r`` with ``r = |a| / omega^2``, docs/algorithm.md
        Sec. 10.2).
        """
        pole = self.pole_factor * margin
        return 10.0 * abs(self.turn_rate) * math.hypot(*self.accel) / pole ** 3

    def estimate(self, g_pinv: FloatArray) -> FloatArray:
        """``Ĝ^+ (Z_1 + Ĝ Z_2)``: the estimate of ``G^{-1} Q = [x̄_0, u_0 - v, -a]`` (2 x 3)."""
        return g_pinv @ self.z1 + self.z2

    def rate(self, g_pinv: FloatArray) -> FloatArray:
        """The certainty-equivalence rate ``u = Ĝ^+ (Z_1 + Ĝ Z_2) k`` (eq. 27, this model)."""
        return self.estimate(g_pinv) @ self.k

    def acceleration(self, g_pinv: FloatArray) -> FloatArray:
        """The raw estimate of the formation's acceleration in agent 0's frame (m/s^2)."""
        return -self.estimate(g_pinv)[:, 2]

    def _unit_noise(self, a: FloatArray, f: FloatArray) -> float:
        """
        Stationary variance of the filtered acceleration per unit of white noise on a row of
        ``Ĝ^+ e`` (two-sided spectral density 1 m^2 s) for the design ``(A, f)``: the Lyapunov
        equation of the row ``[z_1, filter]``, ``z_1' = z_1 A + eps f``, the filter on
        ``-z_1 c_3^T``.
        """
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
        when the offset estimate ``Ĝ^+ e`` carries white noise of spectral density ``density``
        (m^2 s, summed over its components); NaN if unknown.
        """
        return math.nan if math.isnan(density) else density * self._noise_gain


class AccelerationSelector:
    """
    When the acceleration member commands (docs/algorithm.md Sec. 10.2): monitored signals
    with hysteresis, as S chooses among its candidates.

    * Take charge on station (the gain schedule on a rung below its tracking gains, which
      answer manoeuvres) when the filtered acceleration estimate exceeds ``sigmas`` times its
      predicted noise and ``floor`` and has been *steady* for ``hold_time``: within
      :data:`STEADY` of its mean over :data:`LONG_FACTOR` times the filter's time constant. A
      sustained acceleration (an arc) passes; the decaying tail that a velocity step leaves in
      the estimate (a stop, a heading step: the constant-velocity model's case, for the
      tracking gains) crosses its mean but does not stay near it, and falls below its
      magnitude (:data:`NOT_DECAYING`).
    * The member's design (:meth:`update`): the detecting one until a turning arc needs the
      commanding one.
    * Hand back to the constant-velocity model at once when the schedule leaves its lower rungs
      (a manoeuvre, or the approach), or once the acceleration estimate has stayed below
      :data:`HAND_BACK` times its limit for ``calm_time``.
    """

    # The hand-back limit, relative to the take-over one (hysteresis).
    HAND_BACK = 0.6
    # The long mean's time constant, in units of the member's filter time, and the largest
    # relative difference of the filtered estimate from it that counts as steady.
    LONG_FACTOR = 4.0
    STEADY = 0.5
    # With a detecting design slower than the commanding one, steady also means not decaying:
    # the filtered estimate keeps at least this fraction of its long mean's magnitude. A
    # decaying tail falls below its (lagging) long mean; an arc's estimate does not. The slow
    # design's tails last long enough to pass the band above for the hold time (10 of 60
    # constant-velocity trials took charge after the approach). A single design (detect_margin
    # 0) keeps the rule without it, as before.
    NOT_DECAYING = 0.9

    def __init__(self, sigmas: float, floor: float, hold_time: float,
                 calm_time: float, turn_offset: float = 0.0) -> None:
        self.sigmas = sigmas
        self.floor = floor
        self.hold_time = hold_time
        self.calm_time = calm_time
        self.turn_offset = turn_offset
        self.takeovers = 0
        self.reset()

    def reset(self) -> None:
        """Not in charge, no timer, the long mean empty."""
        self.active = False
        self._calm_since = math.nan
        self._steady_since = math.nan
        self._long = np.zeros(2)

    def update(self, t: float, h: float, member: AccelerationMember, accel_variance: float,
               on_station: bool) -> bool:
        """
        Decide after a step ``h`` ending at ``t`` from the member's filtered acceleration and
        its predicted variance (of the design it runs); return whether the member commands the
        next step.

        The member's design (when it has two): the detecting one while not in charge, and in
        charge too while :meth:`AccelerationMember.turn_offset` of that design stays within
        ``turn_offset``; above it the commanding design, until the member hands back.
        """
        active = self._decide(t, h, member, accel_variance, on_station)
        if not active:
            if member.margin != member.detect_margin:
                member.use(member.detect_margin)
        elif member.margin != member.command_margin and \
                member.turn_offset(member.margin) > self.turn_offset:
            member.use(member.command_margin)
        return active

    def _decide(self, t: float, h: float, member: AccelerationMember, accel_variance: float,
                on_station: bool) -> bool:
        """Whether the member commands the next step (the rules of the class docstring)."""
        accel = member.accel
        self._long += min(1.0, h / (self.LONG_FACTOR * member.filter_time)) * (accel - self._long)
        var = 0.0 if math.isnan(accel_variance) else accel_variance
        limit2 = max(self.floor ** 2, self.sigmas ** 2 * var)
        size2 = float(accel @ accel)
        if not on_station:
            self.active = False
            self._calm_since = math.nan
            self._steady_since = math.nan
            return False
        if not self.active:
            diff = accel - self._long
            steady = size2 > limit2 and float(diff @ diff) <= self.STEADY ** 2 * size2
            if steady and member.detect_margin < member.command_margin:
                # The detecting design's tails last longer: steady also means not decaying.
                steady = size2 >= self.NOT_DECAYING ** 2 * float(self._long @ self._long)
            if not steady:
                self._steady_since = math.nan
            elif math.isnan(self._steady_since):
                self._steady_since = t
            if steady and t - self._steady_since >= self.hold_time:
                self.active = True
                self.takeovers += 1
                self._calm_since = math.nan
            return self.active
        if size2 > self.HAND_BACK ** 2 * limit2:
            self._calm_since = math.nan
        elif math.isnan(self._calm_since):
            self._calm_since = t
        elif t - self._calm_since >= self.calm_time:
            self.active = False
            self._calm_since = math.nan
        return self.active

