"""Closed-form checks of the error model (eqs. 7, 13, 17-18)."""

from __future__ import annotations

import numpy as np
import pytest

from formation_keeper.core.errors import ConfigError
from formation_keeper.core.geometry import (
    circle_intersection,
    error_vector,
    g_matrix,
    least_squares_target,
    nominal_geometry,
    rotation,
)


@pytest.mark.parametrize('n', [3, 4, 6])
def test_differenced_error_is_linear_in_offset(n: int) -> None:
    """Eq. 13 / docs/algorithm.md Sec. 7: with exact distances, e = G (x_0 - x*) for any x_0."""
    rng = np.random.default_rng(n)
    x = rng.uniform(-5, 5, size=(n, 2))
    target = rng.uniform(-5, 5, size=2)
    d = np.linalg.norm(x - target, axis=1)
    g = g_matrix(x)
    assert g.shape == (n - 1, 2)
    for _ in range(20):
        x0 = rng.uniform(-20, 20, size=2)
        y = np.linalg.norm(x - x0, axis=1)
        np.testing.assert_allclose(error_vector(y, d), g @ (x0 - target), atol=1e-9)


def test_two_neighbours_quadratic_readout() -> None:
    """Eq. 18: for n = 2, e = G x̄_0 + ||x̄_0||^2 1."""
    x = np.array([[0.0, 0.0], [3.0, 0.0]])
    target = np.array([1.0, 2.0])
    d = np.linalg.norm(x - target, axis=1)
    g = g_matrix(x, target)
    xbar = np.array([0.3, -0.2])
    y = np.linalg.norm(x - (target + xbar), axis=1)
    np.testing.assert_allclose(error_vector(y, d), g @ xbar + xbar @ xbar, atol=1e-12)


def test_heading_is_absorbed_in_g() -> None:
    """A command frame rotated by phi makes the controller face G_f R(phi) (algorithm.md §2)."""
    shape = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 3.0]])
    geo = nominal_geometry(shape, np.array([3.0, 3.0, 4.0]))
    phi = 0.7
    u_body = np.array([0.2, -0.1])
    # d/dt e = G_f (R(phi) u_body) for motion in the formation frame.
    np.testing.assert_allclose(geo.g_for_heading(phi) @ u_body,
                               geo.g_formation @ (rotation(phi) @ u_body))


def test_collinear_shape_is_refused() -> None:
    """Co-linear neighbours make G singular: refused, naming the parameter."""
    with pytest.raises(ConfigError, match='nominal_neighbor_positions'):
        nominal_geometry(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),
                         np.array([1.0, 1.0, 1.0]))


def test_two_circles_that_do_not_meet_are_refused() -> None:
    """N = 2 with no intersection: no target exists."""
    with pytest.raises(ConfigError, match='desired_distances'):
        circle_intersection(np.zeros(2), np.array([10.0, 0.0]), 2.0, 3.0, 1)


def test_circle_intersection_sides() -> None:
    """The side picks the mirror target left or right of neighbour 1 -> 2."""
    left = circle_intersection(np.zeros(2), np.array([2.0, 0.0]), 2.0, 2.0, 1)
    right = circle_intersection(np.zeros(2), np.array([2.0, 0.0]), 2.0, 2.0, -1)
    np.testing.assert_allclose(left, [1.0, np.sqrt(3.0)])
    np.testing.assert_allclose(right, [1.0, -np.sqrt(3.0)])


def test_least_squares_target_recovers_exact_target() -> None:
    """Without miss-alignment the least-squares target is the target."""
    x = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0], [5.0, 5.0]])
    target = np.array([1.5, -2.0])
    np.testing.assert_allclose(
        least_squares_target(x, np.linalg.norm(x - target, axis=1)), target, atol=1e-9)
