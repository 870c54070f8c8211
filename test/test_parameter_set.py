"""The parameter set: nonsingular ball covers, the exact argmin, the dwell-time bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.geometry import sigma_min
from formation_keeper.core.parameter_set import (
    Ball,
    ball_argmin,
    build_parameter_set,
    objective,
    ParameterSet,
)

TRIANGLE = {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
            'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]}


def random_monitor(rng: np.random.Generator, m: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A random positive semi-definite W and its blocks W_12, W_22."""
    a = rng.standard_normal((m + 2, m + 5))
    w = a @ a.T
    return w[:m, m:], w[m:, m:]


@pytest.mark.parametrize('seed', range(30))
def test_ball_argmin_is_the_constrained_minimum(seed: int) -> None:
    """KKT holds and no sampled point of the ball does better (trust-region sub-problem)."""
    rng = np.random.default_rng(seed)
    w12, w22 = random_monitor(rng)
    center = rng.standard_normal((2, 2)) * 3.0
    radius = 0.9 * sigma_min(center) * rng.uniform(0.05, 1.0)
    ball = Ball(center, radius)
    p = ball_argmin(w12, w22, ball)
    assert ball.contains(p)
    best = objective(w12, w22, p)
    dirs = rng.standard_normal((4000, 2, 2))
    scale = radius * rng.uniform(0, 1, size=4000) ** 0.25
    pts = center + dirs / np.linalg.norm(dirs, axis=(1, 2))[:, None, None] * scale[:, None, None]
    vals = [objective(w12, w22, q) for q in pts]
    assert best <= min(vals) + 1e-9 * max(1.0, abs(best))
    grad = 2.0 * (w12 + p @ w22)
    dist = np.linalg.norm(p - center)
    if dist < radius * (1 - 1e-9):
        np.testing.assert_allclose(grad, 0.0, atol=1e-8 * max(1.0, np.abs(w22).max()))
    else:
        # On the boundary the gradient points inwards along the normal: -grad = 2 nu (P - C).
        normal = (p - center) / dist
        cos = -np.sum(grad * normal) / np.linalg.norm(grad)
        assert cos > 1 - 1e-6


def test_interior_minimiser_is_the_unconstrained_one() -> None:
    """When -W_12 W_22^-1 lies in the ball it is returned unchanged."""
    w22 = np.array([[2.0, 0.3], [0.3, 1.0]])
    target = np.array([[1.0, 0.2], [-0.3, 2.0]])
    w12 = -target @ w22
    p = ball_argmin(w12, w22, Ball(target + 0.1, 1.0))
    np.testing.assert_allclose(p, target, atol=1e-12)


def test_hard_case_singular_w22() -> None:
    """A rank-deficient W_22 (no excitation yet) still gives a minimiser in the ball."""
    w22 = np.zeros((2, 2))
    w12 = np.zeros((2, 2))
    c = np.eye(2) * 3.0
    p = ball_argmin(w12, w22, Ball(c, 1.0))
    np.testing.assert_allclose(p, c)
    w22 = np.diag([1.0, 0.0])
    w12 = np.array([[-5.0, 0.0], [0.0, 0.0]])
    p = ball_argmin(w12, w22, Ball(c, 1.0))
    assert np.linalg.norm(p - c) <= 1.0 + 1e-9
    assert objective(w12, w22, p) <= objective(w12, w22, c)


def test_heading_cover_contains_the_arc_and_misses_the_singular_set() -> None:
    """Every G_f R(phi), phi on the full circle, lies in a ball; no ball touches det = 0."""
    cfg = SupervisorConfig.from_params(TRIANGLE)
    pset = build_parameter_set(cfg)
    geo = pset.geometry
    assert geo is not None
    for phi in np.linspace(-math.pi, math.pi, 721):
        assert pset.contains(geo.g_for_heading(phi))
    for ball in pset.balls:
        assert ball.radius <= cfg.ball_margin * sigma_min(ball.center) + 1e-12


def test_partial_heading_interval_uses_fewer_balls() -> None:
    """A tighter prior needs fewer balls and still covers its interval."""
    full = build_parameter_set(SupervisorConfig.from_params(TRIANGLE))
    part = build_parameter_set(SupervisorConfig.from_params(
        {**TRIANGLE, 'heading_uncertainty': 0.3, 'nominal_heading': 1.0}))
    assert len(part.balls) < len(full.balls)
    for phi in np.linspace(0.7, 1.3, 61):
        assert part.contains(part.geometry.g_for_heading(phi))


def test_ball_touching_singular_matrix_is_refused() -> None:
    """Construction refuses r >= sigma_min(C), naming ball_radii."""
    c = np.diag([2.0, 0.5])
    with pytest.raises(ConfigError, match='ball_radii'):
        ParameterSet([Ball(c, 0.5)], c)
    with pytest.raises(ConfigError, match='ball_radii'):
        SupervisorConfig.from_params({**TRIANGLE, 'parameter_set': 'balls',
                                      'ball_centers': [2.0, 0.0, 0.0, 0.5],
                                      'ball_radii': [0.6]})


def test_explicit_balls() -> None:
    """An explicit list of balls is used as given."""
    cfg = SupervisorConfig.from_params({**TRIANGLE, 'parameter_set': 'balls',
                                        'ball_centers': [8, 0, 4, 6.9, -8, 0, -4, -6.9],
                                        'ball_radii': [1.0, 1.0]})
    pset = build_parameter_set(cfg)
    assert len(pset.balls) == 2


def test_dwell_time_bound_matches_the_reference_check() -> None:
    """ALGORITHM.md Sec. 8: about 7 s for lambda = 1, lambda_0 = 0.3 and a heading cover."""
    from formation_keeper.core.supervisor import Supervisor
    sup = Supervisor(SupervisorConfig.from_params({**TRIANGLE, 'estimator_margin': 1.0,
                                                   'convergence_rate': 0.3}))
    bound = sup.dwell_time_bound()
    assert 3.0 < bound < 15.0
