r"""
The certainty-equivalence multi-controller C (eq. 27) and the integrator of eq. 11.

.. math::

    u = \hat G^{+} (Z_1 + \hat G Z_2) k = \hat G^{+} Z_1 k + Z_2 k, \qquad \dot u_0 = u,

where ``Ĝ^+`` is the inverse (n = 2, 3) or left inverse (n >= 4) of the current estimate. With
``Ĝ = G`` and a converged estimator this gives ``Q̇ = Q (A_0 + k c)`` (docs/algorithm.md Sec. 3).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class CertaintyEquivalenceController:
    """Maps the estimator state to the command rate ``u`` for the current estimate ``Ĝ``."""

    def __init__(self, k: FloatArray) -> None:
        self.k = np.asarray(k, dtype=float)

    def rate(self, g_hat: FloatArray, z1: FloatArray, z2: FloatArray) -> FloatArray:
        """``u`` of eq. 27, as the paper writes it."""
        return np.linalg.pinv(g_hat) @ ((z1 + g_hat @ z2) @ self.k)

    def row_rate(self, w: FloatArray, z2: FloatArray) -> FloatArray:
        """
        ``u`` of eq. 27 in terms of ``W = Ĝ^+ Z_1``: ``u = (W + Z_2) k``.

        ``Ĝ^+ Ĝ = I`` (``Ĝ`` has full column rank), so ``Ĝ^+ (Z_1 + Ĝ Z_2) k = (W + Z_2) k``:
        ``Ĝ`` enters only through ``W``, which is what lets one row system serve every
        estimate (docs/algorithm.md Sec. 9.2). ``w`` and ``z2`` may be single rows.
        """
        return (w + z2) @ self.k
