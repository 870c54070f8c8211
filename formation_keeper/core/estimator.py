r"""
The multi-estimator E (eqs. 25-26).

States ``Z_1`` (n_e x 2) and ``Z_2`` (2 x 2) obey

.. math::

    \dot Z_1 = Z_1 A + e f, \qquad \dot Z_2 = Z_2 A + u c,

with ``A = A_0 - b f`` of stability margin lambda, and the readout for a candidate ``P`` is
``ê_P = (Z_1 + P Z_2) b``. The input is ``u`` (the rate of agent 0's velocity command), not the
formation velocity ``v``: the available text misprints it as ``v``, which would make the
estimator depend on the unknown velocity. ``P`` appears only in the readout, so one estimator
serves every candidate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.linear import A0, B, C, matrix_of

FloatArray = NDArray[np.float64]


class MultiEstimator:
    """The 8 (n = 3) or 2 n_e + 4 states of E, and their linear dynamics."""

    def __init__(self, n_e: int, f: FloatArray) -> None:
        self.n_e = n_e
        self.f = np.asarray(f, dtype=float)
        self.a = A0 - np.outer(B, self.f)
        self.z1 = np.zeros((n_e, 2))
        self.z2 = np.zeros((2, 2))

    @property
    def dim(self) -> int:
        """Number of states (``2 n_e + 4``)."""
        return 2 * self.n_e + 4

    def split(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Split a stacked state vec(Z_1, Z_2) (row-major) into ``(Z_1, Z_2)``."""
        m = self.n_e
        return z[:2 * m].reshape(m, 2), z[2 * m:2 * m + 4].reshape(2, 2)

    def stack(self) -> FloatArray:
        """Stacked state vec(Z_1, Z_2)."""
        return np.concatenate([self.z1.ravel(), self.z2.ravel()])

    def derivative(self, z1: FloatArray, z2: FloatArray, e: FloatArray,
                   u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Right-hand sides of eqs. 25 and 26."""
        return z1 @ self.a + np.outer(e, self.f), z2 @ self.a + np.outer(u, C)

    def readout(self, p: FloatArray) -> FloatArray:
        """``ê_P = (Z_1 + P Z_2) b``: the estimate of ``e`` under the hypothesis ``G = P``."""
        return (self.z1 + p @ self.z2) @ B

    def matrices(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """
        Return ``(F, B_e, B_u)`` with ``d vec(Z)/dt = F vec(Z) + B_e e + B_u u``.
        """
        m = self.n_e
        zero_e, zero_u = np.zeros(m), np.zeros(2)
        f_mat = matrix_of(lambda z: np.concatenate(
            [a.ravel() for a in self.derivative(*self.split(z), zero_e, zero_u)]), self.dim)
        b_e = matrix_of(lambda e: np.concatenate(
            [a.ravel() for a in self.derivative(*self.split(np.zeros(self.dim)), e, zero_u)]),
            m)
        b_u = matrix_of(lambda u: np.concatenate(
            [a.ravel() for a in self.derivative(*self.split(np.zeros(self.dim)), zero_e, u)]),
            2)
        return f_mat, b_e, b_u
