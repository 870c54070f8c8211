"""
The bases of a sweep: what agent 0 drives, drawn per trial.

``--bases`` names one or both classes (:data:`BASE_CLASSES`; ``mixed`` = both); each trial draws
one of them uniformly, then its parameters:

==========  ===================================================================================
holonomic   the paper's point, as the sweep has always run it (the default): no lag, no
            acceleration limit, the tag at the base's centre; the supervisor holonomic, driven
            by its commands (``velocity_source: command``, no lead, no acceleration limit). No
            lag is drawn for it: it is the reference of the per-base table, and
            ``--bases holonomic`` is the sweep without ``--bases``, row for row
unicycle    a differential drive (``agent0_model`` / ``base_type: unicycle``): the tag on the
            axle or ahead of it, either with probability 1/2 (``tag_offset`` ``[0, 0]`` or
            ``[x, 0]``, x uniform in 0.1-0.3 m: below the 0.2 m ``unicycle_lever`` the base
            tracks a heading, above it the tag is steered exactly), a first-order lag uniform
            in ``--base-lag`` (default 0-0.5 s) and an acceleration limit uniform in
            ``--base-acceleration`` (default 0.5-1 m/s^2); the simulated base's odometry has
            the ``odom_yaw_drift`` and ``odom_noise_std`` of ``CONFIG``
==========  ===================================================================================

The supervisor of a unicycle trial knows its base (:meth:`BaseModel.supervisor_overrides`):
``base_type: unicycle``, the drawn ``tag_offset`` and ``max_acceleration``,
``heading_source: odom`` and, when the base lags, ``velocity_source: odom`` with
``base_time_constant`` the drawn lag. **That assumes the user measured the lag** (README,
"Driving a differential-drive robot"): the sweep measures the supervisor on a base it knows,
not on one it has been told wrong. Its ``max_angular_speed`` and ``unicycle_lever`` are
``CONFIG``'s. The baselines drive the same base (``core.simulate``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from formation_keeper.core.config import BASE_TYPES, ScenarioConfig, SUPERVISOR_PARAMETERS

#: The classes ``--bases`` may name (``mixed``: both), in the order of the per-base table.
BASE_CLASSES = BASE_TYPES
#: The default: the paper's point, as the sweep has always run it.
DEFAULT_BASES = ('holonomic',)
#: Default ranges of a unicycle's lag (s, ``--base-lag``) and acceleration limit (m/s^2,
#: ``--base-acceleration``).
DEFAULT_BASE_LAG = (0.0, 0.5)
DEFAULT_BASE_ACCELERATION = (0.5, 1.0)
#: Where a tag ahead of the axle sits (m, along the heading), and how often it is on the axle.
TAG_AHEAD = (0.1, 0.3)
AXLE_TAG_PROBABILITY = 0.5
_SPECS = {s.name: s for s in SUPERVISOR_PARAMETERS}
#: The largest lag and acceleration limit the supervisor takes (its parameter bounds).
MAX_BASE_LAG = float(_SPECS['base_time_constant'].maximum or 0.0)
MAX_BASE_ACCELERATION = float(_SPECS['max_acceleration'].maximum or 0.0)


@dataclass(frozen=True)
class BaseModel:
    """
    One trial's base: its class and the parameters drawn for it.

    ``tag`` is the tag's place in the base frame (m), ``lag`` the base's first-order time
    constant (s, 0 = none), ``acceleration`` its acceleration limit (m/s^2, 0 = none).
    """

    name: str
    tag: tuple[float, float] = (0.0, 0.0)
    lag: float = 0.0
    acceleration: float = 0.0

    def columns(self) -> dict[str, Any]:
        """The base columns of the trial's rows."""
        return {'base': self.name, 'tag_x': self.tag[0], 'base_lag_s': self.lag,
                'base_acceleration': self.acceleration}

    def scenario_overrides(self, scenario: ScenarioConfig) -> dict[str, Any]:
        """The simulated base (``neighbor_sim``); its odometry's errors are ``scenario``'s."""
        if self.name == 'holonomic':
            return {}       # the paper's point: no body at all (core.simulate)
        return {'agent0_model': self.name, 'tag_offset': list(self.tag),
                'base_time_constant': self.lag, 'max_acceleration': self.acceleration,
                'odom_yaw_drift': scenario.odom_yaw_drift,
                'odom_noise_std': scenario.odom_noise_std}

    def supervisor_overrides(self) -> dict[str, Any]:
        """The supervisor's base settings: the base it drives, as the module docstring says."""
        if self.name == 'holonomic':
            return {'base_type': 'holonomic', 'tag_offset': [0.0, 0.0], 'max_acceleration': 0.0,
                    'velocity_source': 'command', 'base_time_constant': 0.0}
        return {'base_type': self.name, 'tag_offset': list(self.tag),
                'max_acceleration': self.acceleration,
                'velocity_source': 'odom' if self.lag > 0.0 else 'command',
                'heading_source': 'odom', 'base_time_constant': self.lag}


def draw_base(classes: Sequence[str], rng: np.random.Generator,
              lag: tuple[float, float] = DEFAULT_BASE_LAG,
              acceleration: tuple[float, float] = DEFAULT_BASE_ACCELERATION) -> BaseModel:
    """
    Draw a class among ``classes`` (uniformly), then its parameters (module docstring).

    The class comes from one uniform number whatever the number of classes, the parameters
    next from ``rng``: a trial drawn with ``('unicycle',)`` has the unicycle that the same trial
    has with ``mixed`` when it draws one. ``lag`` and ``acceleration`` are checked ranges.
    """
    name = classes[min(int(rng.random() * len(classes)), len(classes) - 1)]
    if name == 'holonomic':
        return BaseModel(name)
    if name != 'unicycle':
        raise ValueError(f'unknown base class {name!r}')
    on_axle = rng.random() < AXLE_TAG_PROBABILITY
    ahead = rng.uniform(*TAG_AHEAD)
    return BaseModel(name, (0.0 if on_axle else float(ahead), 0.0),
                     float(rng.uniform(*lag)), float(rng.uniform(*acceleration)))
