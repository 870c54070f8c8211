"""
From a validated configuration to what the supervisor is built on: the geometry and P, once.

:class:`~formation_keeper.core.config.SupervisorConfig` checks each value and the relations
between values; whether the shape and the distances make a target, and whether the parameter
set misses the singular matrices, needs the geometry (``docs/algorithm.md`` Secs. 2, 5 and 7).
:func:`parameter_set_for` makes that step: it builds the nominal geometry and the parameter set
P, raising :class:`~formation_keeper.core.errors.ConfigError` by parameter. The supervisor
calls it once; a tool that only validates a file (the launcher) calls it to surface those
errors before it starts anything. :func:`dwell_time_bound_of` evaluates the paper's dwell-time
condition for P and one set of gains. :func:`carry_estimate` takes the estimate ``Ĝ`` over to
the P of a new shape when the shape changes while running (Sec. 9.10).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.discretisation import Gains
from formation_keeper.core.geometry import nominal_geometry, NominalGeometry, rotation
from formation_keeper.core.linear import B, C
from formation_keeper.core.parameter_set import build_parameter_set, dwell_time_bound, ParameterSet

FloatArray = NDArray[np.float64]

# The dwell-time scan's horizon and step scale with 1 / lambda, as the transients do: at least
# 120 s and 0.05 s, which is what lambda = 0.6 needs (docs/algorithm.md Sec. 5.7).
DWELL_SCAN_HORIZON = (120.0, 72.0)   # s: max(120, 72 / lambda)
DWELL_SCAN_STEP = (0.05, 0.03)       # s: max(0.05, 0.03 / lambda)


def shape_geometry(config: SupervisorConfig) -> NominalGeometry:
    """
    The nominal geometry of ``config``: the checks of the shape, without P (microseconds).

    Raises ConfigError for co-linear nominal neighbours and n = 2 circles that do not meet;
    what is left to :func:`parameter_set_for` is the cover (a ``geometry_tolerance`` too large
    for the shape's ``sigma_min``, the explicit balls).
    """
    return nominal_geometry(np.array(config.nominal_neighbor_positions),
                            np.array(config.desired_distances), config.target_side)


def parameter_set_for(config: SupervisorConfig) -> ParameterSet:
    """The parameter set P of ``config`` (raises ConfigError naming the parameter at fault)."""
    geometry = shape_geometry(config)
    return build_parameter_set(
        geometry, nominal_heading=config.nominal_heading,
        heading_uncertainty=config.heading_uncertainty,
        geometry_tolerance=config.geometry_tolerance, ball_margin=config.ball_margin,
        mode=config.parameter_set, ball_centers=config.ball_centers,
        ball_radii=config.ball_radii)


def dwell_time_bound_of(pset: ParameterSet, gains: Gains) -> float:
    """
    Smallest ``tau_D`` meeting the paper's condition for P and the constants of ``gains``.

    :func:`~formation_keeper.core.parameter_set.dwell_time_bound` with the injected system of
    ``gains`` (f, k, lambda_0) and a scan scaled to its lambda (:data:`DWELL_SCAN_HORIZON`).
    """
    horizon = max(DWELL_SCAN_HORIZON[0], DWELL_SCAN_HORIZON[1] / gains.margin)
    step = max(DWELL_SCAN_STEP[0], DWELL_SCAN_STEP[1] / gains.margin)
    return dwell_time_bound(pset, gains.estimator.a, B, gains.estimator.f, gains.controller.k, C,
                            gains.rate, horizon=horizon, step=step)


def carry_estimate(g_hat: FloatArray, old: ParameterSet, new: ParameterSet) -> FloatArray:
    """
    The estimate ``Ĝ`` for the parameter set ``new`` of a new shape, given ``Ĝ`` in ``old``.

    ``Ĝ`` stays if ``G_f`` is unchanged (a change of the distances alone, n >= 3) and
    ``new`` holds it. Otherwise what ``Ĝ`` has learnt is the heading of agent 0's frame
    (``G = G_f R(phi)``, docs/algorithm.md Sec. 2): ``phi`` is the rotation that brings the
    old ``G_f`` nearest to ``Ĝ`` (orthogonal Procrustes in the plane: ``R^T G_f^T Ĝ`` has the
    largest trace at ``phi = atan2(m21 - m12, m11 + m22)``, ``M = G_f^T Ĝ``), and the new
    estimate is the new ``G_f R(phi)``, moved onto the nearest ball of ``new`` if it lies
    outside all of them. Without a geometry (a set built from bare balls), ``Ĝ`` if ``new``
    holds it, else the new nominal.
    """
    if old.geometry is None or new.geometry is None:
        return g_hat if new.contains(g_hat) else new.nominal.copy()
    if np.array_equal(old.geometry.g_formation, new.geometry.g_formation) and \
            new.contains(g_hat):
        return g_hat
    m = old.geometry.g_formation.T @ g_hat
    phi = math.atan2(float(m[1, 0] - m[0, 1]), float(m[0, 0] + m[1, 1]))
    g = new.geometry.g_formation @ rotation(phi)
    if new.contains(g):
        return np.asarray(g, dtype=float)
    # The nearest ball, and the point of it nearest to g (a hair inside its surface).
    ball = min(new.balls, key=lambda b: float(np.linalg.norm(g - b.center)) - b.radius)
    offset = g - ball.center
    return np.asarray(ball.center + offset * (ball.radius * (1.0 - 1e-9)
                                             / float(np.linalg.norm(offset))), dtype=float)
