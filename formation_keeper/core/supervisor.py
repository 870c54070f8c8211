"""
The supervisor: estimator E, controller C, integrator, monitor M and switching logic S composed.

Sampled data (ALGORITHM.md Sec. 6): ranges arrive per link at their own times, some lost, some
outliers. Each valid sample goes through its link's gate and, if accepted, becomes the held range
of that link. At each control tick ``update(t)`` integrates the 17 ODEs (n = 3) from the previous
tick with the error ``e`` held (zero-order hold) and ``Ĝ`` fixed. That closed loop is linear, and
``Ĝ`` enters it only as a left factor: the rows of ``W = Ĝ^+ Z_1`` obey the same equation as the
rows of ``Z_1`` (eq. 25), and then ``Z_2' = Z_2 (A + k c) + W k c`` and ``u_0' = (W + Z_2) k``
(eqs. 26-27, 11). So one 6-state row system ``[w, eps, z_2, u_0]``, the same for every ``Ĝ``, is
integrated exactly with a matrix exponential cached per step length; switching costs nothing.
The monitor, quadratic in the state, is integrated with Simpson's rule on that exact trajectory
(error O(h^5) per step). The logic S then advances, and
the command is the integrator state ``u_0`` (eq. 11), saturated to ``max_speed``. When the
saturation binds, the step is redone with the rate actually applied driving the estimator, so the
estimator is never fed a command the robot did not get.

Beyond the paper, a gain schedule (the *fine mode*, :meth:`Supervisor._schedule`) swaps the
design constants for slower ones once agent 0 is near its target, where the paper's bandwidth
mostly passes range noise; each set of constants has its own cached transitions
(:class:`_Gains`), and one product per tick gives the new row state and the monitor's ``phi``
at the three Simpson nodes.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.controller import CertaintyEquivalenceController
from formation_keeper.core.estimator import MultiEstimator
from formation_keeper.core.gate import RangeGate
from formation_keeper.core.geometry import error_dim
from formation_keeper.core.linear import B, C, double_pole_gains
from formation_keeper.core.monitor import Monitor
from formation_keeper.core.parameter_set import build_parameter_set, dwell_time_bound
from formation_keeper.core.switching import DwellTimeSwitching, SwitchEvent

FloatArray = NDArray[np.float64]

# Poles of estimator and controller relative to lambda (ALGORITHM.md Sec. 8: double poles at
# -1.5 lambda give stability margin lambda with room to spare).
POLE_FACTOR = 1.5
# Discretisations kept per estimate (distinct step lengths, e.g. timer jitter).
CACHE_SIZE = 32
# Steps within this of the nominal period (in units of 1 / ||M||) use a Taylor correction of
# the nominal transition instead of a new matrix exponential (see Supervisor._transition).
TAYLOR_RADIUS = 0.1
TAYLOR_TERMS = 12


def _expm_taylor(mat: FloatArray, t: float) -> FloatArray:
    """``exp(mat t)`` by its Taylor series; for ``||mat t|| <= TAYLOR_RADIUS`` only."""
    term = np.eye(mat.shape[0])
    out = term.copy()
    scaled = mat * t
    for i in range(1, TAYLOR_TERMS):
        term = term @ scaled / i
        out += term
    return out

# After this many consecutive samples stamped older than a link's last one, the sender's clock
# is taken to have restarted (a driver restart, a clock step) and its new stamps are adopted.
STAMP_RESTART_COUNT = 10

# Status values of a command.
WAITING = 'waiting'      # not every link has delivered a valid range yet
OK = 'ok'
STALE = 'stale'          # a link is older than stale_timeout: zero command, integrators frozen
TIME_RESET = 'time_reset'  # time went backwards: state reset


class Command(NamedTuple):
    """The output of one control tick (a named tuple: built at every tick, it must be cheap)."""

    t: float
    velocity: FloatArray
    status: str
    switched: bool = False
    saturated: bool = False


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


@dataclass(frozen=True)
class SupervisorState:
    """A snapshot for diagnostics and recording."""

    t: float
    status: str
    g_hat: FloatArray
    velocity: FloatArray
    rate: FloatArray
    e: FloatArray
    e_hat: FloatArray
    monitor_signal: float
    time_since_switch: float
    switches: int
    link_ages: tuple[float, ...]
    links: tuple[LinkStats, ...]
    saturated: bool
    fine_mode: bool = False


@dataclass
class _RowTransition:
    """Transition matrices of the row system over ``h`` (see ``Supervisor._transition``)."""

    step: FloatArray       # [T(h) | phi columns], 6 x 12 (see Supervisor._integrate)
    half: FloatArray       # T(h/2), 6 x 6, row convention x(t) = x(0) T(t)
    sat_both: FloatArray   # [S(h/2) | S(h)] of the saturated row system [z_2, ubar], 3 x 6
    weights: FloatArray    # Simpson weights at 0, h/2, h with the forgetting folded in
    decay: float           # exp(-2 lambda_0 h)


class _Gains:
    """
    One set of design constants and everything derived from it (row generators, transitions).

    The supervisor holds one set for the paper's design (``coarse``) and, when the fine mode is
    configured, a second with a smaller lambda and lambda_0 for holding the station (see
    :meth:`Supervisor._schedule`).
    """

    def __init__(self, n_e: int, margin: float, rate: float, h0: float) -> None:
        self.margin = margin
        self.rate = rate
        f, k = double_pole_gains(POLE_FACTOR * margin)
        self.estimator = MultiEstimator(n_e, f)
        self.controller = CertaintyEquivalenceController(k)
        self.mats = _row_matrices(self.estimator.a, f, k)
        self.mat_norm = max(float(np.linalg.norm(m, 2)) for m in self.mats)
        self.h0 = h0
        self.nominal: _RowTransition | None = None
        self.cache: OrderedDict[float, _RowTransition] = OrderedDict()

    def transition(self, h: float) -> _RowTransition:
        """
        Exact transition of the row systems over ``h`` and ``h / 2`` (cached per step length).

        A control timer jitters, so most steps differ slightly from the nominal period ``h_0``:
        their transition is ``T(h_0/2) exp(M (h - h_0)/2)`` with the small exponential summed
        as a Taylor series to :data:`TAYLOR_TERMS` terms (``||M (h - h_0)/2|| <= 0.1`` keeps the
        truncation below 1e-16 relative), so jitter costs a few small products, not an
        ``expm``. Steps further from ``h_0`` get their own ``expm``.
        """
        if h == self.h0 and self.nominal is not None:
            return self.nominal
        tr = self.cache.get(h)
        if tr is not None:
            return tr
        mat, sat = self.mats
        delta = 0.5 * (h - self.h0)
        if h != self.h0 and abs(delta) * self.mat_norm <= TAYLOR_RADIUS:
            base = self.transition(self.h0)
            tr = self._make(h, base.half @ _expm_taylor(mat, delta),
                            base.sat_both[:, :3] @ _expm_taylor(sat, delta))
        else:
            tr = self._make(h, expm(mat * (0.5 * h)), expm(sat * (0.5 * h)))
        if h == self.h0:
            self.nominal = tr
            return tr
        self.cache[h] = tr
        if len(self.cache) > CACHE_SIZE:
            self.cache.popitem(last=False)
        return tr

    def _make(self, h: float, half: FloatArray, sat_half: FloatArray) -> _RowTransition:
        decay = math.exp(-2.0 * self.rate * h)
        weights = np.array([decay, 4.0 * math.exp(-self.rate * h), 1.0]) * (h / 6.0)
        full = half @ half
        # The monitor's phi (eq. 28) at 0, h/2 and h is linear in the row state: for a row of
        # Z_1 (with its e) Z_1 b - e = x[0] - x[2]; for a row of the controller system
        # Z_2 b = x[3]. Their columns follow T(h), so one product gives both.
        phi_z1 = np.column_stack([m[:, 0] - m[:, 2] for m in (np.eye(6), half, full)])
        phi_z2 = np.column_stack([m[:, 3] for m in (np.eye(6), half, full)])
        return _RowTransition(np.hstack([full, phi_z1, phi_z2]), half,
                              np.hstack([sat_half, sat_half @ sat_half]), weights, decay)


def _row_matrices(a: FloatArray, f: FloatArray, k: FloatArray) -> tuple[FloatArray, FloatArray]:
    """
    Generators of the row systems (row convention ``x' = x M``).

    ``x = [w (1 x 2), eps, z_2 (1 x 2), u_0]``: ``w' = w A + eps f`` (a row of
    ``Ĝ^+ Z_1``, eq. 25, with ``eps`` the held row of ``Ĝ^+ e``),
    ``z_2' = z_2 (A + k c) + w k c`` (eqs. 26-27), ``u_0' = (w + z_2) k`` (eqs. 27, 11).
    Rows of ``Z_1`` with their ``e_i`` use the first three columns. The saturated system
    is ``[z_2, ubar]`` with ``z_2' = z_2 A + ubar c`` (Sec. 6).
    """
    kc = np.outer(k, C)
    mat = np.zeros((6, 6))
    mat[0:2, 0:2] = a
    mat[2, 0:2] = f
    mat[0:2, 3:5] = kc
    mat[3:5, 3:5] = a + kc
    mat[0:2, 5] = k
    mat[3:5, 5] = k
    sat = np.zeros((3, 3))
    sat[0:2, 0:2] = a
    sat[2, 0:2] = C
    return mat, sat


class Supervisor:
    """
    The range-only formation keeper of Cao and Morse (ECC 2007), in sampled time.

    Use ``add_range(link, t, value)`` for every sample and ``update(t)`` at each control tick;
    ``update(t, ranges)`` does both with one array of new samples (NaN = none).
    """

    def __init__(self, config: SupervisorConfig) -> None:
        self.config = config
        self.n = config.n
        self.n_e = error_dim(config.n)
        self.desired = np.array(config.desired_distances)
        self._desired_sq = [d * d for d in config.desired_distances]
        self.pset = build_parameter_set(config)
        h0 = 1.0 / config.control_rate
        self.coarse = _Gains(self.n_e, config.estimator_margin, config.convergence_rate, h0)
        self.fine = (_Gains(self.n_e, config.fine_estimator_margin,
                            config.fine_convergence_rate, h0)
                     if config.fine_estimator_margin > 0.0 else None)
        self.gains = self.coarse
        self.monitor = Monitor(self.n_e, config.convergence_rate)
        self.logic = DwellTimeSwitching(self.pset, config.dwell_time, config.computation_time,
                                        config.switch_hysteresis)
        self.gates = [RangeGate(config.gate_floor, config.gate_sigmas, config.gate_rate,
                                config.gate_reset_count, config.gate_enabled)
                      for _ in range(self.n)]
        self.reset(clear_counters=True)

    # ----------------------------------------------------------------------------- state
    def reset(self, clear_counters: bool = False) -> None:
        """Return every state to its initial value (the counters survive unless asked)."""
        m = self.n_e
        self._z1 = np.zeros((m, 2))
        self._z2 = np.zeros((2, 2))
        self._u0 = np.zeros(2)
        self._e = np.zeros(m)
        self._rows = np.zeros((m + 2, 6))
        self._phis = np.zeros((m + 2, 3))
        self.monitor.w = np.zeros((m + 2, m + 2))
        self.logic.reset()
        self._g_pinv = np.linalg.pinv(self.logic.g_hat)
        self._t_prev = math.nan
        self._started = False
        self._saturated = False
        self._brake = False
        self._sat_since = math.nan
        self._sat_error = math.inf
        self._rate_from: tuple[FloatArray, float] | None = None
        self._status = WAITING
        self._set_gains(self.coarse)
        # Low-passed estimate of agent 0's offset from the target, Ĝ^+ e (see _schedule).
        self._offset: tuple[float, float] = (math.nan, math.nan)
        self._near_since = math.nan
        if clear_counters:
            self.links = [LinkStats() for _ in range(self.n)]
            self.time_resets = 0
            self.guard_brakes = 0
            self.mode_changes = 0
        else:
            for s in self.links:
                s.last_time = -math.inf
                s.last_stamp = 0.0
                s.held = math.nan
        for g in self.gates:
            g.reset()

    @property
    def g_hat(self) -> FloatArray:
        """The current estimate Ĝ."""
        return self.logic.g_hat

    @property
    def velocity(self) -> FloatArray:
        """The current command ``u_0`` (agent 0's frame)."""
        return self._u0.copy()

    @property
    def estimator_state(self) -> tuple[FloatArray, FloatArray]:
        """Copies of ``(Z_1, Z_2)`` of the multi-estimator (eqs. 25-26)."""
        return self._z1.copy(), self._z2.copy()

    @property
    def estimator(self) -> MultiEstimator:
        """The multi-estimator of the gains in use (eqs. 25-26)."""
        return self.gains.estimator

    @property
    def controller(self) -> CertaintyEquivalenceController:
        """The certainty-equivalence controller of the gains in use (eq. 27)."""
        return self.gains.controller

    @property
    def fine_mode(self) -> bool:
        """Whether the fine (station-keeping) gains are in use."""
        return self.gains is self.fine

    def dwell_time_bound(self, fine: bool = False) -> float:
        """
        Smallest ``tau_D`` meeting the paper's condition for this P, lambda, lambda_0.

        ``fine`` asks for the fine mode's constants (``nan`` when there is no fine mode).
        """
        gains = self.fine if fine else self.coarse
        if gains is None:
            return math.nan
        # The transients scale with 1 / lambda: so do the scan's horizon and step (120 s and
        # 0.05 s for lambda = 0.6).
        horizon = max(120.0, 72.0 / gains.margin)
        step = max(0.05, 0.03 / gains.margin)
        return dwell_time_bound(self.pset, gains.estimator.a, B, gains.estimator.f,
                                gains.controller.k, C, gains.rate, horizon=horizon, step=step)

    def _set_gains(self, gains: _Gains) -> None:
        self.gains = gains
        self.monitor.lambda0 = gains.rate

    # ----------------------------------------------------------------------------- input
    def add_range(self, link: int, t: float, value: float, stamp: float = 0.0) -> str:
        """
        Offer one range sample of ``link`` taken at time ``t``.

        ``stamp`` is the sender's own time of the sample (a message header), 0 if unknown: a
        sample whose stamp is not newer than the link's last is a duplicate or a late resend.
        Returns ``'accepted'``, ``'gated'`` (outlier), ``'invalid'`` (NaN, Inf or outside
        [min_range, max_range]) or ``'out_of_order'`` (older than the link's last sample, by
        ``t`` or by ``stamp``).
        """
        stats = self.links[link]
        stats.received += 1
        if stamp > 0.0:
            if stamp <= stats.last_stamp and stats.stamp_run < STAMP_RESTART_COUNT:
                stats.stamp_run += 1
                stats.out_of_order += 1
                return 'out_of_order'
            # Newer, or the sender's clock restarted (a run of older stamps): adopt it.
            stats.last_stamp = stamp
            stats.stamp_run = 0
        if not (math.isfinite(value) and math.isfinite(t)) or not (
                self.config.min_range <= value <= self.config.max_range):
            stats.invalid += 1
            return 'invalid'
        if t < stats.last_time:
            stats.out_of_order += 1
            return 'out_of_order'
        held = self.gates[link].offer(t, value)
        if held is None:
            stats.gated += 1
            return 'gated'
        stats.accepted += 1
        stats.last_time = t
        stats.held = held
        return 'accepted'

    # ------------------------------------------------------------------------------ step
    def _integrate(self, h: float) -> bool:
        """Advance E, C, the integrator and M by ``h`` with ``e`` held; return saturation."""
        tr = self.gains.transition(h)
        m = self.n_e
        z1, z2, e, u0 = self._z1, self._z2, self._e, self._u0
        rows = self._rows
        rows[:m, 0:2] = z1
        rows[:m, 2] = e
        rows[m:, 0:3] = self._g_pinv @ rows[:m, 0:3]
        rows[m:, 3:5] = z2
        rows[m:, 5] = u0
        # x(h) of every row and the monitor's phi at 0, h/2 and h, in one product.
        y = rows @ tr.step
        # Monitor vectors phi = [Z_1 b - e; Z_2 b] at 0, h/2 and h (eq. 28), one per column.
        phis = self._phis
        phis[:m] = y[:m, 6:9]
        phis[m:] = y[m:, 9:12]
        u_new = y[m:, 5]
        z2_new = y[m:, 3:5]
        saturated = False
        vmax = self.config.max_speed
        applied: FloatArray | None = None
        if self._brake:
            # The saturation guard (see update): slow down, whatever the controller says.
            self._brake = False
            applied = u0 * self.config.saturation_guard_factor
        elif vmax > 0.0:
            speed = math.hypot(u_new[0], u_new[1])
            if speed > vmax:
                saturated = True
                applied = u_new * (vmax / speed)
        if applied is not None:
            # Redo Z_2 with the rate the robot actually gets (Sec. 6).
            ubar = (applied - u0) / h
            ys = np.column_stack([z2, ubar]) @ tr.sat_both
            phis[m:, 1:] = ys[:, 0::3]
            z2_new = ys[:, 3:5]
            u_new = applied
        self._rate_from = (u0, h)     # the applied rate (u_new - u0) / h, for snapshots
        self._z1 = y[:m, 0:2]
        self._z2 = z2_new
        self._u0 = u_new
        w = self.monitor.w
        w *= tr.decay
        w += (phis * tr.weights) @ phis.T
        return saturated

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """
        One control tick at time ``t``; ``ranges`` optionally brings new samples (NaN = none).

        Returns the velocity command in agent 0's frame with a status: ``waiting`` until every
        link has delivered, ``stale`` (zero, integrators frozen) when a link is older than
        ``stale_timeout``, ``time_reset`` after time went backwards, else ``ok``.
        """
        if ranges is not None:
            for i, y in enumerate(ranges):
                if not math.isnan(y):
                    self.add_range(i, t, float(y))
        if not math.isnan(self._t_prev) and t < self._t_prev:
            self.time_resets += 1
            self.reset()
            self._t_prev = t
            self._status = TIME_RESET
            return Command(t, np.zeros(2), TIME_RESET)
        links = self.links
        if not self._started:
            if all(math.isfinite(s.held) for s in links):
                self._started = True
                self._set_error()
                # Start the estimator at the first measurement, Z_1 b = e: then
                # R = Z_1 + G Z_2 - Q starts at [0, -q_2] instead of -Q, and its transient
                # (of the size of e, hundreds of m^2 from afar) does not dominate the monitor,
                # which would otherwise favour a wrong candidate that fits it (Sec. 3).
                self._z1[:, 0] = self._e
            self._t_prev = t
            self._status = WAITING if not self._started else OK
            return Command(t, np.zeros(2), WAITING)
        timeout = self.config.stale_timeout
        if any(t - s.last_time > timeout for s in links):
            self._t_prev = t
            self._status = STALE
            return Command(t, np.zeros(2), STALE)
        if self._status == STALE:
            # Resuming: the robot stood still while the formation moved on, which the frozen
            # estimator did not see. Shift Z_1 b by the jump of e, so that R = Z_1 + G Z_2 - Q
            # is what it was before the outage instead of carrying the jump (see the start).
            e_before = self._e.copy()
            self._set_error()
            self._z1[:, 0] += self._e - e_before
        h = t - self._t_prev
        event: SwitchEvent | None = None
        saturated = self._saturated
        if h > 0.0:
            saturated = self._integrate(h)
            self._guard_saturation(t, saturated)
            if not self.logic.idle(h):
                w12, w22, tr11 = self.monitor.blocks()
                event = self.logic.advance(h, w12, w22, tr11)
                if event is not None and event.switched:
                    self._g_pinv = np.linalg.pinv(self.logic.g_hat)
        self._set_error()
        if h > 0.0 and self.fine is not None:
            self._schedule(t, h)
        self._t_prev = t
        self._saturated = saturated
        self._status = OK
        return Command(t, self._u0.copy(), OK,
                       switched=bool(event is not None and event.switched),
                       saturated=saturated)

    def _applied_rate(self) -> FloatArray:
        """The rate of the command over the last step: the ``u`` that drove E (Sec. 6)."""
        if self._rate_from is None:
            return np.zeros(2)
        u_prev, h = self._rate_from
        return np.asarray((self._u0 - u_prev) / h, dtype=float)

    def _schedule(self, t: float, h: float) -> None:
        """
        Gain schedule (beyond the paper): fine gains near the target, the paper's far from it.

        The bandwidth that brings agent 0 quickly from far away (lambda, eqs. 25-27) also lets
        range noise through once it is there. ``Ĝ^+ e`` estimates agent 0's offset from the
        target (``e = G x̄_0`` without errors, eq. 13); low-passed over ``fine_filter_time``, it
        switches to the fine constants (``fine_estimator_margin``, ``fine_convergence_rate``)
        once it has stayed below ``fine_enter_radius`` for ``fine_hold_time``, and back as soon
        as it exceeds ``fine_exit_radius`` (a manoeuvre of the formation, a wrong estimate).
        The estimator error ``R = Z_1 + G Z_2 - Q`` is continuous across a change of ``f``
        (its equation is ``R' = R A + ...`` whatever ``f``), so a change of gains needs no
        reset: ``u`` changes, the command ``u_0`` stays continuous.
        """
        cfg = self.config
        ex, ey = (self._g_pinv @ self._e).tolist()
        if math.isnan(self._offset[0]):
            self._offset = (ex, ey)
        else:
            a = min(1.0, h / cfg.fine_filter_time)
            ox, oy = self._offset
            self._offset = (ox + a * (ex - ox), oy + a * (ey - oy))
        offset = math.hypot(*self._offset)
        if self.gains is self.coarse:
            if offset > cfg.fine_enter_radius or self._saturated:
                self._near_since = math.nan
            elif math.isnan(self._near_since):
                self._near_since = t
            elif t - self._near_since >= cfg.fine_hold_time and self.fine is not None:
                self._set_gains(self.fine)
                self.mode_changes += 1
        elif offset > cfg.fine_exit_radius:
            self._set_gains(self.coarse)
            self._near_since = math.nan
            self.mode_changes += 1

    def _guard_saturation(self, t: float, saturated: bool) -> None:
        """
        Saturation guard (beyond the paper): brake if saturated for long while ``||e||`` grows.

        At a constant saturated velocity the applied rate is zero, so the estimator (driven by
        the rate actually applied, Sec. 6) receives no excitation: the monitoring signals of
        ``G`` and of a wrong candidate such as ``-G`` stay equal and a wrong estimate can drive
        the robot away at full speed indefinitely (seen in sweeps: 120 m from a 20 m start).
        After ``saturation_guard_time`` s saturated with ``||e||`` above its value when the
        saturation began, the command is cut to ``saturation_guard_factor`` times itself in one
        step; that change of velocity excites the estimator and the monitor tells the
        candidates apart.
        """
        guard = self.config.saturation_guard_time
        if guard <= 0.0 or not saturated:
            self._sat_since = math.nan
            return
        norm = float(np.linalg.norm(self._e))
        if math.isnan(self._sat_since):
            self._sat_since, self._sat_error = t, norm
        elif t - self._sat_since >= guard and norm > self._sat_error:
            self._brake = True
            self.guard_brakes += 1
            self._sat_since = math.nan

    def _set_error(self) -> None:
        """``e`` of eq. 7 (differenced, Sec. 7) from the held ranges; as error_vector does."""
        sq = [s.held * s.held - d2 for s, d2 in zip(self.links, self._desired_sq)]
        if len(sq) == 2:
            self._e = np.array(sq)
        else:
            last = sq[-1]
            self._e = np.array([v - last for v in sq[:-1]])

    # ------------------------------------------------------------------------- reporting
    def snapshot(self, t: float | None = None) -> SupervisorState:
        """Everything a person debugging a run wants to see, at time ``t`` (default: last)."""
        t = self._t_prev if t is None else t
        z1, z2 = self._z1, self._z2
        g_hat = self.logic.g_hat
        e_hat = self.estimator.readout(z1, z2, g_hat)
        ages = tuple(float(t - s.last_time) if math.isfinite(s.last_time) else math.inf
                     for s in self.links)
        return SupervisorState(
            t=float(t), status=self._status, g_hat=g_hat.copy(),
            velocity=self._u0.copy(), rate=self._applied_rate(),
            e=self._e.copy(), e_hat=e_hat,
            monitor_signal=self.monitor.signal(g_hat), time_since_switch=self.logic.tau,
            switches=self.logic.switches, link_ages=ages,
            links=tuple(LinkStats(**vars(s)) for s in self.links), saturated=self._saturated,
            fine_mode=self.fine_mode)
