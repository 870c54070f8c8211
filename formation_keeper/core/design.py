"""
From a validated configuration to what the supervisor is built on: the geometry and P, once.

:class:`~formation_keeper.core.config.SupervisorConfig` checks each value and the relations
between values; whether the shape and the distances make a target, and whether the parameter
set misses the singular matrices, needs the geometry (``docs/algorithm.md`` Secs. 2, 5 and 7).
:func:`parameter_set_for` makes that step: it builds the nominal geometry and the parameter set
P, raising :class:`~formation_keeper.core.errors.ConfigError` by parameter. The supervisor
calls it once; a tool that only validates a file (the launcher) calls it to surface those
errors before it starts anything. :func:`dwell_time_bound_of` evaluates the paper's dwell-time
condition for P and one set of gains.
"""

from __future__ import annotations

import numpy as np

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.discretisation import Gains
from formation_keeper.core.geometry import nominal_geometry
from formation_keeper.core.linear import B, C
from formation_keeper.core.parameter_set import build_parameter_set, dwell_time_bound, ParameterSet

# The dwell-time scan's horizon and step scale with 1 / lambda, as the transients do: at least
# 120 s and 0.05 s, which is what lambda = 0.6 needs (docs/algorithm.md Sec. 5.7).
DWELL_SCAN_HORIZON = (120.0, 72.0)   # s: max(120, 72 / lambda)
DWELL_SCAN_STEP = (0.05, 0.03)       # s: max(0.05, 0.03 / lambda)


def parameter_set_for(config: SupervisorConfig) -> ParameterSet:
    """The parameter set P of ``config`` (raises ConfigError naming the parameter at fault)."""
    geometry = nominal_geometry(np.array(config.nominal_neighbor_positions),
                                np.array(config.desired_distances), config.target_side)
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
