"""Small linear-algebra helpers shared by the supervisor's pieces."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def double_pole_gains(pole: float) -> tuple[FloatArray, FloatArray]:
    """
    Return ``(f, k)`` placing double poles at ``-pole`` (docs/algorithm.md Sec. 3).

    ``A = A_0 - b f`` has characteristic polynomial ``s^2 + f_1 s + f_2`` and ``A_0 + k c`` has
    ``s^2 - k_2 s - k_1``; both become ``(s + pole)^2``.
    """
    f = np.array([2.0 * pole, pole * pole])
    k = np.array([-pole * pole, -2.0 * pole])
    return f, k


A0 = np.array([[0.0, 0.0], [1.0, 0.0]])
B = np.array([1.0, 0.0])
C = np.array([0.0, 1.0])
