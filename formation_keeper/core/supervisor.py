"""
The supervisor: estimator E, controller C, integrator, monitor M and switching logic S composed.

Sampled data (ALGORITHM.md Sec. 6): ranges arrive per link at their own times, some lost, some
outliers. Each valid sample goes through its link's gate and, if accepted, becomes the held range
of that link. At each control tick ``update(t)`` integrates the 17 ODEs (n = 3) from the previous
tick with the error ``e`` held (zero-order hold) and ``Ĝ`` fixed. That closed loop is linear in
``xi = [vec Z_1, vec Z_2, u_0, e]``, so it is integrated exactly with a matrix exponential
(cached per step length and ``Ĝ``); the monitor, quadratic in ``xi``, is integrated with
Simpson's rule on the exact trajectory (error O(h^5) per step). The logic S then advances, and
the command is the integrator state ``u_0`` (eq. 11), saturated to ``max_speed``. When the
saturation binds, the step is redone with the rate actually applied driving the estimator, so the
estimator is never fed a command the robot did not get.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.controller import CertaintyEquivalenceController
from formation_keeper.core.estimator import MultiEstimator
from formation_keeper.core.gate import RangeGate
from formation_keeper.core.geometry import error_dim, error_vector
from formation_keeper.core.linear import B, double_pole_gains
from formation_keeper.core.monitor import Monitor
from formation_keeper.core.parameter_set import build_parameter_set, dwell_time_bound
from formation_keeper.core.switching import DwellTimeSwitching, SwitchEvent

FloatArray = NDArray[np.float64]

# Poles of estimator and controller relative to lambda (ALGORITHM.md Sec. 8: double poles at
# -1.5 lambda give stability margin lambda with room to spare).
POLE_FACTOR = 1.5
# Discretisations kept per estimate (distinct step lengths, e.g. timer jitter).
CACHE_SIZE = 32

# Status values of a command.
WAITING = 'waiting'      # not every link has delivered a valid range yet
OK = 'ok'
STALE = 'stale'          # a link is older than stale_timeout: zero command, integrators frozen
TIME_RESET = 'time_reset'  # time went backwards: state reset


@dataclass(frozen=True)
class Command:
    """The output of one control tick."""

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


@dataclass
class _Discretisation:
    phi: FloatArray        # xi(h) = phi @ xi(0)
    phi3: FloatArray       # stacked monitor vectors at 0, h/2, h
    weights: FloatArray    # Simpson weights with the exponential forgetting folded in
    decay: float


@dataclass
class _SatDiscretisation:
    phi: FloatArray        # [z; e; ubar](h) = phi @ [z; e; ubar](0), ubar the applied rate
    phi3: FloatArray
    weights: FloatArray
    decay: float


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
        self.pset = build_parameter_set(config)
        pole = POLE_FACTOR * config.estimator_margin
        self.f, self.k = double_pole_gains(pole)
        self.estimator = MultiEstimator(self.n_e, self.f)
        self.controller = CertaintyEquivalenceController(self.k)
        self.monitor = Monitor(self.n_e, config.convergence_rate)
        self.logic = DwellTimeSwitching(self.pset, config.dwell_time, config.computation_time,
                                        config.switch_hysteresis)
        m = self.n_e
        self._nz = 2 * m + 4
        self._iu = slice(self._nz, self._nz + 2)
        self._ie = slice(self._nz + 2, self._nz + 2 + m)
        self._dim = self._nz + 2 + m
        f_mat, b_e, b_u = self.estimator.matrices()
        self._f_mat, self._b_e, self._b_u = f_mat, b_e, b_u
        # phi = C_phi z + D_phi e (eq. 28).
        c_phi = np.zeros((m + 2, self._nz))
        for i in range(m):
            c_phi[i, 2 * i] = 1.0           # (Z_1 b)_i = Z_1[i, 0]
        c_phi[m, 2 * m] = 1.0               # (Z_2 b)_0 = Z_2[0, 0]
        c_phi[m + 1, 2 * m + 2] = 1.0       # (Z_2 b)_1 = Z_2[1, 0]
        self._c_phi = c_phi
        self._cache: OrderedDict[float, _Discretisation] = OrderedDict()
        self._sat_cache: OrderedDict[float, _SatDiscretisation] = OrderedDict()
        self.gates = [RangeGate(config.gate_floor, config.gate_sigmas, config.gate_rate,
                                config.gate_reset_count, config.gate_enabled)
                      for _ in range(self.n)]
        self.reset(clear_counters=True)

    # ----------------------------------------------------------------------------- state
    def reset(self, clear_counters: bool = False) -> None:
        """Return every state to its initial value (the counters survive unless asked)."""
        self._xi = np.zeros(self._dim)
        self.monitor.w = np.zeros((self.n_e + 2, self.n_e + 2))
        self.logic.reset()
        self._cache.clear()
        self._t_prev = math.nan
        self._started = False
        self._saturated = False
        self._last_rate = np.zeros(2)
        self._status = WAITING
        if clear_counters:
            self.links = [LinkStats() for _ in range(self.n)]
            self.time_resets = 0
        else:
            for s in self.links:
                s.last_time = -math.inf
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
        return self._xi[self._iu].copy()

    def dwell_time_bound(self) -> float:
        """Smallest ``tau_D`` meeting the paper's condition for this P, lambda, lambda_0."""
        return dwell_time_bound(self.pset, self.estimator.a, B, self.f, self.k,
                                np.array([0.0, 1.0]), self.config.convergence_rate)

    # ----------------------------------------------------------------------------- input
    def add_range(self, link: int, t: float, value: float) -> str:
        """
        Offer one range sample of ``link`` taken at time ``t``.

        Returns ``'accepted'``, ``'gated'`` (outlier), ``'invalid'`` (NaN, Inf or outside
        [min_range, max_range]) or ``'out_of_order'`` (older than the link's last sample).
        """
        stats = self.links[link]
        stats.received += 1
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

    # ---------------------------------------------------------------------- discretisation
    def _discretisation(self, h: float) -> _Discretisation:
        disc = self._cache.get(h)
        if disc is not None:
            self._cache.move_to_end(h)
            return disc
        nz, m = self._nz, self.n_e
        k_mat = self.controller.matrix(self.logic.g_hat, m)
        f_aug = np.zeros((self._dim, self._dim))
        f_aug[:nz, :nz] = self._f_mat + self._b_u @ k_mat
        f_aug[:nz, self._ie] = self._b_e
        f_aug[self._iu, :nz] = k_mat
        half = expm(f_aug * (0.5 * h))
        full = half @ half
        disc = _Discretisation(full, self._phi_rows(half, full, self._ie), *self._weights(h))
        self._cache[h] = disc
        if len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return disc

    def _phi_rows(self, half: FloatArray, full: FloatArray, e_cols: slice) -> FloatArray:
        nz = self._nz
        c = np.zeros((self.n_e + 2, half.shape[0]))
        c[:, :nz] = self._c_phi
        c[:self.n_e, e_cols] = -np.eye(self.n_e)
        return np.vstack([c, c @ half, c @ full])

    def _weights(self, h: float) -> tuple[FloatArray, float]:
        lam0 = self.config.convergence_rate
        decay = math.exp(-2.0 * lam0 * h)
        w = np.array([decay, 4.0 * math.exp(-lam0 * h), 1.0]) * (h / 6.0)
        return w, decay

    def _sat_discretisation(self, h: float) -> _SatDiscretisation:
        disc = self._sat_cache.get(h)
        if disc is not None:
            return disc
        nz, m = self._nz, self.n_e
        dim = nz + m + 2
        f_aug = np.zeros((dim, dim))
        f_aug[:nz, :nz] = self._f_mat
        f_aug[:nz, nz:nz + m] = self._b_e
        f_aug[:nz, nz + m:] = self._b_u
        half = expm(f_aug * (0.5 * h))
        full = half @ half
        disc = _SatDiscretisation(full, self._phi_rows(half, full, slice(nz, nz + m)),
                                  *self._weights(h))
        self._sat_cache[h] = disc
        if len(self._sat_cache) > CACHE_SIZE:
            self._sat_cache.popitem(last=False)
        return disc

    # ------------------------------------------------------------------------------ step
    def _integrate(self, h: float) -> bool:
        """Advance E, C, the integrator and M by ``h`` with ``e`` held; return saturation."""
        disc = self._discretisation(h)
        xi = self._xi
        new = disc.phi @ xi
        phis = (disc.phi3 @ xi).reshape(3, -1)
        vmax = self.config.max_speed
        iu = self._iu
        saturated = False
        if vmax > 0.0:
            speed = math.hypot(new[iu.start], new[iu.start + 1])
            if speed > vmax:
                saturated = True
                u_old = xi[iu]
                u_sat = new[iu] * (vmax / speed)
                ubar = (u_sat - u_old) / h
                sat = self._sat_discretisation(h)
                nz = self._nz
                state = np.concatenate([xi[:nz], xi[self._ie], ubar])
                z_new = sat.phi @ state
                phis = (sat.phi3 @ state).reshape(3, -1)
                new = xi.copy()
                new[:nz] = z_new[:nz]
                new[iu] = u_sat
                self._last_rate = ubar
        if not saturated:
            self._last_rate = (new[iu] - xi[iu]) / h
        w = disc.weights
        self.monitor.w = disc.decay * self.monitor.w + (phis.T * w) @ phis
        self._xi = new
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
            self._t_prev = t
            self._status = WAITING if not self._started else OK
            return Command(t, np.zeros(2), WAITING)
        timeout = self.config.stale_timeout
        if any(t - s.last_time > timeout for s in links):
            self._t_prev = t
            self._status = STALE
            return Command(t, np.zeros(2), STALE)
        h = t - self._t_prev
        event: SwitchEvent | None = None
        saturated = self._saturated
        if h > 0.0:
            saturated = self._integrate(h)
            w12, w22, tr11 = self.monitor.blocks()
            g_before = self.logic.g_hat
            event = self.logic.advance(h, w12, w22, tr11)
            if event is not None and event.switched and g_before is not self.logic.g_hat:
                self._cache.clear()
        self._set_error()
        self._t_prev = t
        self._saturated = saturated
        self._status = OK
        return Command(t, self._xi[self._iu].copy(), OK,
                       switched=bool(event is not None and event.switched),
                       saturated=saturated)

    def _set_error(self) -> None:
        held = np.array([s.held for s in self.links])
        self._xi[self._ie] = error_vector(held, self.desired)

    # ------------------------------------------------------------------------- reporting
    def snapshot(self, t: float | None = None) -> SupervisorState:
        """Everything a person debugging a run wants to see, at time ``t`` (default: last)."""
        t = self._t_prev if t is None else t
        z1, z2 = self.estimator.split(self._xi[:self._nz])
        g_hat = self.logic.g_hat
        e_hat = (z1 + g_hat @ z2) @ B
        ages = tuple(float(t - s.last_time) if math.isfinite(s.last_time) else math.inf
                     for s in self.links)
        return SupervisorState(
            t=float(t), status=self._status, g_hat=g_hat.copy(),
            velocity=self._xi[self._iu].copy(), rate=self._last_rate.copy(),
            e=self._xi[self._ie].copy(), e_hat=e_hat,
            monitor_signal=self.monitor.signal(g_hat), time_since_switch=self.logic.tau,
            switches=self.logic.switches, link_ages=ages,
            links=tuple(LinkStats(**vars(s)) for s in self.links), saturated=self._saturated)
