r"""
The monitor M (eqs. 28-29).

.. math::

    \dot W = -2 \lambda_0 W + \phi \phi^T, \quad \phi = [Z_1 b - e; Z_2 b], \quad
    \mu_P = \operatorname{tr}([I\ P] W [I\ P]^T)
          = \int e^{-2 \lambda_0 (t-s)} \|ê_P - e\|^2 ds.

Only the blocks ``W_12`` and ``W_22`` move the minimiser; ``tr W_11`` is a common offset, kept for
reporting the monitoring signal itself.

In sampled time (docs/algorithm.md Sec. 9.4) ``W`` is advanced over a step ``h`` by Simpson's rule
on the exact trajectory of ``phi``, with the forgetting folded into the weights:

.. math::

    W(h) = e^{-2 \lambda_0 h} W(0) + \frac{h}{6} \left( e^{-2 \lambda_0 h} \phi_0 \phi_0^T
           + 4 e^{-\lambda_0 h} \phi_{h/2} \phi_{h/2}^T + \phi_h \phi_h^T \right),

an error of O(h^5) per step (:func:`quadrature`, :meth:`Monitor.accumulate`). The monitor owns
``W``, its forgetting rate ``lambda_0`` (which a gain schedule may change,
:mod:`formation_keeper.core.schedule`) and the weights, cached per step length.
"""

from __future__ import annotations

from collections import OrderedDict
import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.linear import B
from formation_keeper.core.parameter_set import objective

FloatArray = NDArray[np.float64]

# Step lengths whose Simpson weights are kept (timer jitter makes many distinct steps).
QUADRATURE_CACHE_SIZE = 32


def quadrature(lambda0: float, h: float) -> tuple[FloatArray, float]:
    """
    Simpson weights of ``phi`` at ``0, h/2, h`` and the decay ``exp(-2 lambda_0 h)`` of eq. 28.

    The forgetting ``exp(-2 lambda_0 (h - s))`` is folded into the weights, so that
    ``W(h) = decay W(0) + sum_j weights_j phi_j phi_j^T``.
    """
    decay = math.exp(-2.0 * lambda0 * h)
    weights = np.array([decay, 4.0 * math.exp(-lambda0 * h), 1.0]) * (h / 6.0)
    return weights, decay


class Monitor:
    """Holds ``W`` ((n_e + 2) x (n_e + 2), symmetric) and ``lambda_0``; evaluates ``mu_P``."""

    def __init__(self, n_e: int, lambda0: float) -> None:
        self.n_e = n_e
        self._quadrature: OrderedDict[float, tuple[FloatArray, float]] = OrderedDict()
        self._lambda0 = lambda0
        self.w = np.zeros((n_e + 2, n_e + 2))

    @property
    def lambda0(self) -> float:
        """The forgetting rate ``lambda_0`` of eq. 28."""
        return self._lambda0

    @lambda0.setter
    def lambda0(self, value: float) -> None:
        if value != self._lambda0:
            self._lambda0 = value
            self._quadrature.clear()

    def phi(self, z1: FloatArray, z2: FloatArray, e: FloatArray) -> FloatArray:
        """``phi`` of eq. 28."""
        return np.concatenate([z1 @ B - e, z2 @ B])

    def derivative(self, w: FloatArray, phi: FloatArray) -> FloatArray:
        """Right-hand side of eq. 28."""
        return -2.0 * self._lambda0 * w + np.outer(phi, phi)

    def accumulate(self, phis: FloatArray, h: float) -> None:
        """
        Advance ``W`` in place over a step ``h`` (eq. 28 by :func:`quadrature`'s Simpson rule).

        ``phis`` holds ``phi`` at ``0, h/2, h`` as its three columns, one row per component.
        """
        cache = self._quadrature
        q = cache.get(h)
        if q is None:
            q = cache[h] = quadrature(self._lambda0, h)
            if len(cache) > QUADRATURE_CACHE_SIZE:
                cache.popitem(last=False)
        weights, decay = q
        w = self.w
        w *= decay
        w += (phis * weights) @ phis.T

    def blocks(self, w: FloatArray | None = None) -> tuple[FloatArray, FloatArray, float]:
        """``(W_12, W_22, tr W_11)`` of ``w`` (default: the current ``W``)."""
        w = self.w if w is None else w
        m = self.n_e
        return w[:m, m:], w[m:, m:], float(np.trace(w[:m, :m]))

    def signal(self, p: FloatArray, w: FloatArray | None = None) -> float:
        """``mu_P = M(W, P)`` of eq. 29."""
        w12, w22, tr11 = self.blocks(w)
        return tr11 + objective(w12, w22, p)
