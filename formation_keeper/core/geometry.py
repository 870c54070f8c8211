"""
The error model: from ranges to the error vector ``e`` and the matrix ``G`` (eqs. 7, 13, 17).

For n >= 3 neighbours the squared-range errors are differenced against the last neighbour so that
the unknown ``||x_0 - x*||^2`` cancels and ``e = G (x_0 - x*)`` holds exactly without errors
(eq. 13, docs/algorithm.md Secs. 2 and 7). For n = 2 no differencing is possible:
``e = [e_1, e_2]`` and ``e = G x̄_0 + ||x̄_0||^2 1`` (eqs. 17-18), which is why n = 2 only works
near the target.

Frame note: agent 0 commands its velocity in its own frame, rotated by ``phi`` relative to the
formation frame, so the matrix the controller faces is ``G_f R(phi)`` where ``G_f`` is built from
the formation-frame shape. A constant unknown heading is absorbed in the unknown ``G``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.errors import ConfigError

FloatArray = NDArray[np.float64]

# Relative tolerance below which the nominal shape counts as co-linear (sigma_min / sigma_max).
COLLINEAR_RTOL = 1e-3


def rotation(angle: float) -> FloatArray:
    """Return the 2x2 rotation matrix ``R(angle)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def cross2(a: FloatArray, b: FloatArray) -> float:
    """z-component of the cross product of two plane vectors (positive: b left of a)."""
    return float(a[0] * b[1] - a[1] * b[0])


def sigma_min(matrix: FloatArray) -> float:
    """Smallest singular value: the spectral-norm distance to the singular set."""
    return float(np.linalg.svd(matrix, compute_uv=False)[-1])


def g_matrix(neighbors: FloatArray, target: FloatArray | None = None) -> FloatArray:
    """
    Return ``G`` for neighbour positions ``neighbors`` (n x 2).

    n >= 3: rows ``2 (x_n - x_i)^T`` for i < n (eq. 13, docs/algorithm.md Secs. 2, 7).
    n = 2: rows ``2 (x* - x_i)^T`` (eq. 17); ``target`` is required.
    """
    x = np.asarray(neighbors, dtype=float)
    if x.shape[0] == 2:
        if target is None:
            raise ValueError('n = 2 needs the target to build G (eq. 17)')
        return 2.0 * (np.asarray(target, dtype=float)[None, :] - x)
    return 2.0 * (x[-1][None, :] - x[:-1])


def error_vector(ranges: FloatArray, desired: FloatArray) -> FloatArray:
    """
    Return ``e`` from ranges ``y`` and desired distances ``d`` (eq. 7, algorithm.md §2, §7).

    ``e_i = y_i^2 - d_i^2``; for n >= 3 the result is ``[e_i - e_n]_{i<n}``.
    """
    sq = np.square(ranges) - np.square(desired)
    if sq.shape[0] == 2:
        return sq
    return sq[:-1] - sq[-1]


def error_dim(n: int) -> int:
    """Dimension of ``e`` for ``n`` neighbours (2 for n = 2, n - 1 otherwise)."""
    return 2 if n == 2 else n - 1


def circle_intersection(p1: FloatArray, p2: FloatArray, d1: float, d2: float,
                        side: int) -> FloatArray:
    """
    Return the target for n = 2: the intersection of two circles on the chosen side.

    ``side = +1`` picks the point left of the directed line p1 -> p2. Raises
    :class:`ConfigError` (``desired_distances``) when the circles do not meet in two points.
    """
    p1 = np.asarray(p1, dtype=float)
    p2 = np.asarray(p2, dtype=float)
    base = p2 - p1
    dist = float(np.hypot(*base))
    if dist <= 0.0:
        raise ConfigError('nominal_neighbor_positions', 'the two neighbours coincide')
    if d1 + d2 <= dist or abs(d1 - d2) >= dist:
        raise ConfigError('desired_distances', f'with n = 2 the circles of radii {d1} and {d2} '
                          f'around neighbours {dist:.4g} m apart do not meet in two points: no '
                          'target exists')
    a = (d1 * d1 - d2 * d2 + dist * dist) / (2.0 * dist)
    h = math.sqrt(max(d1 * d1 - a * a, 0.0))
    ex = base / dist
    ey = np.array([-ex[1], ex[0]])
    return p1 + a * ex + side * h * ey


@dataclass(frozen=True)
class NominalGeometry:
    """
    The formation-frame geometry agent 0 believes in.

    Attributes
    ----------
    neighbors : (n, 2) nominal neighbour positions, formation frame.
    desired : (n,) desired distances.
    g_formation : ``G_f``, the matrix of eq. 13 (or 17) in the formation frame.
    target : the nominal target in the formation frame (least-squares point for n >= 3).
    misalignment : residual ``||x* - x_i|| - d_i`` of the nominal target (eq. 5).

    """

    neighbors: FloatArray
    desired: FloatArray
    g_formation: FloatArray
    target: FloatArray
    misalignment: FloatArray

    @property
    def n(self) -> int:
        """Number of neighbours."""
        return int(self.neighbors.shape[0])

    def g_for_heading(self, phi: float) -> FloatArray:
        """``G`` seen by a controller whose command frame is at ``phi`` to the formation."""
        return self.g_formation @ rotation(phi)


def least_squares_target(neighbors: FloatArray, desired: FloatArray,
                         guess: FloatArray | None = None) -> FloatArray:
    """
    Point minimising ``sum_i (||x - x_i|| - d_i)^2`` (the target of eq. 5 under misalignment).

    Gauss-Newton from the linear least-squares solution of the differenced equations.
    """
    x = np.asarray(neighbors, dtype=float)
    d = np.asarray(desired, dtype=float)
    if guess is None:
        g = g_matrix(x) if x.shape[0] >= 3 else None
        if g is not None:
            # ||p - x_i||^2 - ||p - x_n||^2 = d_i^2 - d_n^2 is linear in p.
            rhs = (d[:-1] ** 2 - d[-1] ** 2) - (np.sum(x[:-1] ** 2, 1) - np.sum(x[-1] ** 2))
            guess = np.linalg.lstsq(g, rhs, rcond=None)[0]
        else:
            guess = x.mean(axis=0)
    p = np.array(guess, dtype=float)
    for _ in range(50):
        diff = p[None, :] - x
        r = np.linalg.norm(diff, axis=1)
        r = np.maximum(r, 1e-12)
        res = r - d
        jac = diff / r[:, None]
        step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        p = p + step
        if float(np.linalg.norm(step)) < 1e-13:
            break
    return p


def desired_place(neighbors: FloatArray, desired: FloatArray, target_side: int = 1) -> FloatArray:
    """
    The point at the ``desired`` distances from ``neighbors``: for two, the circles'
    intersection on ``target_side`` (:func:`circle_intersection`, a :class:`ConfigError` if
    they do not meet; eq. 17); for three or more, :func:`least_squares_target` (eq. 5).
    """
    x = np.asarray(neighbors, dtype=float)
    d = np.asarray(desired, dtype=float)
    if x.shape[0] == 2:
        return circle_intersection(x[0], x[1], float(d[0]), float(d[1]), target_side)
    return least_squares_target(x, d)


def nominal_geometry(neighbors: FloatArray, desired: FloatArray,
                     target_side: int = 1) -> NominalGeometry:
    """
    Validate the nominal shape and return its :class:`NominalGeometry`.

    Raises :class:`ConfigError` for co-linear neighbours (G singular, eq. 13) and for n = 2
    circles that do not meet.
    """
    x = np.asarray(neighbors, dtype=float)
    d = np.asarray(desired, dtype=float)
    n = x.shape[0]
    if n == 2:
        target = circle_intersection(x[0], x[1], float(d[0]), float(d[1]), target_side)
        g = g_matrix(x, target)
    else:
        g = g_matrix(x)
        s = np.linalg.svd(g, compute_uv=False)
        if s[-1] <= COLLINEAR_RTOL * max(s[0], 1e-300):
            raise ConfigError('nominal_neighbor_positions', 'the nominal neighbours are '
                              'co-linear (or coincide): G of eq. 13 is singular and no '
                              'range-only controller can locate the target; move one off '
                              'the line')
        target = least_squares_target(x, d)
    if sigma_min(g) <= COLLINEAR_RTOL * max(float(np.linalg.norm(g)), 1e-300):
        raise ConfigError('desired_distances', 'the target lies on the line through the two '
                          'neighbours: G of eq. 17 is singular')
    mis = np.linalg.norm(target[None, :] - x, axis=1) - d
    return NominalGeometry(x, d, g, target, mis)
