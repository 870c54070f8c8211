"""
The supervisor: the paper's pieces composed into one sampled-time controller, and nothing else.

Each piece has its own module and its own job (``docs/algorithm.md`` Secs. 3, 6 and 9-10):

* sample intake — :class:`~formation_keeper.core.links.RangeLinks`: validity, order, the
  NLOS gate and the zero-order hold per link, and the error ``e`` (eqs. 7, 13, 17);
* E, C and the integrator (eqs. 25-27, 11) — :class:`~formation_keeper.core.estimator.
  MultiEstimator` and :class:`~formation_keeper.core.controller.
  CertaintyEquivalenceController`, integrated exactly as one row system built from them
  (:mod:`formation_keeper.core.discretisation`);
* M (eqs. 28-29) — :class:`~formation_keeper.core.monitor.Monitor`, which owns ``W`` and its
  quadrature;
* S — :class:`~formation_keeper.core.switching.DwellTimeSwitching`, which owns ``Ĝ`` and
  ``Ĝ^+``;
* the gain schedule, beside S — :mod:`formation_keeper.core.schedule`;
* the speed limit and the saturation guard — :class:`~formation_keeper.core.saturation.
  CommandLimiter`.

:meth:`Supervisor.update` runs one control tick: time check, start-up, stale links and resume,
then one exact step of E, C, the integrator and M with ``e`` held, the limiter, S, the new
``e`` and the schedule. The command is the integrator state ``u_0`` (eq. 11).

Run-time control (``docs/algorithm.md`` Sec. 9.10): :meth:`Supervisor.set_enabled` stops the
robot by request (status ``disabled``: zero, integrators frozen, resumed as after a stale
spell), :meth:`Supervisor.restart` starts from scratch, :meth:`Supervisor.reshape` takes a new
shape (desired distances, nominal positions) without a reset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.accel import AccelerationMember, AccelerationSelector
from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.controller import CertaintyEquivalenceController
from formation_keeper.core.design import carry_estimate, dwell_time_bound_of, parameter_set_for
from formation_keeper.core.discretisation import (
    Gains,
    ROW_E,
    ROW_U0,
    ROW_Z1,
    ROW_Z1_E,
    ROW_Z2,
    SAT_STEP_PHI,
    SAT_STEP_Z2,
    STEP_PHI_Z1,
    STEP_PHI_Z2,
)
from formation_keeper.core.drive import Drive, ZERO_TWIST
from formation_keeper.core.estimator import MultiEstimator
from formation_keeper.core.gate import RangeGate
from formation_keeper.core.geometry import error_dim
from formation_keeper.core.links import LinkStats, RangeLinks
from formation_keeper.core.monitor import Monitor
from formation_keeper.core.parameter_set import ParameterSet
from formation_keeper.core.saturation import CommandLimiter
from formation_keeper.core.schedule import (
    schedule_for,
    schedule_name,
    StationSchedule,
    TRACK_LAG_PRODUCT,
)
from formation_keeper.core.switching import DwellTimeSwitching, SwitchEvent
from formation_keeper.core.types import Command, Status, Verdict

FloatArray = NDArray[np.float64]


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
    gain_mode: str = 'coarse'
    odom_age: float = math.nan
    heading: float = 0.0
    twist: tuple[float, float, float] = ZERO_TWIST
    enabled: bool = True
    restarts: int = 0
    reshapes: int = 0


class Supervisor:
    """
    The range-only formation keeper of Cao and Morse (ECC 2007), in sampled time.

    Use ``add_range(link, t, value)`` for every sample and ``update(t)`` at each control tick;
    ``update(t, ranges)`` does both with one array of new samples (NaN = none). The parameter
    set P is built here, once (:func:`~formation_keeper.core.design.parameter_set_for`; a
    ConfigError names the parameter at fault).
    """

    def __init__(self, config: SupervisorConfig) -> None:
        self.config = config
        self.n = config.n
        self.n_e = error_dim(config.n)
        self._latest_error = config.error_hold == 'latest'     # Sec. 9.1
        self.desired = np.array(config.desired_distances)
        self.pset: ParameterSet = parameter_set_for(config)
        self.intake = RangeLinks(
            config.desired_distances, config.min_range, config.max_range,
            [RangeGate(config.gate_floor, config.gate_sigmas, config.gate_rate,
                       config.gate_reset_count, config.gate_enabled) for _ in range(self.n)],
            config.range_offsets, config.range_scales)
        self.schedule = schedule_for(config, self.n_e)
        self.monitor = Monitor(self.n_e, config.convergence_rate)
        self.logic = DwellTimeSwitching(self.pset, config.dwell_time, config.computation_time,
                                        config.switch_hysteresis)
        self.limiter = CommandLimiter(config.max_speed, config.saturation_guard_time,
                                      config.saturation_guard_factor, config.max_acceleration)
        self.drive = Drive(config)
        # The acceleration member beside E (Sec. 10.2), None when off; it takes charge only on
        # the station schedule's rungs, so it runs only with the tracking mode (without it, the
        # fine mode alone is the schedule before manoeuvring formations, to the bit).
        self.accel: AccelerationMember | None = None
        self.accel_selector = AccelerationSelector(config.accel_sigmas, config.accel_floor,
                                                   config.accel_hold_time,
                                                   config.accel_calm_time,
                                                   config.accel_turn_offset)
        if config.accel_estimator_margin > 0.0 and schedule_name(config) == 'station':
            self.accel = AccelerationMember(self.n_e, config.accel_estimator_margin,
                                            config.accel_filter_time,
                                            detect_margin=config.accel_detect_margin)
        self.time_resets = 0
        # Run-time control (Sec. 9.10): requests, not states, so reset() keeps them.
        self.enabled = True
        self.restarts = 0
        self.reshapes = 0
        self.reset()

    # ----------------------------------------------------------------------------- state
    def reset(self, clear_counters: bool = False) -> None:
        """Return every state to its initial value (the counters survive unless asked)."""
        m = self.n_e
        self._z1 = np.zeros((m, 2))
        self._z2 = np.zeros((2, 2))
        self._u0 = np.zeros(2)
        self._moved = np.zeros(2)     # the tag velocity that drove E over the last step
        self._twist = ZERO_TWIST
        self._e = np.zeros(m)
        # The row systems' states (one row of Z_1 per component of e, then the two rows of
        # [Ĝ^+ Z_1 | Ĝ^+ e] with Z_2 and u_0) and the monitor's phi at 0, h/2 and h.
        self._rows = np.zeros((m + 2, 6))
        self._phis = np.zeros((m + 2, 3))
        self.monitor.w = np.zeros((m + 2, m + 2))
        self.logic.reset()
        self.schedule.reset(clear_counters)
        if self.accel is not None:
            self.accel.reset()
        self.accel_selector.reset()
        self._accel_noise_at = -math.inf
        self._accel_density = math.nan
        if clear_counters:
            self.accel_selector.takeovers = 0
        self.monitor.lambda0 = self.schedule.gains.rate
        self.limiter.reset(clear_counters)
        self.drive.reset()
        self._t_prev = math.nan
        self._started = False
        self._saturated = False
        self._rate_from: tuple[FloatArray, float] | None = None
        self._status = Status.WAITING
        if clear_counters:
            self.time_resets = 0
            self.restarts = 0
            self.reshapes = 0
        self.intake.reset(clear_counters)

    @property
    def links(self) -> list[LinkStats]:
        """Per-link book-keeping (:class:`~formation_keeper.core.links.LinkStats`)."""
        return self.intake.stats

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
    def gains(self) -> Gains:
        """The gains in use (chosen by the schedule)."""
        return self.schedule.gains

    @property
    def estimator(self) -> MultiEstimator:
        """The multi-estimator of the gains in use (eqs. 25-26)."""
        return self.schedule.gains.estimator

    @property
    def controller(self) -> CertaintyEquivalenceController:
        """The certainty-equivalence controller of the gains in use (eq. 27)."""
        return self.schedule.gains.controller

    @property
    def coarse(self) -> Gains:
        """The paper's gains (lambda = estimator_margin, lambda_0 = convergence_rate)."""
        return self.schedule.modes['coarse']

    @property
    def fine(self) -> Gains | None:
        """The fine mode's gains, None when the schedule has no fine mode."""
        return self.schedule.modes.get('fine')

    @property
    def track(self) -> Gains | None:
        """The tracking mode's gains, None when the schedule has no tracking mode."""
        return self.schedule.modes.get('track')

    @property
    def fine_mode(self) -> bool:
        """Whether the fine (station-keeping) gains are in use."""
        return self.schedule.mode == 'fine'

    @property
    def gain_mode(self) -> str:
        """The gains in use: a key of the schedule's modes (``coarse``: the paper's)."""
        return self.schedule.mode

    @property
    def mode_changes(self) -> int:
        """How many times the gain schedule changed the gains."""
        return self.schedule.changes

    @property
    def guard_brakes(self) -> int:
        """How many times the saturation guard braked."""
        return self.limiter.brakes

    def dwell_time_bound(self, fine: bool = False) -> float:
        """
        Smallest ``tau_D`` meeting the paper's condition for this P, lambda, lambda_0.

        ``fine`` asks for the fine mode's constants (``nan`` when there is no fine mode); see
        :func:`~formation_keeper.core.design.dwell_time_bound_of`.
        """
        gains = self.fine if fine else self.coarse
        return math.nan if gains is None else dwell_time_bound_of(self.pset, gains)

    # ----------------------------------------------------------------------------- input
    def add_range(self, link: int, t: float, value: float, stamp: float = 0.0,
                  variance: float = 0.0) -> Verdict:
        """
        Offer one range sample of ``link`` taken at time ``t``; return its verdict.

        ``stamp`` is the sender's own time of the sample (a message header), 0 if unknown: a
        sample whose stamp is not newer than the link's last is a duplicate or a late resend.
        ``variance`` is the noise variance its sender reports (m^2, 0 = unknown).
        See :meth:`RangeLinks.offer <formation_keeper.core.links.RangeLinks.offer>`.
        """
        return self.intake.offer(link, t, value, stamp, variance)

    def add_odometry(self, t: float, yaw: float, vx: float, vy: float, wz: float) -> Verdict:
        """
        Offer agent 0's odometry at ``t``: yaw (rad) and twist in the base frame.

        Used with ``velocity_source: odom`` (the estimator's input) and by a unicycle with
        ``heading_source: odom`` (its heading); see :class:`~formation_keeper.core.drive.Drive`.
        """
        return self.drive.add_odometry(t, yaw, vx, vy, wz)

    # --------------------------------------------------------------- run-time control
    def set_enabled(self, enabled: bool) -> None:
        """
        Enable or disable control by request (``~/enable``, a lifecycle node's activation).

        Disabled, every tick commands zero with status ``disabled`` and integrates nothing,
        like a stale spell (Sec. 9.8); samples are still taken in. Enabled again, control
        resumes as after a stale spell: ``Z_1 b`` is shifted by the jump of ``e`` and the
        command returns to the kept ``u_0`` (docs/algorithm.md Sec. 9.10).
        """
        self.enabled = bool(enabled)

    def restart(self) -> None:
        """Start from scratch by request (``~/reset``): :meth:`reset`, counters kept."""
        self.restarts += 1
        self.reset()

    def reshape(self, config: SupervisorConfig, pset: ParameterSet | None = None) -> None:
        """
        Take a new shape while running: ``config`` differs only in the desired distances and
        the nominal neighbour positions; ``pset`` is its P if already built.

        No reset (docs/algorithm.md Sec. 9.10): the links hold their ranges, so ``e`` jumps by
        the change of ``d_i^2`` (eq. 7), and ``Z_1 b`` is shifted by that jump as after a
        stale spell: the estimator error ``R = Z_1 + G Z_2 - Q`` does not change, and the
        controller sees the offset to the new place. ``Ĝ`` is carried over to the new P
        (:func:`~formation_keeper.core.design.carry_estimate`), the monitor, the dwell timer
        and the gains continue.
        """
        if replace(config, desired_distances=self.config.desired_distances,
                   nominal_neighbor_positions=self.config.nominal_neighbor_positions
                   ) != self.config:
            raise ValueError('reshape() changes only desired_distances and '
                             'nominal_neighbor_positions')
        pset = parameter_set_for(config) if pset is None else pset
        old = self.logic
        g_hat = carry_estimate(old.g_hat, self.pset, pset)
        logic = DwellTimeSwitching(pset, config.dwell_time, config.computation_time,
                                   config.switch_hysteresis)
        logic.tau, logic.switches, logic.decisions = old.tau, old.switches, old.decisions
        logic.g_hat = g_hat
        logic.g_pinv = old.g_pinv if g_hat is old.g_hat else np.linalg.pinv(g_hat)
        self.logic = logic
        self.config = config
        self.desired = np.array(config.desired_distances)
        self.pset = pset
        self.intake.set_desired(config.desired_distances)
        if self._started:
            e_before = self._e
            self._e = self.intake.error()
            self.estimator.shift_readout(self._z1, self._e - e_before)
            if self.accel is not None:
                self.accel.shift_readout(self._e - e_before)
        self.schedule.offset_jumped()
        self.reshapes += 1

    # ------------------------------------------------------------------------------ step
    def _integrate(self, h: float) -> bool:
        """Advance E, C, the integrator and M by ``h`` with ``e`` held; return saturation."""
        gains = self.schedule.gains
        tr = gains.transition(h)
        m = self.n_e
        z1, z2, u0 = self._z1, self._z2, self._u0
        rows = self._rows
        rows[:m, ROW_Z1] = z1
        rows[:m, ROW_E] = self._e
        rows[m:, ROW_Z1_E] = self.logic.g_pinv @ rows[:m, ROW_Z1_E]
        rows[m:, ROW_Z2] = z2
        rows[m:, ROW_U0] = u0
        # x(h) of every row and the monitor's phi at 0, h/2 and h, in one product.
        y = rows @ tr.step
        phis = self._phis
        phis[:m] = y[:m, STEP_PHI_Z1]
        phis[m:] = y[m:, STEP_PHI_Z2]
        u_new = y[m:, ROW_U0]
        z2_new = y[m:, ROW_Z2]
        accel = self.accel
        in_charge = accel is not None and self.accel_selector.active
        if accel is not None and in_charge:
            # The acceleration member commands (Sec. 10.2): its rate, held over the step.
            u_new = u0 + h * accel.rate(self.logic.g_pinv)
        applied, saturated = self.limiter.limit(u0, u_new, h)
        if in_charge and applied is None:
            applied = u_new     # E's Z_2 is redone with this rate below
        driven: FloatArray | None = None
        drive = self.drive
        if drive.ideal:
            moved = applied
            self._twist = ZERO_TWIST
        else:
            u_cmd = u_new if applied is None else applied
            self._twist, moved = drive.command(u_cmd, h, (u_cmd - u0) / h)
        if moved is not None:
            # Redo Z_2 with the rate of the tag's velocity that the robot actually gets
            # (docs/algorithm.md Secs. 9.5 and 11). One product gives z_2(h) and its phi at
            # h/2 and h.
            ubar = (moved - (u0 if drive.ideal else self._moved)) / h
            driven = ubar
            ys = np.column_stack([z2, ubar]) @ tr.sat_step
            phis[m:, 1:] = ys[:, SAT_STEP_PHI]
            z2_new = ys[:, SAT_STEP_Z2]
            self._moved = moved
        if applied is not None:
            u_new = applied
        self._rate_from = (u0, h)     # the applied rate (u_new - u0) / h, for snapshots
        self._z1 = y[:m, ROW_Z1]
        self._z2 = z2_new
        self._u0 = u_new
        self.monitor.accumulate(phis, h)
        if accel is not None:
            # The member's Z_2 is driven by the rate E's Z_2 was driven by (Secs. 9.5, 10.2).
            accel.step(h, self._e, (u_new - u0) / h if driven is None else driven,
                       self.logic.g_pinv)
            if in_charge:
                # E follows the member: its states are the member's first two columns, so that
                # M and a hand-back see the member's (unbiased) estimate.
                self._z1 = accel.z1[:, :2].copy()
                self._z2 = accel.z2[:, :2].copy()
        return saturated

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """
        One control tick at time ``t``; ``ranges`` optionally brings new samples (NaN = none).

        Returns the velocity command in agent 0's frame with a status: ``waiting`` until every
        link has delivered (and on the tick that starts the estimator), ``stale`` (zero,
        integrators frozen) when a link, or the odometry the base needs, is older than
        ``stale_timeout`` (or has never arrived), ``time_reset`` after time went backwards,
        ``disabled`` (zero, integrators frozen) while disabled by :meth:`set_enabled`, else
        ``ok``.
        """
        if ranges is not None:
            for i, y in enumerate(ranges):
                if not math.isnan(y):
                    self.intake.offer(i, t, float(y))
        if not math.isnan(self._t_prev) and t < self._t_prev:
            self.time_resets += 1
            self.reset()
            self._t_prev = t
            self._status = Status.TIME_RESET
            return self._zero(t, Status.TIME_RESET)
        if not self.enabled:
            self._t_prev = t
            self._status = Status.DISABLED
            return self._zero(t, Status.DISABLED)
        if not self._started:
            return self._start(t)
        if self.intake.stale(t, self.config.stale_timeout) or \
                self.drive.stale(t, self.config.stale_timeout):
            self._t_prev = t
            self._status = Status.STALE
            return self._zero(t, Status.STALE)
        if self._status in (Status.STALE, Status.DISABLED):
            self._resume()
        h = t - self._t_prev
        latest = self._latest_error
        if latest:
            # error_hold: latest (docs/algorithm.md Sec. 9.1): the samples up to t act over
            # [t_prev, t], so this tick's command already depends on them.
            self._e = self.intake.error()
        event: SwitchEvent | None = None
        saturated = self._saturated
        if h > 0.0:
            saturated = self._integrate(h)
            self.limiter.observe(t, saturated, self._e)
            logic = self.logic
            if self.schedule.sprinting:
                # S holds its estimate through a sprint (docs/algorithm.md Sec. 10.1).
                logic.hold(h)
            elif not logic.idle(h):
                w12, w22, tr11 = self.monitor.blocks()
                event = logic.advance(h, w12, w22, tr11)
        if not latest:
            self._e = self.intake.error()
        schedule = self.schedule
        if h > 0.0 and schedule.wants_offset:
            ex, ey = (self.logic.g_pinv @ self._e).tolist()
            margin = self._sampling_margin()
            if schedule.update(t, h, (ex, ey), self._saturated, self._offset_noise, margin):
                self.monitor.lambda0 = schedule.gains.rate
            if self.accel is not None:      # only with the station schedule, which wants it
                self._select_accel(t, h, margin)
        self._t_prev = t
        self._saturated = saturated
        self._status = Status.OK
        return Command(t, self._u0.copy(), Status.OK,
                       switched=bool(event is not None and event.switched),
                       saturated=saturated,
                       twist=None if self.drive.ideal else self._twist)

    def _select_accel(self, t: float, h: float, max_margin: float) -> None:
        """
        Whether the acceleration member commands the next step, and how (Sec. 10.2);
        ``max_margin`` is the links' bound on a design's lambda (:meth:`_sampling_margin`).
        """
        accel = self.accel
        assert accel is not None
        # The predicted noise changes with the links' noise estimates and Ĝ, slowly: evaluated
        # every NOISE_PERIOD, as the station schedule's (it costs a covariance per call).
        if not t - self._accel_noise_at < StationSchedule.NOISE_PERIOD:
            self._accel_noise_at = t
            self._accel_density = 2.0 * self._offset_noise(1.0)
        density = self._accel_density
        selector = self.accel_selector
        was = selector.active
        running = accel.margin
        # The member may command only if its commanding design is within the links' bound.
        selector.update(t, h, accel, accel.accel_variance(density),
                        self.schedule.below_tracking and accel.command_margin <= max_margin)
        if was and not selector.active and \
                self.schedule.restart_ladder(running):
            # E takes over with the member's velocity estimate, as noisy as the design that
            # ran: from the schedule's rung of that speed down to the fine gains (Sec. 10).
            self.monitor.lambda0 = self.schedule.gains.rate

    def _zero(self, t: float, status: Status) -> Command:
        """A zero command (the base is told to stop, and stops turning)."""
        self.drive.hold()
        self._twist = ZERO_TWIST
        return Command(t, np.zeros(2), status,
                       twist=None if self.drive.ideal else ZERO_TWIST)

    def _start(self, t: float) -> Command:
        """Wait for every link; at the first complete measurement start with ``Z_1 b = e``."""
        self._t_prev = t
        if not self.intake.complete():
            self._status = Status.WAITING
            return self._zero(t, Status.WAITING)
        if not self.drive.ready():
            # Every link delivers but the odometry the base needs does not: as a stale link.
            self._status = Status.STALE
            return self._zero(t, Status.STALE)
        self._started = True
        self._e = self.intake.error()
        # Start the estimator at the first measurement, Z_1 b = e: then R = Z_1 + G Z_2 - Q
        # starts at [0, -q_2] instead of -Q, and its transient (of the size of e, hundreds of
        # m^2 from afar) does not dominate the monitor, which would otherwise favour a wrong
        # candidate that fits it (docs/algorithm.md Sec. 9.7).
        self.schedule.gains.estimator.match_readout(self._z1, self._e)
        if self.accel is not None:
            self.accel.match_readout(self._e)
        # This tick only starts the estimator and still commands zero: it is the last waiting
        # one, for the command and the state alike; control runs from the next tick.
        self._status = Status.WAITING
        return self._zero(t, Status.WAITING)

    def _resume(self) -> None:
        """
        After a stale or disabled spell: shift ``Z_1 b`` by the jump of ``e``, and tell the gain
        schedule (:meth:`~formation_keeper.core.schedule.StationSchedule.resume`).

        The robot stood still while the formation moved on, which the frozen estimator did not
        see; so that ``R = Z_1 + G Z_2 - Q`` is what it was before the outage instead of
        carrying the jump (as at the start).
        """
        e_before = self._e
        self._e = self.intake.error()
        self.schedule.gains.estimator.shift_readout(self._z1, self._e - e_before)
        if self.accel is not None:
            self.accel.shift_readout(self._e - e_before)
        if self.schedule.resume():
            # The jump is the outage's, not a manoeuvre (Sec. 10.1): the tracking gains close it.
            self.monitor.lambda0 = self.schedule.gains.rate
        if self.accel is not None and not self.schedule.below_tracking and \
                self.accel_selector.active:
            # Off the rungs where the member may command: E (which followed it) takes over now,
            # not one tick later.
            self.accel_selector.reset()
            self.accel.use(self.accel.detect_margin)

    def _sampling_margin(self) -> float:
        """
        The largest lambda the links' sampling allows a design of the station schedule (and the
        acceleration member): :data:`~formation_keeper.core.schedule.TRACK_LAG_PRODUCT`
        over the slowest link's sample period; a link sampled every T s holds its range for T
        s, a lag (docs/algorithm.md Sec. 10.1). Infinite until every link has a period.
        """
        period = self.intake.slowest_period()
        return TRACK_LAG_PRODUCT / period if period > 0.0 else math.inf

    def _offset_noise(self, tau: float) -> float:
        """
        Variance (m^2) of the noise of ``Ĝ^+ e`` low-passed with time constant ``tau``.

        ``Ĝ^+ Cov(e) Ĝ^+T`` from the links' measured noise (eq. 13), times the variance ratio
        of a first-order filter on a sequence that changes every sample period (or tick):
        ``max(h, period) / (2 tau)``. NaN while the links have no noise estimate.
        """
        cov = self.intake.error_covariance()
        if cov is None:
            return math.nan
        g = self.logic.g_pinv
        step = max(1.0 / self.config.control_rate, self.intake.sample_period())
        return float(np.trace(g @ cov @ g.T)) * min(1.0, step / (2.0 * tau))

    def _applied_rate(self) -> FloatArray:
        """The rate of the command over the last step: the ``u`` that drove E (Sec. 9.5)."""
        if self._rate_from is None:
            return np.zeros(2)
        u_prev, h = self._rate_from
        return np.asarray((self._u0 - u_prev) / h, dtype=float)

    # ------------------------------------------------------------------------- reporting
    def snapshot(self, t: float | None = None) -> SupervisorState:
        """Everything a person debugging a run wants to see, at time ``t`` (default: last)."""
        t = self._t_prev if t is None else t
        g_hat = self.logic.g_hat
        e_hat = self.estimator.readout(self._z1, self._z2, g_hat)
        return SupervisorState(
            t=float(t), status=self._status, g_hat=g_hat.copy(),
            velocity=self._u0.copy(), rate=self._applied_rate(),
            e=self._e.copy(), e_hat=e_hat,
            monitor_signal=self.monitor.signal(g_hat), time_since_switch=self.logic.tau,
            switches=self.logic.switches, link_ages=self.intake.ages(t),
            links=tuple(LinkStats(**vars(s)) for s in self.intake.stats),
            saturated=self._saturated, fine_mode=self.fine_mode,
            gain_mode=self.schedule.mode,
            odom_age=self.drive.odom_age(t) if self.drive.needs_odom else math.nan,
            heading=self.drive.heading,
            twist=(float(self._u0[0]), float(self._u0[1]), 0.0) if self.drive.ideal
            else self._twist,
            enabled=self.enabled, restarts=self.restarts, reshapes=self.reshapes)
