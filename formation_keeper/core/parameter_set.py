"""
The parameter set P of candidate matrices, its exact argmin, and the dwell-time bound.

Cao and Morse leave open how to minimise the monitoring signal ``M(X, P)`` (eq. 29) over a
non-convex set of nonsingular matrices. Here P is a finite union of Frobenius balls
``B(C_k, r_k)`` with ``r_k < sigma_min(C_k)``: every matrix in such a ball is nonsingular, since
the spectral-norm distance from ``C_k`` to the singular set is ``sigma_min(C_k)`` and the
spectral norm is at most the Frobenius norm. Over one ball the argmin of the convex quadratic
``M(X, .)`` is a trust-region sub-problem, solved exactly up to one scalar secular equation.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from formation_keeper.core.errors import ConfigError
from formation_keeper.core.geometry import (
    circle_intersection,
    cross2,
    error_dim,
    NominalGeometry,
    sigma_min,
)

FloatArray = NDArray[np.float64]

# Newton iterations for the secular equation of the trust-region sub-problem (it converges
# quadratically; 60 is a safety net, not an expectation).
SECULAR_MAX_ITER = 60
SECULAR_RTOL = 1e-12
# Eigenvalues of X_22 below this fraction of its largest count as zero (hard case).
HARD_CASE_RTOL = 1e-12


@dataclass(frozen=True)
class Ball:
    """A Frobenius ball ``{P : ||P - center||_F <= radius}`` of nonsingular matrices."""

    center: FloatArray
    radius: float

    def contains(self, p: FloatArray, rtol: float = 1e-9) -> bool:
        """Whether ``p`` lies in the ball (up to a relative tolerance)."""
        return float(np.linalg.norm(p - self.center)) <= self.radius * (1.0 + rtol) + 1e-12


def objective(w12: FloatArray, w22: FloatArray, p: FloatArray) -> float:
    """
    ``M(X, P) - trace(X_11)`` = ``2 tr(X_12 P^T) + tr(P X_22 P^T)`` (eq. 29 without its offset).

    Here ``X_12`` is stored as the (n_e x 2) block ``W_12`` of the monitor matrix.
    """
    return float(2.0 * np.sum(w12 * p) + np.sum((p @ w22) * p))


def ball_argmin(w12: FloatArray, w22: FloatArray, ball: Ball) -> FloatArray:
    """
    Exact argmin of ``M(X, .)`` over one ball: the trust-region sub-problem.

    Stationarity with multiplier ``nu >= 0`` gives ``P(nu) = C - B (S + nu I)^{-1} V^T`` with
    ``X_22 = V S V^T`` and ``B = (X_12 + C X_22) V``; ``nu = 0`` if the unconstrained minimiser
    lies in the ball, else the root of ``||P(nu) - C||_F = r``, found by Newton's method on
    ``1/r - 1/||P(nu) - C||`` (Moré-Sorensen), which is concave and monotone in ``nu``.
    """
    c, r = ball.center, ball.radius
    s, v = np.linalg.eigh(0.5 * (w22 + w22.T))
    s = np.maximum(s, 0.0)
    b = (w12 + c @ w22) @ v
    beta = np.sum(b * b, axis=0)
    smax = float(s[-1]) if s.size else 0.0
    zero = s <= HARD_CASE_RTOL * max(smax, 1e-300)
    if not np.any(zero & (beta > 1e-30 * max(float(beta.sum()), 1e-300))):
        # nu = 0 is admissible: the minimum-norm unconstrained minimiser (pseudo-inverse).
        inv = np.where(zero, 0.0, 1.0 / np.where(zero, 1.0, s))
        if float(np.sum(beta * inv * inv)) <= r * r:
            return c - (b * inv) @ v.T
    if r <= 0.0:
        return c.copy()
    # Newton on phi(nu) = 1/r - 1/sqrt(psi(nu)), psi = sum beta_j / (s_j + nu)^2.
    nu = max(0.0, float(np.sqrt(beta.sum())) / r - smax) if smax > 0 else \
        float(np.sqrt(beta.sum())) / r
    # Hard case: psi >= beta_zero / nu^2, so the root is at least sqrt(beta_zero) / r; starting
    # there keeps nu off 0, where psi is infinite (Newton on the concave phi climbs from below).
    nu = max(nu, float(np.sqrt(np.sum(beta[zero]))) / r, 0.0)
    for _ in range(SECULAR_MAX_ITER):
        den = s + nu
        den = np.maximum(den, 1e-300)
        psi = float(np.sum(beta / den**2))
        norm = math.sqrt(psi)
        dpsi = float(-2.0 * np.sum(beta / den**3))
        phi = 1.0 / r - 1.0 / norm
        dphi = 0.5 * dpsi / (psi * norm)
        step = -phi / dphi
        nu_new = max(nu + step, 0.5 * nu)
        if abs(nu_new - nu) <= SECULAR_RTOL * max(nu, 1e-12):
            nu = nu_new
            break
        nu = nu_new
    return c - (b / (s + nu)) @ v.T


def balls_argmin(w12: FloatArray, w22: FloatArray, centers: FloatArray,
                 radii: FloatArray) -> tuple[FloatArray, FloatArray]:
    """
    :func:`ball_argmin` over K balls at once: the minimisers of ``M(X, .)`` (eq. 29) per ball.

    ``centers`` is (K, n_e, 2) and ``radii`` (K,). Returns the (K, n_e, 2) minimisers and their
    objective values (eq. 29 without its offset, as :func:`objective`). The Hessian of eq. 29
    in ``P`` is ``P -> 2 P X_22`` for every ball, so one eigendecomposition ``X_22 = V S V^T``
    serves all K trust-region sub-problems; ``B_k = (X_12 + C_k X_22) V``, the ``nu = 0`` test
    and the Newton iteration on the secular equation run for all balls together, with the
    arithmetic, the hard case and the safeguards of :func:`ball_argmin`. A ball whose minimiser
    or value comes out non-finite (a degenerate start, ``nu = 0`` on a zero eigenvalue) is
    solved again by :func:`ball_argmin` itself, so the two always agree.
    """
    n_balls = int(radii.shape[0])
    size = int(np.prod(centers.shape[1:]))
    add = np.add.reduce
    s, v = np.linalg.eigh(0.5 * (w22 + w22.T))
    s = np.maximum(s, 0.0)
    smax = float(s[-1]) if s.size else 0.0
    zero = s <= HARD_CASE_RTOL * max(smax, 1e-300)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        b = (w12 + centers @ w22) @ v
        beta = add(b * b, axis=1)
        total = add(beta, axis=1)
        # Hard case: a zero eigenvalue of X_22 with a nonzero component of B (ball_argmin).
        hard = np.logical_or.reduce(zero & (beta > 1e-30 * np.maximum(total, 1e-300)[:, None]),
                                    axis=1)
        inv = np.where(zero, 0.0, 1.0 / s)
        # nu = 0: the minimum-norm unconstrained minimiser, where it lies in the ball.
        interior = ~hard & (add(beta * inv * inv, axis=1) <= radii * radii)
        scaled = b * (interior[:, None] * inv)[:, None, :]
        newton = np.flatnonzero(~interior & (radii > 0.0))
        if newton.size:
            nu = _secular_newton(s, smax, beta[newton], total[newton], radii[newton], zero)
            scaled[newton] = b[newton] / (s + nu[:, None])[:, None, :]
        p = centers - scaled @ v.T
        vals = (2.0 * add((w12 * p).reshape(n_balls, size), axis=1)
                + add(((p @ w22) * p).reshape(n_balls, size), axis=1))
    if not np.isfinite(vals).all():
        for k in np.flatnonzero(~np.isfinite(vals)):
            p[k] = ball_argmin(w12, w22, Ball(centers[k], float(radii[k])))
            vals[k] = objective(w12, w22, p[k])
    return p, vals


def _secular_newton(s: FloatArray, smax: float, beta: FloatArray, total: FloatArray,
                    radii: FloatArray, zero: NDArray[np.bool_]) -> FloatArray:
    """
    Roots ``nu >= 0`` of ``phi(nu) = 1/r - 1/sqrt(psi(nu))``, one per row of ``beta``.

    ``psi(nu) = sum_j beta_j / (s_j + nu)^2`` is ``||P(nu) - C||_F^2`` of the eq. 29
    sub-problem. Newton's method (Moré-Sorensen) with :func:`ball_argmin`'s start, step floor
    ``0.5 nu``, stopping rule and floating-point operations; each row is frozen once it has
    converged (a NaN iterate counts as converged), after at most ``SECULAR_MAX_ITER`` steps.
    """
    add = np.add.reduce
    root = np.sqrt(total) / radii
    nu = np.maximum(root - smax, 0.0) if smax > 0 else root
    # The hard-case floor of ball_argmin: the root is at least sqrt(beta_zero) / r.
    nu = np.maximum(nu, np.sqrt(np.add.reduce(beta * zero, axis=1)) / radii)
    inv_r = 1.0 / radii
    active = np.ones(nu.shape, dtype=bool)
    for _ in range(SECULAR_MAX_ITER):
        den = np.maximum(s + nu[:, None], 1e-300)
        psi = add(beta / den**2, axis=1)
        norm = np.sqrt(psi)
        dpsi = -2.0 * add(beta / den**3, axis=1)
        phi = inv_r - 1.0 / norm
        dphi = 0.5 * dpsi / (psi * norm)
        nu_new = np.maximum(nu - phi / dphi, 0.5 * nu)
        going = np.abs(nu_new - nu) > SECULAR_RTOL * np.maximum(nu, 1e-12)
        nu = np.where(active, nu_new, nu)
        active &= going
        if not active.any():
            break
    return nu


def unconstrained_argmin(w12: FloatArray, w22: FloatArray) -> FloatArray:
    """The paper's "ignore singularity" minimiser ``-X_12 X_22^{-1}`` (pseudo-inverse)."""
    return -w12 @ np.linalg.pinv(w22)


class ParameterSet:
    """
    A union of nonsingular Frobenius balls, or the unconstrained set (``balls`` empty).

    ``nominal`` is where the estimate starts (the nominal G at the nominal heading). The ball
    centres and radii are also kept stacked, (K, n_e, 2) and (K,), for :meth:`argmin`; they are
    restacked if ``balls`` is replaced or changes length.
    """

    def __init__(self, balls: list[Ball], nominal: FloatArray, unconstrained: bool = False,
                 geometry: NominalGeometry | None = None) -> None:
        for i, ball in enumerate(balls):
            smin = sigma_min(ball.center)
            if not ball.radius < smin:
                raise ConfigError('ball_radii', f'ball {i} has radius {ball.radius:.6g} >= '
                                  f'sigma_min of its centre ({smin:.6g}): it touches a singular '
                                  'matrix; use a radius below sigma_min')
            if ball.radius < 0.0:
                raise ConfigError('ball_radii', f'ball {i} has a negative radius')
        if not balls and not unconstrained:
            raise ConfigError('parameter_set', 'the set of candidate matrices is empty')
        self.balls = balls
        self.nominal = np.array(nominal, dtype=float)
        self.unconstrained = unconstrained
        self.geometry = geometry
        self._stack_balls()

    def _stack_balls(self) -> None:
        """Stack the ball centres (K, n_e, 2) and radii (K,) of ``self.balls``."""
        self._stacked_for = self.balls
        self._stacked_len = len(self.balls)
        if self.balls:
            self._centers = np.stack([np.asarray(b.center, dtype=float) for b in self.balls])
        else:
            self._centers = np.zeros((0, *self.nominal.shape))
        self._radii = np.array([float(b.radius) for b in self.balls], dtype=float)

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of every candidate matrix (n_e x 2)."""
        return (int(self.nominal.shape[0]), int(self.nominal.shape[1]))

    def contains(self, p: FloatArray) -> bool:
        """Whether ``p`` is in the set (always true for the unconstrained set)."""
        if self.unconstrained:
            return True
        return any(b.contains(p) for b in self.balls)

    def in_cover(self, p: FloatArray) -> bool:
        """Whether ``p`` lies in the ball cover (unconstrained set: its reference cover)."""
        return any(b.contains(p) for b in self.balls)

    def argmin(self, w12: FloatArray, w22: FloatArray) -> tuple[FloatArray, float]:
        """
        Return ``(P_X, M(X, P_X) - tr X_11)``: the exact minimiser over the set (eq. 29).

        One trust-region solve per ball, all balls at once (:func:`balls_argmin`, one
        eigendecomposition of ``X_22``), keeping the best: the first ball with the smallest
        value, as a loop of :func:`ball_argmin` over the balls would; never a general optimiser.
        The value returned is :func:`objective` of ``P_X``.
        """
        if self.unconstrained:
            p = unconstrained_argmin(w12, w22)
            return p, objective(w12, w22, p)
        if self.balls is not self._stacked_for or len(self.balls) != self._stacked_len:
            self._stack_balls()
        ps, vals = balls_argmin(w12, w22, self._centers, self._radii)
        k = int(vals.argmin())
        if math.isnan(vals[k]):
            # argmin stops at the first NaN; a NaN ball is never the best (as in the loop).
            vals = np.where(np.isnan(vals), math.inf, vals)
            k = int(vals.argmin())
        if not vals[k] < math.inf:
            return self.balls[0].center, math.inf
        p = ps[k].copy()
        return p, objective(w12, w22, p)


def heading_cover(geometry: NominalGeometry, nominal_heading: float, half_width: float,
                  tolerance_radius: float, margin: float) -> list[Ball]:
    """
    Cover ``{G_f R(phi) : |phi - nominal_heading| <= half_width}`` inflated by a geometry term.

    The arc is a circle in R^{n_e x 2}: the chord between headings ``a`` apart has Frobenius
    length ``2 |sin(a / 2)| ||G_f||_F``. With K centres spaced ``delta = width / K`` apart, every
    arc point is within ``2 sin(delta / 4) ||G_f||_F`` of a centre; K is the smallest count
    making that plus ``tolerance_radius`` at most ``margin * sigma_min(G_f)``.
    """
    g = geometry.g_formation
    smin = sigma_min(g)
    gnorm = float(np.linalg.norm(g))
    budget = margin * smin - tolerance_radius
    if budget <= 0.0:
        raise ConfigError('geometry_tolerance', f'a tolerance of this size inflates every '
                          f'ball to {tolerance_radius:.4g} >= {margin} * sigma_min(G) = '
                          f'{margin * smin:.4g}: the set would touch singular matrices; '
                          'reduce geometry_tolerance or raise ball_margin')
    width = 2.0 * half_width
    if width <= 0.0:
        return [Ball(geometry.g_for_heading(nominal_heading), tolerance_radius)]
    ratio = min(budget / (2.0 * gnorm), 1.0)
    delta_max = 4.0 * math.asin(ratio)
    k = max(1, math.ceil(width / delta_max - 1e-9))
    full = half_width >= math.pi - 1e-9
    delta = width / k
    if full:
        headings = [nominal_heading + i * delta for i in range(k)]
    else:
        headings = [nominal_heading - half_width + (i + 0.5) * delta for i in range(k)]
    radius = 2.0 * math.sin(delta / 4.0) * gnorm + tolerance_radius
    return [Ball(geometry.g_for_heading(h), radius) for h in headings]


def geometry_tolerance_radius(geometry: NominalGeometry, tolerance: float) -> float:
    """
    Frobenius bound on ``||G_true - G_f||`` when each neighbour is within ``tolerance`` m.

    n >= 3: each row ``2 (x_n - x_i)`` moves by at most ``4 tolerance``, so ``4 tol sqrt(n-1)``.
    n = 2: the target moves with the neighbours; its sensitivity is found by finite
    differences of the circle intersection.
    """
    if tolerance <= 0.0:
        return 0.0
    if geometry.n >= 3:
        return 4.0 * tolerance * math.sqrt(geometry.n - 1)
    x, d = geometry.neighbors, geometry.desired
    side = 1 if cross2(x[1] - x[0], geometry.target - x[0]) >= 0 else -1
    h = 1e-6
    jac = np.zeros((2, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        xp = x + dx.reshape(2, 2)
        jac[:, j] = (circle_intersection(xp[0], xp[1], d[0], d[1], side) - geometry.target) / h
    target_move = float(np.linalg.norm(jac, 2)) * tolerance * math.sqrt(2.0)
    return 2.0 * math.sqrt(2.0) * (target_move + tolerance)


def build_parameter_set(geometry: NominalGeometry, *, nominal_heading: float,
                        heading_uncertainty: float, geometry_tolerance: float,
                        ball_margin: float, mode: str, ball_centers: Sequence[float],
                        ball_radii: Sequence[float]) -> ParameterSet:
    """
    Build P for a nominal geometry; raise :class:`ConfigError` naming the parameter at fault.

    ``mode`` is ``heading_cover`` (balls on the circle of ``G_f R(phi)`` over
    ``nominal_heading +- heading_uncertainty``, widened by ``geometry_tolerance`` and limited
    by ``ball_margin``), ``balls`` (``ball_centers``, flat (n_e x 2) matrices row-major, with
    ``ball_radii``) or ``unconstrained`` (the paper's "ignore singularity", for study only).
    The arguments are named after the supervisor parameters they come from.
    """
    nominal = geometry.g_for_heading(nominal_heading)
    m = error_dim(geometry.n)
    if mode == 'balls':
        size = 2 * m
        if not ball_radii:
            raise ConfigError('ball_radii', 'parameter_set = balls needs at least one ball')
        if len(ball_centers) != size * len(ball_radii):
            raise ConfigError('ball_centers', f'expected {size} numbers per ball (an {m} x 2 '
                              f'matrix, row-major) for {len(ball_radii)} balls, got '
                              f'{len(ball_centers)}')
        centers = np.array(ball_centers, dtype=float).reshape(len(ball_radii), m, 2)
        balls = [Ball(c, float(r)) for c, r in zip(centers, ball_radii)]
        return ParameterSet(balls, balls[0].center, geometry=geometry)
    tol = geometry_tolerance_radius(geometry, geometry_tolerance)
    balls = heading_cover(geometry, nominal_heading, heading_uncertainty, tol, ball_margin)
    return ParameterSet(balls, nominal, unconstrained=mode == 'unconstrained',
                        geometry=geometry)


def injected_matrix(p: FloatArray, a: FloatArray, b: FloatArray, f: FloatArray,
                    k: FloatArray, c: FloatArray) -> FloatArray:
    """
    Matrix of the injected system ``A(P)`` on vec(Z_1, Z_2) (docs/algorithm.md Sec. 3.7).

    The linear map is ``(Z_1, Z_2) -> (Z_1 A + (Z_1 + P Z_2) b f,
    Z_2 A + P^+ (Z_1 + P Z_2) k c)``, built by applying it to the basis matrices.
    """
    m = p.shape[0]
    pinv = np.linalg.pinv(p)
    dim = 2 * m + 4
    out = np.zeros((dim, dim))
    for j in range(dim):
        z = np.zeros(dim)
        z[j] = 1.0
        z1 = z[:2 * m].reshape(m, 2)
        z2 = z[2 * m:].reshape(2, 2)
        s = z1 + p @ z2
        d1 = z1 @ a + np.outer(s @ b, f)
        d2 = z2 @ a + np.outer(pinv @ (s @ k), c)
        out[:, j] = np.concatenate([d1.ravel(), d2.ravel()])
    return out


def sample_set(pset: ParameterSet, per_ball: int = 8, seed: int = 0) -> list[FloatArray]:
    """
    Sample P for worst-case checks: each centre, its closest approach to the singular set and
    ``per_ball`` random boundary points.
    """
    rng = np.random.default_rng(seed)
    out: list[FloatArray] = []
    balls = pset.balls or [Ball(pset.nominal, 0.0)]
    for ball in balls:
        out.append(ball.center)
        if ball.radius <= 0.0:
            continue
        u, _, vt = np.linalg.svd(ball.center)
        out.append(ball.center - ball.radius * np.outer(u[:, 1], vt[1]))
        for _ in range(per_ball):
            d = rng.standard_normal(ball.center.shape)
            out.append(ball.center + ball.radius * d / np.linalg.norm(d))
    return out


def dwell_time_bound(pset: ParameterSet, a: FloatArray, b: FloatArray, f: FloatArray,
                     k: FloatArray, c: FloatArray, lambda0: float, horizon: float = 120.0,
                     step: float = 0.05, per_ball: int = 8) -> float:
    """
    Smallest ``tau_D`` with ``||exp((lambda_0 I + A(P)) t)|| < 1`` for all ``t >= tau_D``.

    Evaluated on a sample of P (:func:`sample_set`), spectral norm on vec(Z), on a grid of
    ``step`` s. Each sample's scan stops once the norm has fallen below ``1e-3`` (the matrix is
    Hurwitz, so it then only decays); returns ``inf`` if that never happens within ``horizon``.
    """
    worst = 0.0
    steps = int(round(horizon / step))
    for p in sample_set(pset, per_ball):
        mat = injected_matrix(p, a, b, f, k, c) + lambda0 * np.eye(2 * p.shape[0] + 4)
        e_step = expm(mat * step)
        e_t = np.eye(mat.shape[0])
        last_bad = 0.0
        for i in range(1, steps + 1):
            e_t = e_t @ e_step
            norm = np.linalg.norm(e_t, 2)
            if norm >= 1.0:
                last_bad = i * step
            elif norm < 1e-3:
                break
        else:
            return math.inf
        worst = max(worst, last_bad + step if last_bad > 0 else 0.0)
    return worst
