"""Small linear-algebra helpers shared by the supervisor's pieces."""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def matrix_of(fn: Callable[[FloatArray], FloatArray], dim_in: int) -> FloatArray:
    """Matrix of a linear map ``fn`` on R^dim_in, built by applying it to the basis vectors."""
    cols = []
    for j in range(dim_in):
        x = np.zeros(dim_in)
        x[j] = 1.0
        cols.append(np.asarray(fn(x), dtype=float).ravel())
    return np.stack(cols, axis=1)


def double_pole_gains(pole: float) -> tuple[FloatArray, FloatArray]:
    """
    Return ``(f, k)`` placing double poles at ``-pole`` (Sec. 3).

    ``A = A_0 - b f`` has characteristic polynomial ``s^2 + f_1 s + f_2`` and ``A_0 + k c`` has
    ``s^2 - k_2 s - k_1``; both become ``(s + pole)^2``.
    """
    f = np.array([2.0 * pole, pole * pole])
    k = np.array([-pole * pole, -2.0 * pole])
    return f, k


A0 = np.array([[0.0, 0.0], [1.0, 0.0]])
B = np.array([1.0, 0.0])
C = np.array([0.0, 1.0])
