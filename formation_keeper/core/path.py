r"""
The formation's path: how the formation as a whole moves (the truth model, beyond eq. 1).

The paper's formation translates at one constant velocity, :math:`\dot x_i = v` (eq. 1). The
simulator generalises this to a path of the formation: an offset :math:`p(t)` (with
:math:`p(0) = 0`) and a heading :math:`\psi(t)`, with their rates, the path velocity
:math:`\dot p` and the turn rate :math:`\omega = \dot\psi` (docs/algorithm.md Sec. 1).
:class:`~formation_keeper.core.scenario.Truth` places the neighbours on it.

Two motions share one interface (:class:`FormationMotion`), vectorised over times:

* :class:`PiecewiseVelocity`: the paper's constant ``formation_velocity`` (no path segments), or
  piecewise-constant velocities ``(start time, vx, vy)`` (tests' manoeuvres); the heading stays
  that of ``formation_velocity``. Its offset is ``v t`` in exactly the floats of earlier
  versions, so constant-velocity results do not change.
* :class:`FormationPath`: the ``path_segments`` ``[(T_k, s_k, w_k), ...]``. The heading starts at
  :math:`\psi_0`, the direction of ``formation_velocity`` (0 if it is zero). During segment
  :math:`k` (start time :math:`t_k`, start heading :math:`\psi_k`, start offset :math:`p_k`,
  :math:`\tau = t - t_k`) the formation moves at speed :math:`s_k` along its heading while the
  heading turns at :math:`w_k`:

  .. math::

      \psi = \psi_k + w_k \tau, \qquad
      p = p_k + \frac{s_k}{w_k}\begin{bmatrix}\sin\psi - \sin\psi_k \\
                                           \cos\psi_k - \cos\psi\end{bmatrix}
      \quad (w_k \ne 0), \qquad p = p_k + s_k \tau \begin{bmatrix}\cos\psi_k \\
      \sin\psi_k\end{bmatrix} \quad (w_k = 0),

  both computed as one expression without the division,
  :math:`p = p_k + s_k\tau\, e^{i(\psi_k + w_k\tau/2)} \operatorname{sinc}(w_k\tau/2)` in
  complex notation. After the last segment its motion continues.

  With ``path_repeat`` the segments start again after the last one, the heading keeping what it
  accumulated. One period (:math:`T = \sum_k T_k`) turns the heading by
  :math:`\Delta = \sum_k w_k T_k` and, from heading :math:`\psi_0`, moves the offset by
  :math:`D`; the same period started at heading :math:`\psi_0 + j\Delta` moves it by
  :math:`e^{ij\Delta} D`. Hence, with :math:`m = \lfloor t/T \rfloor` and
  :math:`q, \phi` the path of one period at :math:`t' = t - mT`,

  .. math::

      p(t) = D \sum_{j<m} e^{ij\Delta} + e^{im\Delta} q(t'), \qquad
      \psi(t) = \phi(t') + m\Delta, \qquad
      \sum_{j<m} e^{ij\Delta} = e^{i(m-1)\Delta/2}\,\frac{\sin(m\Delta/2)}{\sin(\Delta/2)},

  so :math:`p(t + T) = D + R(\Delta)\,p(t)` and :math:`\psi(t + T) = \psi(t) + \Delta`: each
  period is the same rigid motion of the plane. The heading is periodic up to :math:`\Delta`;
  the offset is exactly periodic iff :math:`\Delta \equiv 0 \pmod{2\pi}` and :math:`D = 0`
  (e.g. go and back), periodic up to the translation :math:`D` when :math:`\Delta \equiv 0`
  only (heading steps that cancel), and otherwise circles the fixed point
  :math:`D / (1 - e^{i\Delta})` of the rigid motion, staying bounded.

The *onsets* of the manoeuvres (``onsets``, for the sweep's response metrics,
:func:`formation_keeper.core.metrics.manoeuvre_response`) are the instants the formation leaves
a constant velocity -- a straight line or a stop (a segment at turn rate 0, or a velocity in
force) -- for another motion: each heading step starts one (its end, leaving a turn, does not),
each stop and each go of a stop-and-go path one, an arc none after t = 0.

numpy only; no state: every method is a pure function of the times.
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import path_segments, ScenarioConfig
from formation_keeper.core.errors import ConfigError

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def initial_heading(velocity: Sequence[float]) -> float:
    """The path's heading at t = 0: the direction of ``velocity`` (0 if it is zero)."""
    vx, vy = float(velocity[0]), float(velocity[1])
    return 0.0 if vx == 0.0 and vy == 0.0 else math.atan2(vy, vx)


class FormationMotion(Protocol):
    """The formation's rigid motion: offset ``p(t)``, heading ``psi(t)`` and their rates."""

    #: ``psi(0)``.
    heading0: float
    #: Whether the heading can change (else ``psi(t) = heading0`` and ``omega = 0``).
    turns: bool

    def offsets(self, times: FloatArray) -> FloatArray:
        """``p(t)`` ((N, 2), world frame; ``p(0) = 0``)."""

    def headings(self, times: FloatArray) -> FloatArray:
        """``psi(t)`` ((N,), rad, not wrapped)."""

    def velocities(self, times: FloatArray) -> FloatArray:
        """``dp/dt`` ((N, 2), m/s)."""

    def turn_rates(self, times: FloatArray) -> FloatArray:
        """``omega = dpsi/dt`` ((N,), rad/s)."""

    def onsets(self, until: float) -> FloatArray:
        """The manoeuvres' onsets in ``(0, until]`` (see the module docstring), ascending."""


class PiecewiseVelocity:
    """
    A translation at piecewise-constant velocity: ``p(t) = integral_0^t v`` (eq. 1).

    ``velocity`` holds from t = 0; each change ``(start time, vx, vy)`` replaces it from its
    start. The heading is that of ``velocity`` throughout (the formation does not turn).
    """

    turns = False

    def __init__(self, velocity: Sequence[float],
                 changes: Sequence[tuple[float, float, float]] = ()) -> None:
        self.heading0 = initial_heading(velocity)
        rows = [(0.0, float(velocity[0]), float(velocity[1]))] + sorted(
            (float(t), float(vx), float(vy)) for t, vx, vy in changes)
        self._starts = np.array([r[0] for r in rows])
        self._velocities = np.array([[r[1], r[2]] for r in rows])
        offsets = [np.zeros(2)]
        for (t0, vx, vy), (t1, _, _) in zip(rows, rows[1:]):
            offsets.append(offsets[-1] + np.array([vx, vy]) * (t1 - t0))
        self._offsets = np.array(offsets)

    def _index(self, times: FloatArray) -> NDArray[np.intp]:
        return np.maximum(np.searchsorted(self._starts, times, side='right') - 1, 0)

    def offsets(self, times: FloatArray) -> FloatArray:
        """``p(t)``: the last offset plus the current velocity times the time since."""
        times = np.asarray(times, dtype=float)
        idx = self._index(times)
        result: FloatArray = (self._offsets[idx]
                              + self._velocities[idx] * (times - self._starts[idx])[:, None])
        return result

    def headings(self, times: FloatArray) -> FloatArray:
        """The constant heading."""
        return np.full(np.shape(times), self.heading0)

    def velocities(self, times: FloatArray) -> FloatArray:
        """The velocity in force at each time."""
        result: FloatArray = self._velocities[self._index(np.asarray(times, dtype=float))]
        return result

    def turn_rates(self, times: FloatArray) -> FloatArray:
        """Zero."""
        return np.zeros(np.shape(times))

    def onsets(self, until: float) -> FloatArray:
        """The changes in ``(0, until]`` that change the velocity."""
        changed = np.any(self._velocities[1:] != self._velocities[:-1], axis=1)
        starts = self._starts[1:][changed]
        result: FloatArray = starts[(starts > 0.0) & (starts <= until)]
        return result


class FormationPath:
    """
    The path of ``path_segments`` in closed form (the module docstring has the equations).

    ``segments`` are ``(duration s, speed m/s, turn rate rad/s)`` (validated as the
    parameters are: :func:`formation_keeper.core.config.path_segments`), at least one;
    ``heading`` is ``psi(0)``; ``repeat`` starts them again after the last one.
    """

    def __init__(self, segments: Sequence[tuple[float, float, float]], heading: float = 0.0,
                 repeat: bool = False) -> None:
        segs = path_segments([v for seg in segments for v in seg], repeat)
        if not segs:
            raise ConfigError('path_segments', 'a path needs at least one segment')
        self.segments = segs
        self.heading0 = float(heading)
        self.repeat = repeat
        durations = np.array([s[0] for s in segs])
        self._speeds = np.array([s[1] for s in segs])
        self._rates = np.array([s[2] for s in segs])
        self.turns = bool(np.any(self._rates != 0.0))
        ends = np.cumsum(durations)
        self._starts = np.concatenate([[0.0], ends[:-1]])
        # Heading and offset (complex) at the start of each segment, and at the end of the last.
        turn = np.cumsum(self._rates * durations)
        self._psi = self.heading0 + np.concatenate([[0.0], turn[:-1]])
        legs = self._legs(self._psi, self._speeds, self._rates, durations)
        self._p = np.concatenate([[0.0], np.cumsum(legs)[:-1]]).astype(complex)
        #: One period: its length T, its net turn Delta and its displacement D (complex).
        self.period = float(ends[-1])
        self.net_turn = float(turn[-1])
        self.displacement = complex(self._p[-1] + legs[-1])
        # Delta modulo 2 pi (the sum of rotations depends only on exp(i Delta)), in [-pi, pi].
        self._turn_mod = math.remainder(self.net_turn, 2.0 * math.pi)

    @staticmethod
    def _legs(psi: FloatArray, speed: FloatArray, rate: FloatArray, tau: FloatArray
              ) -> ComplexArray:
        """Offset gained in ``tau`` from heading ``psi`` at ``speed`` turning at ``rate``."""
        half = 0.5 * rate * tau
        result: ComplexArray = (speed * tau * np.sinc(half / math.pi)
                                * np.exp(1j * (psi + half)))
        return result

    def _locate(self, times: FloatArray) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """Segment index, time into it, and the period count ``m`` at each time."""
        t = np.asarray(times, dtype=float)
        if self.repeat:
            m = np.floor(t / self.period)
            local = t - m * self.period
        else:
            m = np.zeros_like(t)
            local = t
        k = np.clip(np.searchsorted(self._starts, local, side='right') - 1, 0,
                    len(self.segments) - 1)
        return k, local - self._starts[k], m

    def _periods(self, m: FloatArray) -> tuple[ComplexArray, ComplexArray]:
        """``sum_{j<m} exp(i j Delta)`` and ``exp(i m Delta)``."""
        d = self._turn_mod
        if d == 0.0:
            total = m.astype(complex)
        else:
            total = np.exp(0.5j * (m - 1.0) * d) * (np.sin(0.5 * m * d) / math.sin(0.5 * d))
        return total, np.exp(1j * m * d)

    def offsets(self, times: FloatArray) -> FloatArray:
        """``p(t)`` ((N, 2))."""
        k, tau, m = self._locate(times)
        z = self._p[k] + self._legs(self._psi[k], self._speeds[k], self._rates[k], tau)
        if self.repeat:
            total, turn = self._periods(m)
            z = self.displacement * total + turn * z
        return np.column_stack([z.real, z.imag])

    def _headings(self, times: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        k, tau, m = self._locate(times)
        return k, self._psi[k] + self._rates[k] * tau + m * self.net_turn

    def headings(self, times: FloatArray) -> FloatArray:
        """``psi(t)`` ((N,), accumulated, not wrapped)."""
        return self._headings(times)[1]

    def velocities(self, times: FloatArray) -> FloatArray:
        """``s_k [cos psi, sin psi]`` ((N, 2))."""
        k, psi = self._headings(times)
        speed = self._speeds[k]
        return np.column_stack([speed * np.cos(psi), speed * np.sin(psi)])

    def turn_rates(self, times: FloatArray) -> FloatArray:
        """``w_k`` of the segment in force ((N,))."""
        k, _, _ = self._locate(times)
        result: FloatArray = self._rates[k]
        return result

    def onsets(self, until: float) -> FloatArray:
        """
        Starts in ``(0, until]`` of the segments that leave a straight line or a stop.

        A segment that lasts 0 s never moves the formation (unless it is the last one of a path
        that does not repeat: its motion goes on); with ``path_repeat`` the first segment of a
        period follows the last one of the previous period.
        """
        last = len(self.segments) - 1
        legs = [(float(self._starts[k]), (speed, rate))
                for k, (duration, speed, rate) in enumerate(self.segments)
                if duration > 0.0 or (k == last and not self.repeat)]
        previous = legs[-1][1] if self.repeat else None
        out: list[float] = []
        shift = 0.0
        while True:
            for start, motion in legs:
                t = shift + start
                if t > until:
                    return np.array(out)
                if previous is not None and previous[1] == 0.0 and motion != previous \
                        and t > 0.0:
                    out.append(t)
                previous = motion
            if not self.repeat:
                return np.array(out)
            shift += self.period


def formation_motion(cfg: ScenarioConfig,
                     velocity_changes: Sequence[tuple[float, float, float]] = ()
                     ) -> FormationMotion:
    """
    The motion a scenario describes: its path, or ``formation_velocity`` with ``changes``.

    ``velocity_changes`` (``(start time, vx, vy)``, piecewise-constant velocities) cannot be
    combined with ``path_segments``: :class:`ConfigError` naming ``path_segments``.
    """
    if not cfg.path_segments:
        return PiecewiseVelocity(cfg.formation_velocity, velocity_changes)
    if velocity_changes:
        raise ConfigError('path_segments', 'a path cannot be combined with velocity changes '
                          '(piecewise-constant velocities): give one or the other')
    return FormationPath(cfg.path_segments, initial_heading(cfg.formation_velocity),
                         cfg.path_repeat)
