"""
From a validated configuration to what the supervisor is built on: the geometry and P, once.

:class:`~formation_keeper.core.config.SupervisorConfig` checks each value and the relations
between values; whether the shape and the distances make a target, and whether the parameter
set misses the singular matrices, needs the geometry (``docs/algorithm.md`` Secs. 2, 5 and 7).
:func:`parameter_set_for` makes that step: it builds the nominal geometry and the parameter set
P, raising :class:`~formation_keeper.core.errors.ConfigError` by parameter. The supervisor
calls it once; a tool that only validates a file (the launcher) calls it to surface those
errors before it starts anything.
"""

from __future__ import annotations

import numpy as np

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.geometry import nominal_geometry
from formation_keeper.core.parameter_set import build_parameter_set, ParameterSet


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
