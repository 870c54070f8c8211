"""
Baseline controllers for comparison with the supervisor (never used to steer a robot).

Each implements the simulator's ``Controller`` protocol (``add_range``, ``update``) and is built
from the truth by a factory, ``make_controller(name, truth, supervisor_config)``, so a baseline
that cheats sees only what its docstring says it knows:

* ``oracle`` (:class:`OracleController`): the relative neighbour positions, the formation's
  motion on any path (the target's velocity at every instant, its turning with a rotating
  formation included) and its own heading -- the information limit;
* ``extremum_seeking`` (:class:`ExtremumSeekingController`): only the ranges, like the
  supervisor, and no model at all (sinusoidal dither on ``J = sum_i (y_i^2 - d_i^2)^2``);
* ``ekf`` (:class:`EkfController`): what the supervisor knows (the ranges, the desired
  distances, the nominal shape, the heading prior, its own commands) in a bank of extended
  Kalman filters of agent 0's position, heading and the formation velocity, with
  certainty-equivalence control; of the formation's motion only a manoeuvre model (a velocity
  that turns at a constant rate, process noise on the velocity and the heading, raised when
  the innovations show a manoeuvre), never its path.

The supervisor knows the same as the EKF bank; its estimator assumes the paper's constant
formation velocity (eq. 1).

``supervisor`` is the product itself (:class:`formation_keeper.core.supervisor.Supervisor`).
"""

from __future__ import annotations

from typing import Callable

from formation_keeper.baselines.ekf import CONSTANT_VELOCITY_TUNING, EkfController, EkfTuning
from formation_keeper.baselines.extremum_seeking import EsTuning, ExtremumSeekingController
from formation_keeper.baselines.oracle import OracleController
from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.scenario import Truth
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Controller


def _supervisor(truth: Truth, config: SupervisorConfig) -> Controller:
    return Supervisor(config)


def _oracle(truth: Truth, config: SupervisorConfig) -> Controller:
    return OracleController(truth, config)


def _extremum_seeking(truth: Truth, config: SupervisorConfig) -> Controller:
    return ExtremumSeekingController(config)


def _ekf(truth: Truth, config: SupervisorConfig) -> Controller:
    return EkfController(config)


#: Controller name -> factory ``(truth, supervisor_config) -> controller``.
CONTROLLERS: dict[str, Callable[[Truth, SupervisorConfig], Controller]] = {
    'supervisor': _supervisor,
    'oracle': _oracle,
    'extremum_seeking': _extremum_seeking,
    'ekf': _ekf,
}


def make_controller(name: str, truth: Truth, config: SupervisorConfig) -> Controller:
    """Build the controller called ``name`` (a key of :data:`CONTROLLERS`) for one run."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise FormationKeeperError(f'unknown controller {name!r}; valid: '
                                   + ', '.join(CONTROLLERS)) from None
    return factory(truth, config)


__all__ = ['CONSTANT_VELOCITY_TUNING', 'CONTROLLERS', 'EkfController', 'EkfTuning', 'EsTuning',
           'ExtremumSeekingController', 'OracleController', 'make_controller']
