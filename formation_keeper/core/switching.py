"""
The dwell-time switching logic S (docs/algorithm.md Sec. 3.6; Morse's standard logic, the flow
chart being missing from the available text).

``tau`` runs at rate one. When it reaches ``tau_D - tau_C`` the monitor matrix is sampled,
``X := W``, and ``P_X = argmin_{P in P} M(X, P)`` is computed. When ``tau`` reaches ``tau_D``:
if ``M(X, P_X) < M(X, Ĝ)`` then ``Ĝ := P_X`` and ``tau := 0``, else ``tau := tau_D - tau_C`` and
the logic samples again. Switches are therefore at least ``tau_D`` apart.

The logic owns the estimate: ``g_hat`` and its (left) inverse ``g_pinv``, which C (eq. 27) and
the gain schedule use, refreshed at each switch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.parameter_set import objective, ParameterSet

FloatArray = NDArray[np.float64]


@dataclass
class SwitchEvent:
    """A decision of the logic: whether it switched, and the two signals compared."""

    switched: bool
    candidate_signal: float
    current_signal: float


class DwellTimeSwitching:
    """State ``(tau, Ĝ, X, P_X)`` of S and its advance in sampled time; ``Ĝ^+`` with ``Ĝ``."""

    def __init__(self, pset: ParameterSet, dwell_time: float, computation_time: float,
                 hysteresis: float = 0.0) -> None:
        self.pset = pset
        self.dwell_time = dwell_time
        self.computation_time = computation_time
        self.hysteresis = hysteresis
        self.g_hat = pset.nominal.copy()
        self.g_pinv = np.linalg.pinv(self.g_hat)
        self.tau = 0.0
        self._pending: tuple[FloatArray, float, float] | None = None
        self.switches = 0
        self.decisions = 0

    def idle(self, dt: float) -> bool:
        """
        Advance ``tau`` by ``dt`` and return True if that tick neither samples nor decides.

        Returns False, with ``tau`` unchanged, when :meth:`advance` must run instead (it needs
        the monitor blocks, which then are worth extracting).
        """
        tau = self.tau + dt
        if self._pending is None and tau < self.dwell_time - self.computation_time - 1e-12:
            self.tau = tau
            return True
        return False

    def hold(self, dt: float) -> None:
        """
        Hold Ĝ for ``dt``: no sample, no decision (a sprint of the station schedule,
        docs/algorithm.md Sec. 10.1). A sample taken before the hold is dropped and ``tau``
        runs on: at its first tick after the hold S samples and decides at once (the decision
        does not wait ``tau_C``: measured on 40 runs each, waiting it cost three of the
        heading-step runs that meet every bound, and won one of stop-and-go).
        """
        self._pending = None
        self.tau += dt

    def advance(self, dt: float, w12: FloatArray, w22: FloatArray,
                tr11: float) -> SwitchEvent | None:
        """
        Advance ``tau`` by ``dt`` with the current monitor blocks; return a decision if one fell.

        Sampling happens at the first tick with ``tau >= tau_D - tau_C``, the decision at the
        first tick with ``tau >= tau_D`` (with ``tau_C = 0``, both at once).
        """
        self.tau += dt
        event = None
        if self._pending is None and self.tau >= self.dwell_time - self.computation_time - 1e-12:
            p_x, val = self.pset.argmin(w12, w22)
            current = objective(w12, w22, self.g_hat)
            self._pending = (p_x, tr11 + val, tr11 + current)
        if self._pending is not None and self.tau >= self.dwell_time - 1e-12:
            p_x, cand, cur = self._pending
            self._pending = None
            self.decisions += 1
            if cand < (1.0 - self.hysteresis) * cur:
                self.g_hat = p_x
                self.g_pinv = np.linalg.pinv(p_x)
                self.tau = 0.0
                self.switches += 1
                event = SwitchEvent(True, cand, cur)
            else:
                self.tau = self.dwell_time - self.computation_time
                event = SwitchEvent(False, cand, cur)
        return event

    def reset(self) -> None:
        """Return to the nominal estimate with the dwell timer at zero."""
        self.g_hat = self.pset.nominal.copy()
        self.g_pinv = np.linalg.pinv(self.g_hat)
        self.tau = 0.0
        self._pending = None

