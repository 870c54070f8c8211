"""
Gain schedules (beyond the paper): which set of design constants the supervisor uses, and when.

A schedule is a small state machine beside the switching logic S: S chooses the estimate Ĝ
(eq. 29), the schedule chooses the gains (lambda, lambda_0 and the matrices made from them,
:class:`~formation_keeper.core.discretisation.Gains`). It sees, after every step, the time,
the step, an estimate of agent 0's offset from its target and whether the command saturated,
and returns whether it changed the gains. The estimator error ``R = Z_1 + G Z_2 - Q`` obeys
``R' = R A + ...`` whatever ``f``, so it is continuous across a change of gains: no reset is
needed, ``u`` changes and the command ``u_0`` stays continuous (docs/algorithm.md Sec. 10).

Schedules are chosen by name from :data:`SCHEDULES` (:func:`schedule_for` picks the one a
configuration asks for):

* ``fixed`` — the paper: one set of gains throughout;
* ``fine_mode`` — the fine mode: slower gains near the target, the paper's far from it;
* ``station`` — the paper's gains far from the target; near it, the fine gains while the
  formation moves steadily and the *tracking* gains (fast enough to follow a formation that
  turns, stops or changes heading) from the moment a manoeuvre is detected
  (docs/algorithm.md Sec. 10).
"""

from __future__ import annotations

import math
from typing import Callable, Protocol, Sequence

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.discretisation import Gains


class GainSchedule(Protocol):
    """What the supervisor needs of a gain schedule."""

    # Whether update() uses its offset argument (the supervisor skips computing it if not).
    wants_offset: bool

    @property
    def gains(self) -> Gains:
        """The gains in use."""

    @property
    def changes(self) -> int:
        """How many times the gains have changed (since construction or a clearing reset)."""

    @property
    def modes(self) -> dict[str, Gains]:
        """Every set of gains the schedule may use, by name; ``coarse`` is the paper's."""

    @property
    def mode(self) -> str:
        """The name of the gains in use (a key of :attr:`modes`)."""

    def reset(self, clear_counters: bool = False) -> None:
        """Back to the initial gains; the change count survives unless asked."""

    def restart_ladder(self, margin: float) -> bool:
        """
        Back up the way down to the slow gains, to the slowest design at least as fast as
        ``margin`` (a lambda; the acceleration member hands back, docs/algorithm.md Sec. 10.2);
        return whether the gains changed.
        """

    def resume(self) -> bool:
        """
        After a stale or disabled spell (docs/algorithm.md Sec. 9.8): agent 0 stood while the
        formation went on, so the offset jumps; return whether the gains changed.
        """

    def offset_jumped(self) -> None:
        """The offset estimate jumps for a reason that is not a manoeuvre (a new shape)."""

    @property
    def sprinting(self) -> bool:
        """Whether sprint gains are in charge after a manoeuvre (S holds Ĝ meanwhile)."""

    @property
    def below_tracking(self) -> bool:
        """On station below the tracking gains (where the acceleration member may command)."""

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool,
               noise: Callable[[float], float], max_margin: float = math.inf) -> bool:
        """
        Advance by one step ``h`` ending at ``t``; return whether the gains changed.

        ``noise(tau)`` is the variance (m^2) of the offset estimate's noise after a first-order
        low-pass filter of time constant ``tau`` (NaN while unknown), evaluated only by
        schedules that need it.

        ``offset`` is ``Ĝ^+ e``, the estimate of agent 0's offset from its target (eq. 13:
        ``e = G x̄_0`` without errors). ``saturated`` is the saturation flag of the tick before
        this one (the supervisor's, as it stood when the step began), not of this step.
        ``max_margin`` is the largest lambda the links' sampling allows (the supervisor's).
        """


class FixedGains:
    """The paper's design: one set of gains, never changed."""

    wants_offset = False

    def __init__(self, gains: Gains) -> None:
        self._gains = gains

    @property
    def gains(self) -> Gains:
        """The one set of gains."""
        return self._gains

    @property
    def changes(self) -> int:
        """Always 0."""
        return 0

    @property
    def modes(self) -> dict[str, Gains]:
        """The one set of gains, ``coarse``."""
        return {'coarse': self._gains}

    @property
    def mode(self) -> str:
        """Always ``coarse``."""
        return 'coarse'

    def reset(self, clear_counters: bool = False) -> None:
        """Nothing to reset."""

    def restart_ladder(self, margin: float) -> bool:
        """Nothing to restart."""
        return False

    def resume(self) -> bool:
        """Nothing to resume."""
        return False

    def offset_jumped(self) -> None:
        """Nothing to disarm."""

    @property
    def sprinting(self) -> bool:
        """There are no sprint gains."""
        return False

    @property
    def below_tracking(self) -> bool:
        """There are no tracking gains."""
        return False

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool,
               noise: Callable[[float], float], max_margin: float = math.inf) -> bool:
        """Never changes the gains."""
        return False


class _Hold:
    """A condition's timer: how long it has held without interruption."""

    def __init__(self) -> None:
        self.since = math.nan

    def clear(self) -> None:
        """Forget the start (the next true condition starts the timer again)."""
        self.since = math.nan

    def held(self, t: float, condition: bool, duration: float) -> bool:
        """Whether ``condition`` has held for ``duration`` at ``t`` (restarts when it fails)."""
        if not condition:
            self.since = math.nan
            return False
        if math.isnan(self.since):
            self.since = t
        return t - self.since >= duration


class StationSchedule:
    """
    The paper's gains on the way in; on station, fine gains while calm, tracking gains while not.

    Three designs (docs/algorithm.md Sec. 10): ``coarse`` (the paper's, for the approach from
    afar), ``fine`` (slow: holds the station still against range noise) and ``track`` (fast:
    follows a formation that turns, stops or changes heading), and between ``track`` and
    ``fine`` a ladder of ``steps`` intermediate designs, geometric in lambda and lambda_0. One
    offset estimate drives every rule: ``Ĝ^+ e``, agent 0's offset from its target (eq. 13),
    low-passed slowly (``filter_time``) and fast (``manoeuvre_filter_time``).

    * coarse -> track: the slow offset has stayed below ``track_enter_radius`` for
      ``track_hold_time`` without saturation (with no tracking gains, the fine mode: coarse ->
      the first rung of ``fine_ladder`` below ``enter_radius`` for ``hold_time``, then one rung
      down each time it has stayed there another ``fine_ladder_time``, to ``fine``: a jump from
      the paper's gains to the slow ones would leave the approach's residual velocity error to a
      slow loop, a bump of several centimetres that takes tens of seconds to decay);
    * one rung down the ladder towards ``fine``: the slow offset has stayed inside half the
      drift limit (below) for ``calm_time`` times lambda_track / lambda of the rung times the
      manoeuvre memory (slower rungs wait longer, as their transients last longer): going down
      gradually lets the estimator error of each rung decay before the next, slower one, where
      a jump from fast to slow gains would leave the fast estimator's velocity noise to a slow
      loop;
    * back to ``track`` from any lower rung: a manoeuvre, the lag-compensated fast offset
      above ``manoeuvre_sigmas`` times its noise (predicted from the links' range noise, see
      :meth:`_manoeuvre`) and above ``manoeuvre_radius``;
    * ``sprint`` (faster than ``track``) for ``sprint_time`` after each manoeuvre detected on
      the tracking rung or below it (where the manoeuvre first sends the gains back to
      ``track``), on station and once calm: it shortens the transient of a stop, a start or
      a turn; then ``track`` again, whose calm rule waits until the sprint is over (the exit
      to ``coarse`` does not wait);
    * up the ladder when the slow offset has stayed above the drift limit for ``drift_time``
      (the limit: ``track_drift_radius`` or ``manoeuvre_sigmas`` times the slow offset's
      noise, whichever is larger; a bias the rung cannot hold, e.g. an arc's, lasts, a noise
      excursion of the slow filter does not);
    * track -> coarse above ``track_exit_radius``; from the lower rungs, above ``exit_radius``
      to ``track`` (to ``coarse`` without tracking gains).

    ``fine_enter_radius`` and ``fine_hold_time`` serve the fine mode without tracking gains (the
    second session's rule); with them the calm rule above replaces it.
    """

    wants_offset = True
    # How often the predicted noise of the offset estimate is re-evaluated (s).
    NOISE_PERIOD = 0.2
    # Time constant of the learnt variance of the fast offset (s), and its cap (times the
    # predicted one).
    NOISE_TIME = 20.0
    LEARNT_CAP = 2.0
    # Manoeuvre memory: each detection multiplies the calm times by MEMORY_GAIN (at most
    # MEMORY_MAX); the factor relaxes back to 1 with time constant MEMORY_TIME (s). A formation
    # that manoeuvres again and again (steps, stop-and-go, an arc) keeps the tracking gains; one
    # that has gone straight for a while gets the fine gains back quickly.
    MEMORY_GAIN = 4.0
    MEMORY_MAX = 64.0
    MEMORY_TIME = 90.0

    def __init__(self, coarse: Gains, fine: Gains | None, track: Gains | None,
                 enter_radius: float, exit_radius: float, hold_time: float,
                 filter_time: float, track_enter_radius: float = math.inf,
                 track_exit_radius: float = math.inf, track_hold_time: float = 0.0,
                 calm_time: float = 0.0, manoeuvre_filter_time: float = 0.2,
                 manoeuvre_sigmas: float = 4.0, manoeuvre_radius: float = 0.07,
                 ladder: Sequence[Gains] = (), drift_radius: float = math.inf,
                 fine_ladder: Sequence[Gains] = (), fine_ladder_time: float = 0.0,
                 noise_floor: float = 0.0, drift_time: float = 0.0,
                 sprint: Gains | None = None, sprint_time: float = 0.0) -> None:
        if fine is None and track is None:
            raise ValueError('a station schedule needs fine or tracking gains')
        if sprint is not None and (track is None or sprint.margin <= track.margin):
            raise ValueError('the sprint gains need tracking gains, and must be faster')
        self.coarse = coarse
        self.fine = fine
        self.track = track
        self.enter_radius = enter_radius
        self.exit_radius = exit_radius
        self.hold_time = hold_time
        self.filter_time = filter_time
        self.track_enter_radius = track_enter_radius
        self.track_exit_radius = track_exit_radius
        self.track_hold_time = track_hold_time
        self.calm_time = calm_time
        self.manoeuvre_filter_time = manoeuvre_filter_time
        self.manoeuvre_sigmas = manoeuvre_sigmas
        self.manoeuvre_radius = manoeuvre_radius
        self.drift_radius = drift_radius
        self.drift_time = drift_time
        self.fine_ladder_time = fine_ladder_time
        self.noise_floor = noise_floor
        self.sprint = sprint if sprint_time > 0.0 else None
        self.sprint_time = sprint_time
        # The station rungs from fast to slow: track, the ladder, fine (the fine mode: its
        # ladder from the paper's gains, then fine).
        if track is None:
            ladder = fine_ladder
        self._rungs: list[Gains] = [g for g in (track, *ladder, fine) if g is not None]
        self._modes = {'coarse': coarse, **({'track': track} if track is not None else {}),
                       **{f'ladder{i + 1}': g for i, g in enumerate(ladder)},
                       **({'fine': fine} if fine is not None else {}),
                       **({'sprint': self.sprint} if self.sprint is not None else {})}
        self._names = {id(g): name for name, g in self._modes.items()}
        self._changes = 0
        self.manoeuvres = 0
        self.sprints = 0
        self.reset()

    @property
    def gains(self) -> Gains:
        """The gains in use."""
        return self._gains

    @property
    def changes(self) -> int:
        """Changes of the gains."""
        return self._changes

    @property
    def modes(self) -> dict[str, Gains]:
        """``coarse`` (the paper's gains), ``track``, ``ladder1``..., ``fine``, ``sprint``."""
        return self._modes

    @property
    def mode(self) -> str:
        """The name of the gains in use."""
        return self._names[id(self._gains)]

    def reset(self, clear_counters: bool = False) -> None:
        """Back to the coarse gains, the filters empty; the counts survive unless asked."""
        if clear_counters:
            self._changes = 0
            self.manoeuvres = 0
            self.sprints = 0
        self._gains = self.coarse
        self._rung = -1
        self._offset = (math.nan, math.nan)
        self._fast = (0.0, 0.0)
        self._fast_ms = math.nan
        self._predicted = math.nan
        self._noise_at = -math.inf
        self._calm = _Hold()          # the rule being waited for on this rung
        self._drift = _Hold()         # the slow offset above the drift limit
        self._memory = 1.0
        self._top = 0
        self._sprint_end = math.nan   # while the sprint gains are in charge: when they end
        self._armed = False           # a sprint may start (calm since the way in, the last one)
        self._on_station = False      # below the tracking rung once since the way in
        self._t = -math.inf           # the time of the last update
        self._arm_after = -math.inf   # no arming before (a new shape)

    def _switch(self, rung: int) -> bool:
        self._sprint_end = math.nan
        self._rung = rung
        self._gains = self.coarse if rung < 0 else self._rungs[rung]
        self._calm.clear()
        self._changes += 1
        return True

    def restart_ladder(self, margin: float) -> bool:
        """
        Up to the slowest station rung with a lambda of at least ``margin`` (the paper's gains
        if there is none), from where the way down to the fine gains starts again; the filters
        are kept. Return whether the gains changed.
        """
        top = max((i for i, g in enumerate(self._rungs) if g.margin >= margin), default=-1)
        if self.track is not None:
            top = max(top, self._top)
        return self._switch(top) if self._rung > top else False

    def resume(self) -> bool:
        """
        After a stale or disabled spell: to the tracking rung, the filters restarted from the
        next offset; return whether the gains changed.

        Agent 0 stood while the formation went on, so the offset jumps by the formation's
        motion during the spell (1.5 m after 5 s at 0.3 m/s). That jump is the outage's, not a
        manoeuvre of the formation: counted as one (once per tick while the links' sampling
        bound climbs back, :meth:`update`) it multiplied the manoeuvre memory up to
        ``MEMORY_MAX``, and the fine gains came back only after a minute or more on the
        faster rungs (docs/algorithm.md Sec. 10.1). The tracking gains close the jump; the
        memory, the learnt noise and the counts are left as they were, and the way down
        starts again. The fine mode (no tracking gains) keeps its exit rule.
        """
        if self.track is None or self._rung < 0:
            return False
        self._offset = (math.nan, math.nan)
        self._drift.clear()
        self._calm.clear()
        self._armed = False
        if self._rung > self._top or self.sprinting:
            return self._switch(self._top)
        return False

    def offset_jumped(self) -> None:
        """
        A new shape (docs/algorithm.md Sec. 9.10): the offset jumps to the new place, which the
        detector takes for a manoeuvre as before (back to the tracking gains), but no sprint
        follows, and one in progress ends: S then looks for Ĝ among the new shape's
        candidates, which a sprint's hold would delay. The slow filter still holds the old
        place for a while, so the sprint is armed again only once the offset has been calm
        ``2 * filter_time`` after the jump or later.
        """
        self._armed = False
        self._arm_after = self._t + 2.0 * self.filter_time
        if self.sprinting:
            self._switch(self._top)

    @property
    def sprinting(self) -> bool:
        """Whether the sprint gains are in charge (after a manoeuvre, for ``sprint_time``)."""
        return not math.isnan(self._sprint_end)

    @property
    def below_tracking(self) -> bool:
        """
        On station below the (effective) tracking rung: where the acceleration member may take
        charge.
        """
        if self.track is None:
            return self._rung >= 0
        return self._rung > self._top

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool,
               noise: Callable[[float], float], max_margin: float = math.inf) -> bool:
        """Low-pass the offset estimate and apply the rules of the class docstring."""
        self._t = t
        ex, ey = offset
        if math.isnan(self._offset[0]):
            self._offset = (ex, ey)
            self._fast = (ex, ey)
        else:
            a = min(1.0, h / self.filter_time)
            ox, oy = self._offset
            self._offset = (ox + a * (ex - ox), oy + a * (ey - oy))
            a = min(1.0, h / self.manoeuvre_filter_time)
            fx, fy = self._fast
            self._fast = (fx + a * (ex - fx), fy + a * (ey - fy))
        distance = math.hypot(*self._offset)
        rung = self._rung
        last = len(self._rungs) - 1
        if self.track is not None:
            # The fastest rung the links' sampling allows plays the tracking rung (``max_margin``:
            # a link sampled every T s holds its range for T s, a lag the fast designs cannot
            # take; docs/algorithm.md Sec. 10.1).
            self._top = next((i for i, g in enumerate(self._rungs) if g.margin <= max_margin),
                             last)
            if 0 <= rung < self._top:
                return self._switch(self._top)
        top = self._top
        if rung < 0:
            if self.track is not None:
                if self._calm.held(t, distance <= self.track_enter_radius and not saturated,
                              self.track_hold_time):
                    self._armed = False     # the approach's offset is not a manoeuvre
                    self._on_station = False
                    return self._switch(top)
            elif self._calm.held(t, distance <= self.enter_radius and not saturated,
                            self.hold_time) and self._noisy(noise):
                return self._switch(0)
            return False
        if self.track is not None and rung == top:
            if distance > self.track_exit_radius:
                return self._switch(-1)
        elif distance > self.exit_radius:
            return self._switch(top if self.track is not None else -1)
        if self.track is None:
            # The fine mode: down its ladder when calm; nothing else to decide (or to pay).
            if rung < last and self._calm.held(t, distance <= self.enter_radius,
                                          self.fine_ladder_time) and self._noisy(noise):
                return self._switch(rung + 1)
            return False
        self._memory = 1.0 + (self._memory - 1.0) * math.exp(-h / self.MEMORY_TIME)
        if not t - self._noise_at < self.NOISE_PERIOD:
            self._noise_at = t
            self._predicted = noise(self.manoeuvre_filter_time)
        manoeuvre = self._manoeuvre(h)
        if rung > top:
            self._on_station = True         # below the tracking rung (also after a cap lifts)
        if self.sprinting:
            # The sprint runs its time (the tracking rung's rules wait), within the links' cap
            # and without saturating.
            if t >= self._sprint_end or saturated or not self._may_sprint(max_margin):
                return self._switch(top)
            return False
        if rung > top and manoeuvre:
            self.manoeuvres += 1
            self._memory = min(self._memory * self.MEMORY_GAIN, self.MEMORY_MAX)
            self._switch(top)               # one change of gains, to track or on to sprint
            if not saturated:
                self._sprint(t, max_margin)
            return True
        if rung == top and manoeuvre and not saturated and self._sprint(t, max_margin):
            self._changes += 1
            return True     # on the tracking rung: a sprint, not a new manoeuvre in memory
        # The slow offset's noise: the fast one's, averaged over filter_time instead of
        # manoeuvre_filter_time (white noise), times the same number of sigmas.
        fast_ms = self.noise
        fast_ms = 0.0 if math.isnan(fast_ms) else fast_ms
        drift = max(self.drift_radius, self.manoeuvre_sigmas * math.sqrt(
            fast_ms * self.manoeuvre_filter_time / self.filter_time))
        if distance <= 0.5 * drift:
            if t >= self._arm_after:
                self._armed = True
            if rung == last:
                self._on_station = True     # no rung below the tracking one: calm is station
        if self._drift.held(t, rung > top and distance > drift, self.drift_time):
            # A bias the slower rung cannot hold (an arc: a steady acceleration), once it has
            # lasted drift_time (a noise excursion of the slow filter does not last): up the
            # ladder, one rung per tick while the slow offset stays above the limit, which in
            # practice is straight back to the tracking gains (the slow filter needs about a
            # second to fall). Not a manoeuvre: the memory is left alone (a transient after
            # coming down would otherwise keep the fine gains away for minutes).
            return self._switch(rung - 1)
        if rung < last:
            wait = (self.calm_time * self._memory * self._rungs[0].margin
                    / self._rungs[rung].margin)
            if self._calm.held(t, distance <= 0.5 * drift, wait):
                return self._switch(rung + 1)
        return False

    def _may_sprint(self, max_margin: float) -> bool:
        """Sprint gains exist, the links' sampling allows them and the tracking rung in full."""
        return self.sprint is not None and self.sprint.margin <= max_margin and self._top == 0

    def _sprint(self, t: float, max_margin: float) -> bool:
        """
        From the tracking rung: the sprint gains until ``t + sprint_time``, if they may run
        (:meth:`_may_sprint`), the schedule has been on station (below the tracking rung)
        since the way in, and the slow offset has been calm (inside half the drift limit)
        since the way in, a resume or the last sprint; return whether they took charge. On
        the way in and after a resume the offset is the approach's or the outage's, not a
        manoeuvre (in a chain of followers, the neighbours of one still converging move too:
        sprints then cost config/six_robots.yaml's chain two of 24 follower runs); after a
        sprint, a wrong estimate Ĝ makes the error grow, and the sprint
        gains would drive the wrong way faster (one heading-step run: 0.71 m against 0.21 m
        without sprints). For the same reason a sprint ends (and none starts) when the command
        saturates: the sprint is for the transients of the linear design, and a wrong Ĝ at
        full speed is the saturation guard's case (docs/algorithm.md Sec. 9.6; one slow-arc
        run drove off to 3.7 m).

        A manoeuvre changes the formation's velocity; the peak and the length of the transient
        are set by how fast the estimate catches up. Faster gains for a short time shorten
        both; held longer, their noise carries the error over 10 cm again and again (fixed
        gains at lambda 5 on stop-and-go: RMS 6 cm against 10 cm at lambda 2.5, but up to 9.9 s
        to stay under 10 cm; docs/algorithm.md Sec. 10.1).
        """
        if (self.sprint is None or not self._armed or not self._on_station
                or self._rung != self._top or not self._may_sprint(max_margin)):
            return False
        self._armed = False
        self._gains = self.sprint
        self._sprint_end = t + self.sprint_time
        self._calm.clear()
        self.sprints += 1
        return True

    def _noisy(self, noise: Callable[[float], float]) -> bool:
        """
        Whether the slow offset has noise worth slower gains: its predicted standard deviation
        is at least ``noise_floor`` (or unknown). Slower gains trade bandwidth for noise; with
        (almost) noiseless ranges there is nothing to trade for, and the paper's gains converge
        faster (noise-adaptive bandwidth).
        """
        if self.noise_floor <= 0.0:
            return True
        variance = noise(self.filter_time)
        return math.isnan(variance) or variance >= self.noise_floor ** 2

    def _manoeuvre(self, h: float) -> bool:
        """
        Whether the fast offset has left its noise (see the class).

        Its noise is the larger of two figures: the measurement noise predicted from the range
        noise the gates measure, through the error model (eq. 13) and the fast filter; and the
        variance learnt from the fast offset about its running mean (which adds the station's
        own small motion), capped at :data:`LEARNT_CAP` times the prediction, so that a
        manoeuvre, a transient or a steady bias cannot raise the limit much. The fast filter
        lags a ramp by its time constant; the difference of the two filters measures the ramp's
        slope, and extrapolating by that lag gives the offset now.
        """
        fx, fy = self._fast
        predicted = self._predicted if not math.isnan(self._predicted) else 0.0
        if math.isnan(self._fast_ms):
            self._fast_ms = predicted
            self._fast_mean = (fx, fy)
            self._noise_samples = 0
        variance = self.noise
        limit = max(self.manoeuvre_radius ** 2, self.manoeuvre_sigmas ** 2 * variance)
        ox, oy = self._offset
        k = self.manoeuvre_filter_time / max(self.filter_time - self.manoeuvre_filter_time,
                                             1e-9)
        px, py = fx + k * (fx - ox), fy + k * (fy - oy)
        if px * px + py * py > limit * (1.0 + k) ** 2:
            return True
        if fx * fx + fy * fy <= limit:
            # A plain mean over the first samples, then forgetting over NOISE_TIME.
            self._noise_samples += 1
            rate = max(min(1.0, h / self.NOISE_TIME), 1.0 / self._noise_samples)
            mx, my = self._fast_mean
            mx += rate * (fx - mx)
            my += rate * (fy - my)
            self._fast_mean = (mx, my)
            self._fast_ms += rate * ((fx - mx) ** 2 + (fy - my) ** 2 - self._fast_ms)
        return False

    @property
    def noise(self) -> float:
        """The fast offset's noise variance in use (m^2; NaN before the station)."""
        if math.isnan(self._fast_ms):
            return self._predicted
        predicted = self._predicted if not math.isnan(self._predicted) else 0.0
        return max(predicted, min(self._fast_ms, self.LEARNT_CAP * predicted)
                   if predicted > 0.0 else self._fast_ms)


def _fixed(config: SupervisorConfig, n_e: int) -> FixedGains:
    h0 = 1.0 / config.control_rate
    return FixedGains(Gains(n_e, config.estimator_margin, config.convergence_rate, h0))


def _ladder(upper: Gains, lower: Gains, steps: int, n_e: int, h0: float) -> list[Gains]:
    """``steps`` designs between ``upper`` and ``lower``, geometric in lambda and lambda_0."""
    out = []
    for i in range(1, steps + 1):
        x = i / (steps + 1)
        out.append(Gains(n_e, upper.margin * (lower.margin / upper.margin) ** x,
                         upper.rate * (lower.rate / upper.rate) ** x, h0))
    return out


# The tracking design's lambda times the base's lag stays at most this: its poles at
# 1.5 lambda (Sec. 3.2) then stay under 0.75 / base_time_constant.
# The same bound holds for the slowest link's sample period T: the station schedule uses no
# rung faster than TRACK_LAG_PRODUCT / T (a held range is a lag; measured with a 1 Hz link,
# where 0.6 / T, the next rung up, did not converge).
TRACK_LAG_PRODUCT = 0.5


def track_margin(config: SupervisorConfig) -> float:
    """
    The tracking design's lambda: ``track_estimator_margin``, within what the base can follow
    (docs/algorithm.md Sec. 11). At most ``unicycle_track_margin`` on a unicycle that steers a
    point ahead of its tag (a tag within ``unicycle_lever`` of the axle): that heading tracking
    follows a direction at a rate of about |u_0| / lever, and faster tracking gains turn its lag
    into a limit cycle of tens of centimetres. At most :data:`TRACK_LAG_PRODUCT` /
    ``base_time_constant`` on a base that lags: faster gains meet the lag (and an acceleration
    limit) in the same way. Measured in docs/benchmarks.md Sec. 8. 0 (no tracking mode: the
    fine mode alone) when that leaves no design faster than the fine gains and with a lambda
    above the tracking lambda_0 (a lag of seconds).
    """
    margin = config.track_estimator_margin
    if margin <= 0.0:
        return 0.0
    margin = min(margin, _base_cap(config))
    if margin <= max(config.fine_estimator_margin, config.track_convergence_rate):
        return 0.0
    return margin


def _base_cap(config: SupervisorConfig) -> float:
    """The fastest lambda the base can follow (:func:`track_margin`); inf if it has no cap."""
    cap = math.inf
    if config.base_type == 'unicycle' and abs(config.tag_offset[0]) < config.unicycle_lever:
        cap = min(cap, config.unicycle_track_margin)
    if config.base_time_constant > 0.0:
        cap = min(cap, TRACK_LAG_PRODUCT / config.base_time_constant)
    return cap


def sprint_margin(config: SupervisorConfig) -> float:
    """
    The sprint design's lambda: ``sprint_estimator_margin`` within the base's cap of
    :func:`track_margin`; 0 (no sprint) without tracking gains, with ``sprint_time`` 0, or when
    the cap leaves it no faster than the tracking gains (a base that cannot follow those
    cannot follow faster ones).
    """
    track = track_margin(config)
    if track <= 0.0 or config.sprint_estimator_margin <= 0.0 or config.sprint_time <= 0.0:
        return 0.0
    margin = min(config.sprint_estimator_margin, _base_cap(config))
    return margin if margin > track else 0.0


def _station(config: SupervisorConfig, n_e: int) -> StationSchedule:
    h0 = 1.0 / config.control_rate
    coarse = Gains(n_e, config.estimator_margin, config.convergence_rate, h0)
    fine = (Gains(n_e, config.fine_estimator_margin, config.fine_convergence_rate, h0)
            if config.fine_estimator_margin > 0.0 else None)
    margin = track_margin(config)
    track = (Gains(n_e, margin, config.track_convergence_rate, h0)
             if margin > 0.0 else None)
    sprint = sprint_margin(config)
    sprint_gains = (Gains(n_e, sprint, config.track_convergence_rate, h0)
                    if sprint > 0.0 else None)
    ladder: list[Gains] = []
    if fine is not None and track is not None:
        ladder = _ladder(track, fine, config.track_ladder_steps, n_e, h0)
    fine_ladder: list[Gains] = []
    if fine is not None and track is None:
        fine_ladder = _ladder(coarse, fine, config.fine_ladder_steps, n_e, h0)
    return StationSchedule(
        coarse, fine, track,
        config.fine_enter_radius, config.fine_exit_radius, config.fine_hold_time,
        config.fine_filter_time, config.track_enter_radius, config.track_exit_radius,
        config.track_hold_time, config.track_calm_time, config.manoeuvre_filter_time,
        config.manoeuvre_sigmas, config.manoeuvre_radius, ladder, config.track_drift_radius,
        fine_ladder, config.fine_ladder_time, config.fine_noise_floor, config.track_drift_time,
        sprint_gains, config.sprint_time)


# Gain schedules by name: each builds itself from a configuration and the dimension of e.
SCHEDULES: dict[str, Callable[[SupervisorConfig, int], GainSchedule]] = {
    'fixed': _fixed,
    'fine_mode': _station,
    'station': _station,
}


def schedule_name(config: SupervisorConfig) -> str:
    """
    The schedule a configuration asks for.

    ``station`` with tracking gains (``track_estimator_margin`` > 0, and a base that can follow
    them: :func:`track_margin`), ``fine_mode`` with fine gains only, ``fixed`` with neither (the
    paper).
    """
    if track_margin(config) > 0.0:
        return 'station'
    return 'fine_mode' if config.fine_estimator_margin > 0.0 else 'fixed'


def schedule_for(config: SupervisorConfig, n_e: int) -> GainSchedule:
    """Build the gain schedule ``config`` asks for (:func:`schedule_name`)."""
    return SCHEDULES[schedule_name(config)](config, n_e)
