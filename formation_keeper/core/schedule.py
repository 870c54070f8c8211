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
* ``fine_mode`` — the fine mode: slower gains near the target, the paper's far from it.
"""

from __future__ import annotations

import math
from typing import Callable, Protocol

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

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool) -> bool:
        """
        Advance by one step ``h`` ending at ``t``; return whether the gains changed.

        ``offset`` is ``Ĝ^+ e``, the estimate of agent 0's offset from its target (eq. 13:
        ``e = G x̄_0`` without errors). ``saturated`` is the saturation flag of the tick before
        this one (the supervisor's, as it stood when the step began), not of this step.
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

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool) -> bool:
        """Never changes the gains."""
        return False


class FineModeSchedule:
    """
    The fine mode: ``fine`` gains once agent 0 holds its station, ``coarse`` ones otherwise.

    The bandwidth that brings agent 0 quickly from far away (lambda, eqs. 25-27) also lets range
    noise through once it is there. The offset estimate ``Ĝ^+ e``, low-passed with time
    constant ``filter_time``, switches to the fine gains once it has stayed below
    ``enter_radius`` for ``hold_time`` without saturation, and back to the coarse ones as soon
    as it exceeds ``exit_radius`` (a manoeuvre of the formation, a wrong estimate).
    """

    wants_offset = True

    def __init__(self, coarse: Gains, fine: Gains, enter_radius: float, exit_radius: float,
                 hold_time: float, filter_time: float) -> None:
        self.coarse = coarse
        self.fine = fine
        self.enter_radius = enter_radius
        self.exit_radius = exit_radius
        self.hold_time = hold_time
        self.filter_time = filter_time
        self._changes = 0
        self.reset()

    @property
    def gains(self) -> Gains:
        """The gains in use."""
        return self._gains

    @property
    def changes(self) -> int:
        """Entries into and exits from the fine mode."""
        return self._changes

    @property
    def modes(self) -> dict[str, Gains]:
        """``coarse`` (the paper's gains) and ``fine``."""
        return {'coarse': self.coarse, 'fine': self.fine}

    @property
    def mode(self) -> str:
        """``fine`` while the fine gains are in use, else ``coarse``."""
        return 'fine' if self._gains is self.fine else 'coarse'

    def reset(self, clear_counters: bool = False) -> None:
        """Back to the coarse gains, the filter empty; the change count survives unless asked."""
        if clear_counters:
            self._changes = 0
        self._gains = self.coarse
        self._offset = (math.nan, math.nan)
        self._near_since = math.nan

    def update(self, t: float, h: float, offset: tuple[float, float], saturated: bool) -> bool:
        """Low-pass the offset estimate and apply the enter/exit rule (see the class)."""
        ex, ey = offset
        if math.isnan(self._offset[0]):
            self._offset = (ex, ey)
        else:
            a = min(1.0, h / self.filter_time)
            ox, oy = self._offset
            self._offset = (ox + a * (ex - ox), oy + a * (ey - oy))
        distance = math.hypot(*self._offset)
        if self._gains is self.coarse:
            if distance > self.enter_radius or saturated:
                self._near_since = math.nan
            elif math.isnan(self._near_since):
                self._near_since = t
            elif t - self._near_since >= self.hold_time:
                self._gains = self.fine
                self._changes += 1
                return True
        elif distance > self.exit_radius:
            self._gains = self.coarse
            self._near_since = math.nan
            self._changes += 1
            return True
        return False


def _fixed(config: SupervisorConfig, n_e: int) -> FixedGains:
    h0 = 1.0 / config.control_rate
    return FixedGains(Gains(n_e, config.estimator_margin, config.convergence_rate, h0))


def _fine_mode(config: SupervisorConfig, n_e: int) -> FineModeSchedule:
    h0 = 1.0 / config.control_rate
    return FineModeSchedule(
        Gains(n_e, config.estimator_margin, config.convergence_rate, h0),
        Gains(n_e, config.fine_estimator_margin, config.fine_convergence_rate, h0),
        config.fine_enter_radius, config.fine_exit_radius, config.fine_hold_time,
        config.fine_filter_time)


# Gain schedules by name: each builds itself from a configuration and the dimension of e.
SCHEDULES: dict[str, Callable[[SupervisorConfig, int], GainSchedule]] = {
    'fixed': _fixed,
    'fine_mode': _fine_mode,
}


def schedule_name(config: SupervisorConfig) -> str:
    """The schedule a configuration asks for: ``fine_mode`` when it has fine gains."""
    return 'fine_mode' if config.fine_estimator_margin > 0.0 else 'fixed'


def schedule_for(config: SupervisorConfig, n_e: int) -> GainSchedule:
    """Build the gain schedule ``config`` asks for (:func:`schedule_name`)."""
    return SCHEDULES[schedule_name(config)](config, n_e)
