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

from formation_keeper.core.linear import A0, B, C

FloatArray = NDArray[np.float64]


class MultiEstimator:
    """
    The dynamics and readout of E, for ``n_e`` error components.

    It holds no state: the supervisor keeps ``(Z_1, Z_2)`` with the rest of the 17 ODEs and
    integrates them exactly; the generator of that integration is assembled from
    :meth:`derivative` (:mod:`formation_keeper.core.discretisation`).
    """

    def __init__(self, n_e: int, f: FloatArray) -> None:
        self.n_e = n_e
        self.f = np.asarray(f, dtype=float)
        self.a = A0 - np.outer(B, self.f)

    def derivative(self, z1: FloatArray, z2: FloatArray, e: FloatArray,
                   u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Right-hand sides of eqs. 25 and 26."""
        return z1 @ self.a + np.outer(e, self.f), z2 @ self.a + np.outer(u, C)

    @staticmethod
    def match_readout(z1: FloatArray, e: FloatArray) -> None:
        """
        Set ``Z_1`` in place so that ``Z_1 b = e`` (the readout of eq. 25 equals the error).

        Used at the start and after an outage (docs/algorithm.md Secs. 9.7-9.8): it changes ``Z_1``
        only along ``b``, so ``R = Z_1 + G Z_2 - Q`` loses the part that ``e`` already tells.
        """
        z1 += np.outer(e - z1 @ B, B) / float(B @ B)

    @staticmethod
    def shift_readout(z1: FloatArray, delta: FloatArray) -> None:
        """Shift ``Z_1 b`` by ``delta`` in place, changing ``Z_1`` only along ``b``."""
        z1 += np.outer(delta, B) / float(B @ B)

    @staticmethod
    def readout(z1: FloatArray, z2: FloatArray, p: FloatArray) -> FloatArray:
        """``ê_P = (Z_1 + P Z_2) b``: the estimate of ``e`` under the hypothesis ``G = P``."""
        return (z1 + p @ z2) @ B
