"""
Agent 0's body in simulation: a holonomic or unicycle base with lag, acceleration limit and tag.

The base pose ``(x, y, psi)`` moves with its actual twist ``(v_x, v_y, omega)`` in the base
frame (a unicycle has ``v_y = 0``). The actual twist follows the commanded one through a
first-order lag of time constant ``base_time_constant`` (none at 0), and its linear part changes
by at most ``max_acceleration`` m/s^2 (vector norm; none at 0). Ranges are measured from the tag,
``tag_offset`` in the base frame; ``agent0_position`` is where the tag starts and
``agent0_heading`` the base's heading at t = 0, which is the command frame's (unknown to the
supervisor, eq. 2). Integration: sub-steps of at most :data:`MAX_SUBSTEP` s, exact lag
(exponential) per sub-step, position by the mean twist at the mid heading.

:meth:`Body.odometry` is what a base reports (REP 105): yaw relative to the start, with drift
``odom_yaw_drift`` rad/s, and the twist in the base frame, each with Gaussian noise of
``odom_noise_std``.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from formation_keeper.core.config import ScenarioConfig

#: Longest integration sub-step (s).
MAX_SUBSTEP = 0.005


class Body:
    """The base of agent 0 (see the module docstring)."""

    def __init__(self, cfg: ScenarioConfig) -> None:
        self.unicycle = cfg.agent0_model == 'unicycle'
        self.time_constant = cfg.base_time_constant
        self.max_acceleration = cfg.max_acceleration
        self.tag = (float(cfg.tag_offset[0]), float(cfg.tag_offset[1]))
        self.yaw_drift = cfg.odom_yaw_drift
        self.odom_noise = cfg.odom_noise_std
        self.psi0 = float(cfg.agent0_heading)
        self.psi = self.psi0
        tx, ty = self._tag_world()
        self.x = float(cfg.agent0_position[0]) - tx
        self.y = float(cfg.agent0_position[1]) - ty
        #: The actual twist ``[v_x, v_y, omega]`` in the base frame.
        self.twist = [0.0, 0.0, 0.0]
        self.t = 0.0

    @staticmethod
    def is_ideal(cfg: ScenarioConfig) -> bool:
        """Whether the body is the paper's point: holonomic, no lag, no acceleration limit."""
        return (cfg.agent0_model == 'holonomic' and cfg.base_time_constant == 0.0
                and cfg.max_acceleration == 0.0)

    def _tag_world(self) -> tuple[float, float]:
        c, s = math.cos(self.psi), math.sin(self.psi)
        return c * self.tag[0] - s * self.tag[1], s * self.tag[0] + c * self.tag[1]

    def tag_position(self) -> tuple[float, float]:
        """Where the tag is (world frame)."""
        tx, ty = self._tag_world()
        return self.x + tx, self.y + ty

    def advance(self, t: float, command: tuple[float, float, float]) -> None:
        """Move to time ``t`` with ``command`` ``(linear.x, linear.y, angular.z)`` held."""
        dt = t - self.t
        if dt <= 0.0:
            return
        steps = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
        h = dt / steps
        cx = float(command[0])
        cy = 0.0 if self.unicycle else float(command[1])
        cw = float(command[2])
        tau = self.time_constant
        alpha = 1.0 - math.exp(-h / tau) if tau > 0.0 else 1.0
        # The mean over a sub-step of the velocity's change, as a fraction of the change at
        # its end: of 1 - exp(-s / tau) for the
        # lag, all of it for no lag (the velocity steps with the command).
        mean = (1.0 - tau / h * alpha) / alpha if tau > 0.0 else 1.0
        amax = self.max_acceleration * h
        vx, vy, w = self.twist
        for _ in range(steps):
            dx, dy, dw = (cx - vx) * alpha, (cy - vy) * alpha, (cw - w) * alpha
            linear = mean
            if amax > 0.0:
                change = math.hypot(dx, dy)
                if change > amax:
                    dx, dy = dx * amax / change, dy * amax / change
                    linear = 0.5   # a ramp at the limit
            mx, my, mw = vx + linear * dx, vy + linear * dy, w + mean * dw
            mid = self.psi + 0.5 * mw * h
            c, s = math.cos(mid), math.sin(mid)
            self.x += (c * mx - s * my) * h
            self.y += (s * mx + c * my) * h
            self.psi += mw * h
            vx, vy, w = vx + dx, vy + dy, w + dw
        self.twist = [vx, vy, w]
        self.t = t

    def tag_at(self, t: float, command: tuple[float, float, float]) -> tuple[float, float]:
        """Where the tag will be at ``t >= self.t`` with ``command`` held (state unchanged)."""
        ahead = copy.copy(self)
        ahead.twist = list(self.twist)
        ahead.advance(t, command)
        return ahead.tag_position()

    def odometry(self, rng: np.random.Generator | None = None
                 ) -> tuple[float, float, float, float]:
        """``(yaw, v_x, v_y, omega)`` as the base reports them now (see the module docstring)."""
        yaw = self.psi - self.psi0 + self.yaw_drift * self.t
        vx, vy, w = self.twist
        if self.odom_noise > 0.0 and rng is not None:
            n = rng.normal(0.0, self.odom_noise, 4)
            # A differential drive reports v_y = 0 exactly.
            yaw, vx, w = yaw + n[0], vx + n[1], w + n[3]
            vy = vy if self.unicycle else vy + n[2]
        return yaw, vx, vy, w
