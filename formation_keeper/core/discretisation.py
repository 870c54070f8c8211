"""
The exact discretisation of E, C and the integrator: one 6-state row system for every Ĝ.

Between two control ticks the error ``e`` is held (zero-order hold) and ``Ĝ`` is fixed, so the
estimator (eqs. 25-26), the controller (eq. 27) and the integrator (eq. 11) form a linear
system. ``Ĝ`` enters it only as a left factor (:meth:`CertaintyEquivalenceController.row_rate
<formation_keeper.core.controller.CertaintyEquivalenceController.row_rate>`): the rows of
``W = Ĝ^+ Z_1`` obey the same equation as the rows of ``Z_1``, and then
``Z_2' = Z_2 (A + k c) + W k c`` and ``u_0' = (W + Z_2) k``. So the row

    ``x = [w (1 x 2), eps, z_2 (1 x 2), u_0]``  (:data:`ROW_Z1`, :data:`ROW_E`, :data:`ROW_Z2`,
    :data:`ROW_U0`)

obeys ``x' = x M`` with one 6 x 6 generator ``M`` for every ``Ĝ``: :func:`row_generator`
assembles it from E's :meth:`~formation_keeper.core.estimator.MultiEstimator.derivative` and
C's :meth:`~formation_keeper.core.controller.CertaintyEquivalenceController.row_rate`, by
applying them to the basis rows. A row of ``Z_1`` with its ``e_i`` uses the first three
columns; the two rows of ``[Ĝ^+ Z_1 | Ĝ^+ e]`` with ``Z_2`` and ``u_0`` use all six. The
transition ``T(h) = exp(M h)`` is cached per step length, so a switch of ``Ĝ`` costs nothing
(docs/algorithm.md Secs. 9.2-9.3).

When the speed limit binds, ``Z_2`` is driven by the rate actually applied, ``ubar``
(docs/algorithm.md Sec. 9.5): the saturated row system ``[z_2, ubar]`` with
``z_2' = z_2 A + ubar c`` (:func:`saturated_generator`).

:class:`Gains` is one set of design constants (lambda, lambda_0) with its E, C and cached
transitions; the gain schedule (:mod:`formation_keeper.core.schedule`) chooses among them.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from formation_keeper.core.controller import CertaintyEquivalenceController
from formation_keeper.core.estimator import MultiEstimator
from formation_keeper.core.linear import B, double_pole_gains

FloatArray = NDArray[np.float64]

# Poles of estimator and controller relative to lambda (docs/algorithm.md Sec. 8: double poles
# at -1.5 lambda give stability margin lambda with room to spare).
POLE_FACTOR = 1.5
# Discretisations kept per set of gains (distinct step lengths, e.g. timer jitter).
CACHE_SIZE = 32
# Steps within this of the nominal period (in units of 1 / ||M||) use a Taylor correction of
# the nominal transition instead of a new matrix exponential (see Gains.transition).
TAYLOR_RADIUS = 0.1
TAYLOR_TERMS = 12

# The row state of the fused system: a row of Ĝ^+ Z_1 (or of Z_1), the held row of Ĝ^+ e (or
# e_i), a row of Z_2, a component of u_0.
ROW_Z1 = slice(0, 2)
ROW_E = 2
ROW_Z1_E = slice(0, 3)  # [z_1, e]: the part a row of Z_1 with its e_i fills
ROW_Z2 = slice(3, 5)
ROW_U0 = 5
ROW_DIM = 6
# The saturated row system: a row of Z_2 and a component of the applied rate ubar.
SAT_Z2 = slice(0, 2)
SAT_UBAR = 2
SAT_DIM = 3
# Columns of RowTransition.step: x(h) (the first ROW_DIM), then phi (eq. 28) at 0, h/2, h of a
# row of Z_1 with its e_i (Z_1 b - e), then of a controller row (Z_2 b).
STEP_PHI_Z1 = slice(ROW_DIM, ROW_DIM + 3)
STEP_PHI_Z2 = slice(ROW_DIM + 3, ROW_DIM + 6)
# Columns of RowTransition.sat_step: z_2(h), then phi = z_2 b at h/2 and h.
SAT_STEP_Z2 = slice(0, 2)
SAT_STEP_PHI = slice(2, 4)


def row_derivative(estimator: MultiEstimator, controller: CertaintyEquivalenceController,
                   x: FloatArray) -> FloatArray:
    """``x'`` of one row ``x = [w, eps, z_2, u_0]`` (eqs. 25-27 and 11 in row form)."""
    w, eps, z2 = x[ROW_Z1], x[ROW_E], x[ROW_Z2]
    u = controller.row_rate(w, z2)                            # eq. 27
    dw, dz2 = estimator.derivative(w[None, :], z2[None, :], np.array([eps]),
                                   np.array([u]))           # eqs. 25-26
    out = np.zeros(ROW_DIM)
    out[ROW_Z1] = dw[0]
    out[ROW_Z2] = dz2[0]
    out[ROW_U0] = u                                               # eq. 11
    return out


def saturated_derivative(estimator: MultiEstimator, x: FloatArray) -> FloatArray:
    """``x'`` of one saturated row ``x = [z_2, ubar]``: eq. 26 driven by the applied rate."""
    _, dz2 = estimator.derivative(np.zeros((1, 2)), x[SAT_Z2][None, :], np.zeros(1),
                                  np.array([x[SAT_UBAR]]))
    out = np.zeros(SAT_DIM)
    out[SAT_Z2] = dz2[0]
    return out


def _generator(derivative: Callable[[FloatArray], FloatArray], dim: int) -> FloatArray:
    """The matrix ``M`` of a linear row map ``x' = x M``: its rows are the basis images."""
    return np.array([derivative(row) for row in np.eye(dim)])


def row_generator(estimator: MultiEstimator,
                  controller: CertaintyEquivalenceController) -> FloatArray:
    """The 6 x 6 generator ``M`` of the row system (row convention ``x' = x M``)."""
    return _generator(lambda x: row_derivative(estimator, controller, x), ROW_DIM)


def saturated_generator(estimator: MultiEstimator) -> FloatArray:
    """The 3 x 3 generator of the saturated row system ``[z_2, ubar]``."""
    return _generator(lambda x: saturated_derivative(estimator, x), SAT_DIM)


def phi_selectors() -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Columns ``s`` with ``x s = phi`` (eq. 28) for a row of ``Z_1``, a controller row, a
    saturated row.

    A row of ``Z_1`` with its ``e_i`` gives ``z_1 b - e_i``; a controller row and a saturated
    row give ``z_2 b`` (:meth:`Monitor.phi <formation_keeper.core.monitor.Monitor.phi>`).
    """
    s_z1 = np.zeros(ROW_DIM)
    s_z1[ROW_Z1] = B
    s_z1[ROW_E] = -1.0
    s_z2 = np.zeros(ROW_DIM)
    s_z2[ROW_Z2] = B
    s_sat = np.zeros(SAT_DIM)
    s_sat[SAT_Z2] = B
    return s_z1, s_z2, s_sat


def expm_taylor(mat: FloatArray, t: float) -> FloatArray:
    """``exp(mat t)`` by its Taylor series; for ``||mat t|| <= TAYLOR_RADIUS`` only."""
    term = np.eye(mat.shape[0])
    out = term.copy()
    scaled = mat * t
    for i in range(1, TAYLOR_TERMS):
        term = term @ scaled / i
        out += term
    return out


@dataclass
class RowTransition:
    """Transition matrices of the row systems over one step ``h``."""

    step: FloatArray       # [T(h) | phi_z1 at 0, h/2, h | phi_z2 at 0, h/2, h], 6 x 12
    half: FloatArray       # T(h/2), 6 x 6, row convention x(t) = x(0) T(t)
    sat_half: FloatArray   # S(h/2) of the saturated row system [z_2, ubar], 3 x 3
    sat_step: FloatArray   # [z_2 columns of S(h) | phi columns at h/2, h], 3 x 4


class Gains:
    """
    One set of design constants and everything derived from it: E, C, generators, transitions.

    ``margin`` is lambda (eqs. 25-27: f and k with double poles at ``-POLE_FACTOR lambda``),
    ``rate`` is the lambda_0 of this design (the monitor's forgetting while these gains are in
    use, eq. 28; the monitor holds the one in use), ``h0`` the nominal control period.
    """

    def __init__(self, n_e: int, margin: float, rate: float, h0: float) -> None:
        self.margin = margin
        self.rate = rate
        f, k = double_pole_gains(POLE_FACTOR * margin)
        self.estimator = MultiEstimator(n_e, f)
        self.controller = CertaintyEquivalenceController(k)
        self.mats = (row_generator(self.estimator, self.controller),
                     saturated_generator(self.estimator))
        self.mat_norm = max(float(np.linalg.norm(m, 2)) for m in self.mats)
        self._selectors = phi_selectors()
        self.h0 = h0
        self.nominal: RowTransition | None = None
        self.cache: OrderedDict[float, RowTransition] = OrderedDict()

    def transition(self, h: float) -> RowTransition:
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
            tr = self._make(h, base.half @ expm_taylor(mat, delta),
                            base.sat_half @ expm_taylor(sat, delta))
        else:
            tr = self._make(h, expm(mat * (0.5 * h)), expm(sat * (0.5 * h)))
        if h == self.h0:
            self.nominal = tr
            return tr
        self.cache[h] = tr
        if len(self.cache) > CACHE_SIZE:
            self.cache.popitem(last=False)
        return tr

    def _make(self, h: float, half: FloatArray, sat_half: FloatArray) -> RowTransition:
        full = half @ half
        # The monitor's phi (eq. 28) at 0, h/2 and h is linear in the row state, and its
        # columns follow T(h): one product gives x(h) and phi at the three Simpson nodes.
        s_z1, s_z2, s_sat = self._selectors
        nodes = (np.eye(ROW_DIM), half, full)
        phi_z1 = np.column_stack([m @ s_z1 for m in nodes])
        phi_z2 = np.column_stack([m @ s_z2 for m in nodes])
        sat_full = sat_half @ sat_half
        sat_step = np.column_stack([sat_full[:, SAT_Z2], sat_half @ s_sat, sat_full @ s_sat])
        return RowTransition(np.hstack([full, phi_z1, phi_z2]), half, sat_half, sat_step)
