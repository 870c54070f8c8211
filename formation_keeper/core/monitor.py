r"""
The monitor M (eqs. 28-29).

.. math::

    \dot W = -2 \lambda_0 W + \phi \phi^T, \quad \phi = [Z_1 b - e; Z_2 b], \quad
    \mu_P = \operatorname{tr}([I\ P] W [I\ P]^T)
          = \int e^{-2 \lambda_0 (t-s)} \|ê_P - e\|^2 ds.

Only the blocks ``W_12`` and ``W_22`` move the minimiser; ``tr W_11`` is a common offset, kept for
reporting the monitoring signal itself.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.linear import B
from formation_keeper.core.parameter_set import objective

FloatArray = NDArray[np.float64]


class Monitor:
    """Holds ``W`` ((n_e + 2) x (n_e + 2), symmetric) and evaluates ``mu_P``."""

    def __init__(self, n_e: int, lambda0: float) -> None:
        self.n_e = n_e
        self.lambda0 = lambda0
        self.w = np.zeros((n_e + 2, n_e + 2))

    def phi(self, z1: FloatArray, z2: FloatArray, e: FloatArray) -> FloatArray:
        """``phi`` of eq. 28."""
        return np.concatenate([z1 @ B - e, z2 @ B])

    def derivative(self, w: FloatArray, phi: FloatArray) -> FloatArray:
        """Right-hand side of eq. 28."""
        return -2.0 * self.lambda0 * w + np.outer(phi, phi)

    def blocks(self, w: FloatArray | None = None) -> tuple[FloatArray, FloatArray, float]:
        """``(W_12, W_22, tr W_11)`` of ``w`` (default: the current ``W``)."""
        w = self.w if w is None else w
        m = self.n_e
        return w[:m, m:], w[m:, m:], float(np.trace(w[:m, :m]))

    def signal(self, p: FloatArray, w: FloatArray | None = None) -> float:
        """``mu_P = M(W, P)`` of eq. 29."""
        w12, w22, tr11 = self.blocks(w)
        return tr11 + objective(w12, w22, p)
