"""The parameter set: nonsingular ball covers, the exact argmin, the dwell-time bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.design import parameter_set_for
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.geometry import sigma_min
from formation_keeper.core.parameter_set import (
    Ball,
    ball_argmin,
    balls_argmin,
    objective,
    ParameterSet,
    unconstrained_argmin,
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


def monitor_of_kind(rng: np.random.Generator, m: int,
                    kind: str) -> tuple[np.ndarray, np.ndarray]:
    """W_12, W_22 with W_22 positive semi-definite: full rank, rank one, or zero."""
    if kind == 'full':
        return random_monitor(rng, m)
    if kind == 'rank_one':
        # W is PSD with a rank-one W_22, so W_12 vanishes on the kernel of W_22 (pseudo-inverse).
        a = rng.standard_normal((m + 2, m + 5))
        a[m + 1] = rng.uniform(-2.0, 2.0) * a[m]
        w = a @ a.T
        return w[:m, m:], w[m:, m:]
    if kind == 'rank_one_hard':
        # A rank-one W_22 with a W_12 that does not vanish on its kernel: the hard case.
        u = rng.standard_normal(2)
        return rng.standard_normal((m, 2)) * 3.0, np.outer(u, u) * rng.uniform(0.1, 10.0)
    return rng.standard_normal((m, 2)), np.zeros((2, 2))


def random_balls(rng: np.random.Generator, w12: np.ndarray, w22: np.ndarray) -> list[Ball]:
    """1 to 16 nonsingular balls, about a third centred near the unconstrained minimiser."""
    target = unconstrained_argmin(w12, w22)
    near = max(sigma_min(target), 0.1)
    balls = []
    for _ in range(int(rng.integers(1, 17))):
        c = rng.standard_normal(w12.shape) * 3.0
        if rng.uniform() < 0.3:
            d = rng.standard_normal(w12.shape)
            c = target + rng.uniform(0.05, 0.3) * near * d / np.linalg.norm(d)
        balls.append(Ball(c, 0.9 * sigma_min(c) * rng.uniform(0.05, 1.0)))
    return balls


def loop_argmin(balls: list[Ball], w12: np.ndarray,
                w22: np.ndarray) -> tuple[np.ndarray, float, list[np.ndarray], list[float]]:
    """The reference: ball_argmin + objective per ball, keeping the first strict minimum."""
    best_p, best = balls[0].center, math.inf
    ps, vals = [], []
    for ball in balls:
        p = ball_argmin(w12, w22, ball)
        val = objective(w12, w22, p)
        ps.append(p)
        vals.append(val)
        if val < best:
            best, best_p = val, p
    return best_p, best, ps, vals


def assert_same_argmin(pset: ParameterSet, w12: np.ndarray,
                       w22: np.ndarray) -> list[np.ndarray]:
    """
    ParameterSet.argmin agrees with the ball loop, per ball and in the best P and value.

    Returns the loop's minimiser of each ball.
    """
    # ball_argmin divides by an underflowed 1e-300**2 in the degenerate case (see
    # test_vectorised_argmin_defers_a_degenerate_ball_to_ball_argmin).
    with np.errstate(divide='ignore', invalid='ignore'):
        ref_p, ref_val, ref_ps, ref_vals = loop_argmin(pset.balls, w12, w22)
        stack_p, stack_vals = balls_argmin(w12, w22, np.stack([b.center for b in pset.balls]),
                                           np.array([b.radius for b in pset.balls]))
        p, val = pset.argmin(w12, w22)
    for q, q_val, stack_q, stack_val in zip(ref_ps, ref_vals, stack_p, stack_vals):
        np.testing.assert_allclose(stack_q, q, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(q).max()))
        np.testing.assert_allclose(stack_val, q_val, rtol=1e-9, atol=1e-9)
    assert val == objective(w12, w22, p)
    assert abs(val - ref_val) <= 1e-9 * max(1.0, abs(ref_val))
    assert pset.contains(p)
    # Balls whose minima tie (to rounding) are co-minimisers: either P is then the argmin.
    tied = [q for q, v in zip(ref_ps, ref_vals) if abs(v - ref_val) <= 1e-9 * max(1.0, abs(v))]
    assert any(np.allclose(p, q, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(q).max()))
               for q in [ref_p, *tied])
    return ref_ps


@pytest.mark.parametrize('kind', ['full', 'rank_one', 'rank_one_hard', 'zero'])
@pytest.mark.parametrize('m', [2, 3])
def test_vectorised_argmin_matches_the_ball_loop(m: int, kind: str) -> None:
    """All balls at once, one eigh of W_22: the same P and value as looping ball_argmin."""
    rng = np.random.default_rng(100 * m + len(kind))
    seen = set()
    for _ in range(50):
        w12, w22 = monitor_of_kind(rng, m, kind)
        pset = ParameterSet(random_balls(rng, w12, w22), np.zeros((m, 2)))
        for ball, p in zip(pset.balls, assert_same_argmin(pset, w12, w22)):
            dist = np.linalg.norm(p - ball.center)
            seen.add('interior' if dist < ball.radius * (1 - 1e-9) else 'boundary')
    # Both branches of the trust-region sub-problem are exercised (the hard case: boundary).
    assert seen == ({'interior', 'boundary'} if kind in ('full', 'rank_one') else {'boundary'})


@pytest.mark.parametrize('seed', range(20))
def test_vectorised_argmin_over_the_heading_cover_matches_the_ball_loop(seed: int) -> None:
    """The default 14-ball heading cover, with full-rank and rank-one monitors."""
    pset = parameter_set_for(SupervisorConfig.from_params(TRIANGLE))
    rng = np.random.default_rng(seed)
    for kind in ('full', 'rank_one', 'rank_one_hard'):
        w12, w22 = monitor_of_kind(rng, 2, kind)
        assert_same_argmin(pset, w12, w22)
        # Near-optimal data: the monitor of a true G on the heading arc.
        g = pset.geometry.g_for_heading(rng.uniform(-math.pi, math.pi))
        assert_same_argmin(pset, -(g + 0.01 * rng.standard_normal((2, 2))) @ w22, w22)


def test_hard_case_with_a_newton_start_at_zero_is_solved() -> None:
    """
    Hard case where the plain Newton start is nu = 0 on a zero eigenvalue of W_22 (psi
    infinite there): the start at the lower bound sqrt(beta_zero) / r gives a finite
    minimiser on the boundary, the best of a dense sampling of the ball, in both solvers.
    """
    w22 = np.diag([100.0, 0.0])
    w12 = np.array([[-300.0, 0.5], [0.0, 0.0]])
    c = np.eye(2) * 3.0
    balls = [Ball(c, 1.0), Ball(-c, 1.0)]
    p = ball_argmin(w12, w22, balls[0])
    assert np.all(np.isfinite(p))
    assert abs(np.linalg.norm(p - c) - 1.0) < 1e-9
    rng = np.random.default_rng(5)
    samples = rng.normal(size=(20000, 2, 2))
    samples *= rng.uniform(0, 1, (20000, 1, 1)) ** 0.25 / np.linalg.norm(
        samples, axis=(1, 2), keepdims=True)
    sampled = min(objective(w12, w22, c + d) for d in samples)
    assert objective(w12, w22, p) <= sampled + 1e-9
    stack_p, stack_v = balls_argmin(w12, w22, np.stack([c, -c]), np.array([1.0, 1.0]))
    assert np.all(np.isfinite(stack_p)) and np.all(np.isfinite(stack_v))
    for q, ball in zip(stack_p, balls):
        np.testing.assert_allclose(q, ball_argmin(w12, w22, ball), rtol=1e-9, atol=1e-12)
    assert_same_argmin(ParameterSet(balls, c), w12, w22)


def test_vectorised_argmin_of_a_zero_radius_ball_is_its_centre() -> None:
    """A ball of radius zero gives its centre, as ball_argmin does."""
    w12, w22 = random_monitor(np.random.default_rng(3))
    c = np.eye(2) * 3.0
    pset = ParameterSet([Ball(c, 0.0), Ball(-c, 0.5)], c)
    assert_same_argmin(pset, w12, w22)
    stack_p, _ = balls_argmin(w12, w22, pset._centers, pset._radii)
    np.testing.assert_array_equal(stack_p[0], c)


def test_argmin_follows_a_replaced_ball_list() -> None:
    """The stacked centres are rebuilt when ParameterSet.balls is replaced or grows."""
    w12, w22 = random_monitor(np.random.default_rng(7))
    c = np.eye(2) * 3.0
    pset = ParameterSet([Ball(c, 1.0)], c)
    pset.argmin(w12, w22)
    pset.balls = [Ball(-c, 1.0)]
    assert_same_argmin(pset, w12, w22)
    pset.balls.append(Ball(c, 1.0))
    assert_same_argmin(pset, w12, w22)


def test_heading_cover_contains_the_arc_and_misses_the_singular_set() -> None:
    """Every G_f R(phi), phi on the full circle, lies in a ball; no ball touches det = 0."""
    cfg = SupervisorConfig.from_params(TRIANGLE)
    pset = parameter_set_for(cfg)
    geo = pset.geometry
    assert geo is not None
    for phi in np.linspace(-math.pi, math.pi, 721):
        assert pset.contains(geo.g_for_heading(phi))
    for ball in pset.balls:
        assert ball.radius <= cfg.ball_margin * sigma_min(ball.center) + 1e-12


def test_partial_heading_interval_uses_fewer_balls() -> None:
    """A tighter prior needs fewer balls and still covers its interval."""
    full = parameter_set_for(SupervisorConfig.from_params(TRIANGLE))
    part = parameter_set_for(SupervisorConfig.from_params(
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
        parameter_set_for(SupervisorConfig.from_params({**TRIANGLE, 'parameter_set': 'balls',
                                                        'ball_centers': [2.0, 0.0, 0.0, 0.5],
                                                        'ball_radii': [0.6]}))


def test_explicit_balls() -> None:
    """An explicit list of balls is used as given."""
    cfg = SupervisorConfig.from_params({**TRIANGLE, 'parameter_set': 'balls',
                                        'ball_centers': [8, 0, 4, 6.9, -8, 0, -4, -6.9],
                                        'ball_radii': [1.0, 1.0]})
    pset = parameter_set_for(cfg)
    assert len(pset.balls) == 2


def test_dwell_time_bound_matches_the_reference_check() -> None:
    """docs/algorithm.md Sec. 8: about 7 s for lambda = 1, lambda_0 = 0.3 and a heading cover."""
    from formation_keeper.core.supervisor import Supervisor
    sup = Supervisor(SupervisorConfig.from_params({**TRIANGLE, 'estimator_margin': 1.0,
                                                   'convergence_rate': 0.3}))
    bound = sup.dwell_time_bound()
    assert 3.0 < bound < 15.0
