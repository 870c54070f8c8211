r"""
The oracle: proportional control toward the true target, the information limit of the problem.

It knows what the supervisor must not: the neighbours' positions relative to agent 0, the
formation's motion and its own heading ``theta``. With the least-squares target ``x*`` (eq. 5;
a formation-fixed point: it moves with the formation, eq. 6, and turns with it on a path with
``formation_rotates``) and the target's velocity ``v*`` it commands, in the world frame,

.. math::

    w = v^* + k_p (x^*(t) - x_0), \qquad
    u_0 = R(\theta)^T \operatorname{sat}_{v_{max}}(w),

so without saturation ``x_0 - x*`` decays as ``exp(-k_p t)`` (the simulator holds each command
for one control period ``h``, ``1 / control_rate``; the discrete closed loop contracts by
``1 - k_p h`` per tick). On a constant velocity the feed-forward is ``v`` itself
(``Truth.point_velocity``). On a path (``path_segments``) it is the target's mean velocity over
the hold, :math:`v^* = (x^*(t + h) - x^*(t)) / h`, so that ``x_0 - x*`` at the ticks contracts
by exactly ``1 - k_p h`` whatever the path does inside a hold. (The velocity at the middle of
the hold, :math:`v^*(t + h/2)`, used before, is exact only to ``O((omega h)^2)`` on an arc, and
a stop or a go falling inside a hold left a lag of up to ``s h / 2``: on two trials of the
sweep's stop-and-go class, at 21 and 84 Hz, a steady RMS of 1.7 and 0.56 mm.)
``k_p = 2/s`` (:data:`ORACLE_GAIN`): fast (5 cm from 1 m in 1.5 s, and the 2 m/s limit binds
beyond 1 m), yet ``k_p h <= 0.2`` at the slowest control rate swept (10 Hz), far from the
chattering limit ``k_p h = 1`` (deadbeat) and from instability at ``k_p h = 2``. The speed limit
is the supervisor's ``max_speed``. Ranges are accepted and ignored. Deterministic.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.geometry import least_squares_target
from formation_keeper.core.scenario import Truth
from formation_keeper.core.types import Command, Status

FloatArray = NDArray[np.float64]

#: Proportional gain k_p of the oracle, 1/s (see the module docstring).
ORACLE_GAIN = 2.0


class OracleController:
    """
    Feed-forward of the target's velocity plus a proportional step toward it, saturated.

    Knows: the truth (:class:`Truth`: neighbour positions, the formation's motion, agent 0's
    position and heading), the desired distances and the control period. Uses no range.
    """

    def __init__(self, truth: Truth, config: SupervisorConfig, gain: float = ORACLE_GAIN
                 ) -> None:
        if not gain > 0.0:
            raise ValueError(f'gain must be positive, got {gain}')
        self.truth = truth
        self.gain = gain
        self.max_speed = config.max_speed
        self.half_period = 0.5 / config.control_rate
        #: Whether the formation follows a path (feed-forward: the mean velocity of a hold).
        self.on_path = bool(truth.cfg.path_segments)
        desired = np.array(config.desired_distances, dtype=float)
        nbrs = truth.neighbors(0.0)
        # The formation is rigid: the target is a formation-fixed point (eq. 6).
        self._target0 = least_squares_target(nbrs, desired)

    def target(self, t: float) -> FloatArray:
        """The least-squares target ``x*`` at time ``t`` (world frame)."""
        result: FloatArray = self.truth.follow(self._target0[None, :], np.array([t]))[0]
        return result

    def add_range(self, link: int, t: float, value: float) -> str:
        """Ignore a range sample (the oracle needs none)."""
        return 'ignored'

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """Command ``R(theta)^T sat(v* + k_p (x* - x_0))`` in agent 0's frame."""
        truth = self.truth
        x0 = truth.x0  # the simulator advances the truth to t before calling update
        target = self.target(t)
        if self.on_path:
            # The mean velocity over the hold: exact for a jump of speed inside it too.
            feed_forward = (self.target(t + 2.0 * self.half_period) - target) / (
                2.0 * self.half_period)
        else:
            feed_forward = truth.point_velocity(self._target0, t + self.half_period)
        world = feed_forward + self.gain * (target - x0)
        saturated = False
        speed = math.hypot(float(world[0]), float(world[1]))
        if self.max_speed > 0.0 and speed > self.max_speed:
            world = world * (self.max_speed / speed)
            saturated = True
        return Command(t, truth.rot.T @ world, Status.OK, saturated=saturated)
