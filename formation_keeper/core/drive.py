r"""
Agent 0's base, seen from the controller: from the tag's velocity to a base command, and back.

The supervisor's command ``u_0`` (eq. 11) is the velocity of the point whose ranges it measures,
the UWB tag, in agent 0's *command frame*: the base frame at the start, whose heading ``theta``
in the formation frame is unknown and covered by the parameter set (eq. 2). A real base turns
(a differential drive must), so this module needs the base's heading relative to that frame,
``dpsi`` (from odometry: the yaw relative to the first message; or the integral of the robot's
own angular commands), and maps (docs/algorithm.md Sec. 11):

* **holonomic** base: ``(linear.x, linear.y) = u_0`` (the paper; the base does not turn).
* **unicycle** (differential drive, ``linear.x`` and ``angular.z`` only): the *off-axis point*
  (near-identity) transform. A point ``c = (c_x, c_y)`` of the base frame moves at
  ``R(psi) [v - omega c_y, omega c_x]``, so with ``w = R(-dpsi) u_0``::

      omega = w_y / c_x,   v = w_x + omega c_y

  moves it exactly at ``u_0``. ``c`` is the tag when it is at least ``unicycle_lever`` ahead of
  (or behind) the axle, so the tag moves exactly as commanded; closer to the axle the steered
  point is ``unicycle_lever`` ahead: the base then turns towards ``u_0`` at
  ``|u_0| sin(error) / lever`` while driving its projection on the heading (heading
  tracking; the heading's equilibrium along ``u_0`` is the stable one). ``v`` and ``omega``
  are scaled down together to ``max_speed`` and ``max_angular_speed`` (the direction of the
  steered point's motion is kept), then ``linear.x`` is held to ``max_acceleration``.

What drove the tag is what the estimator must see (its input is the rate of the tag's velocity,
eq. 26): :meth:`Drive.command` returns it with the base command, either the velocity the command
gives the tag, ``R(dpsi) [v - omega t_y, omega t_x]`` at the tag ``t``, or, with
``velocity_source: odom``, the tag velocity of the latest odometry twist (the honest input when
the base lags, limits or is stopped). :class:`DrivenController` gives the baselines the same
base.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.types import Command, Controller, Verdict

FloatArray = NDArray[np.float64]
Twist = tuple[float, float, float]

#: The zero base command.
ZERO_TWIST: Twist = (0.0, 0.0, 0.0)


class Odometry(NamedTuple):
    """One odometry sample: time, yaw (rad, odom frame) and the twist in the base frame."""

    t: float
    yaw: float
    vx: float
    vy: float
    wz: float


def tag_velocity(vx: float, vy: float, wz: float, tag: tuple[float, float]) -> tuple[float, float]:
    """Velocity of the base-frame point ``tag`` when the base moves at ``(vx, vy, wz)``."""
    return vx - wz * tag[1], vy + wz * tag[0]


def rotate(angle: float, x: float, y: float) -> tuple[float, float]:
    """``R(angle) [x, y]``."""
    c, s = math.cos(angle), math.sin(angle)
    return c * x - s * y, s * x + c * y


class Drive:
    """
    The base model of one controller: heading, odometry intake and the mapping of the module
    docstring. ``ideal`` is true for a holonomic base driven by its own commands (the paper):
    then the command is ``u_0`` itself and the supervisor's arithmetic is unchanged.
    """

    def __init__(self, config: SupervisorConfig) -> None:
        self.unicycle = config.base_type == 'unicycle'
        self.tag = (float(config.tag_offset[0]), float(config.tag_offset[1]))
        lever = config.unicycle_lever
        #: The point the unicycle steers (base frame).
        self.control_point = (self.tag[0] if abs(self.tag[0]) >= lever else lever,
                              self.tag[1])
        self.max_speed = config.max_speed
        self.max_angular_speed = config.max_angular_speed
        self.max_acceleration = config.max_acceleration
        self.lead = config.base_time_constant
        self.from_odom = config.velocity_source == 'odom'
        self.heading_from_odom = self.unicycle and config.heading_source == 'odom'
        #: Whether control needs odometry (and stops when it goes stale).
        self.needs_odom = self.from_odom or self.heading_from_odom
        self.ideal = not self.unicycle and not self.from_odom and self.lead == 0.0
        self.received = 0
        self.invalid = 0
        self.out_of_order = 0
        self.reset()

    def reset(self) -> None:
        """Forget the odometry and the heading (the counters survive)."""
        self._odom: Odometry | None = None
        self._yaw_ref = math.nan
        self._heading = 0.0
        self._last: Twist = ZERO_TWIST

    # ------------------------------------------------------------------------ odometry
    def add_odometry(self, t: float, yaw: float, vx: float, vy: float, wz: float) -> Verdict:
        """Offer one odometry sample taken at ``t``; non-finite or older ones are refused."""
        self.received += 1
        if not all(math.isfinite(x) for x in (t, yaw, vx, vy, wz)):
            self.invalid += 1
            return Verdict.INVALID
        if self._odom is not None and t < self._odom.t:
            self.out_of_order += 1
            return Verdict.OUT_OF_ORDER
        if math.isnan(self._yaw_ref):
            self._yaw_ref = yaw
        self._odom = Odometry(t, yaw, vx, vy, wz)
        return Verdict.ACCEPTED

    def ready(self) -> bool:
        """Whether control can run: odometry has arrived if it is needed."""
        return not self.needs_odom or self._odom is not None

    def odom_age(self, t: float) -> float:
        """Seconds since the latest odometry sample (inf before the first)."""
        return math.inf if self._odom is None else t - self._odom.t

    def stale(self, t: float, timeout: float) -> bool:
        """Whether needed odometry is older than ``timeout`` (or has not arrived)."""
        return self.needs_odom and not self.odom_age(t) <= timeout

    @property
    def heading(self) -> float:
        """``dpsi``: the base's heading relative to the command frame (rad)."""
        if self.heading_from_odom:
            return 0.0 if self._odom is None else self._odom.yaw - self._yaw_ref
        return self._heading if self.unicycle else 0.0

    # ------------------------------------------------------------------------- command
    def hold(self) -> None:
        """A zero command goes out this tick (waiting, stale): the base stops turning."""
        self._last = ZERO_TWIST

    def command(self, u0: FloatArray, h: float,
                rate: FloatArray | None = None) -> tuple[Twist, FloatArray]:
        """
        The base command for ``u_0`` after a step of ``h`` s, and the tag velocity that drives
        the estimator (command frame): what the command gives the tag, or the odometry's.

        ``rate`` (``du_0/dt`` over the step) makes the command lead by ``base_time_constant``:
        a base with that lag then moves the tag at ``u_0``, which is what E is told.
        """
        if self.unicycle and not self.heading_from_odom:
            self._heading += self._last[2] * h   # the angular command held over the step
        dpsi = self.heading
        ux, uy = float(u0[0]), float(u0[1])
        if self.lead > 0.0 and rate is not None:
            twist = self._map(ux + self.lead * float(rate[0]), uy + self.lead * float(rate[1]),
                              dpsi, h)
            # The lead is there to make the lagging base move as the command without it would.
            plain = self._map(ux, uy, dpsi, h)
        else:
            twist = plain = self._map(ux, uy, dpsi, h)
        self._last = twist
        if self.from_odom:
            odom = self._odom
            base = (0.0, 0.0) if odom is None else tag_velocity(odom.vx, odom.vy, odom.wz,
                                                               self.tag)
        else:
            base = tag_velocity(*plain, self.tag)
        return twist, np.array(rotate(dpsi, *base))

    def _map(self, ux: float, uy: float, dpsi: float, h: float) -> Twist:
        """The base command that moves the steered point at ``(ux, uy)`` (command frame)."""
        if not self.unicycle:
            speed = math.hypot(ux, uy)
            if self.max_speed > 0.0 and speed > self.max_speed:
                ux, uy = ux * self.max_speed / speed, uy * self.max_speed / speed
            return ux, uy, 0.0
        wx, wy = rotate(-dpsi, ux, uy)
        cx, cy = self.control_point
        omega = wy / cx
        if abs(omega) > self.max_angular_speed:
            omega = math.copysign(self.max_angular_speed, omega)
        v = wx + omega * cy
        if self.max_speed > 0.0 and abs(v) > self.max_speed:
            v = math.copysign(self.max_speed, v)
        if self.max_acceleration > 0.0 and h > 0.0:
            dv = self.max_acceleration * h
            v = min(max(v, self._last[0] - dv), self._last[0] + dv)
        return v, 0.0, omega


class DrivenController:
    """
    A controller whose command ``u_0`` (command frame) goes through a :class:`Drive`: how the
    baselines get the same base as the supervisor. Odometry is passed on to the drive; a
    controller with an ``applied(velocity)`` method (the EKF bank, whose prediction integrates
    its command) is told the tag velocity that the base gets, as the supervisor's E is.
    """

    def __init__(self, controller: Controller, drive: Drive) -> None:
        self.controller = controller
        self.drive = drive
        self._t_prev = math.nan
        self._u_prev = np.zeros(2)
        self._applied = getattr(controller, 'applied', None)

    def add_range(self, link: int, t: float, value: float) -> str:
        """Offer one range sample to the wrapped controller."""
        return self.controller.add_range(link, t, value)

    def add_odometry(self, t: float, yaw: float, vx: float, vy: float, wz: float) -> Verdict:
        """Offer one odometry sample to the drive."""
        return self.drive.add_odometry(t, yaw, vx, vy, wz)

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """The wrapped controller's tick, its command mapped to the base."""
        cmd = self.controller.update(t, ranges)
        h = 0.0 if math.isnan(self._t_prev) else max(t - self._t_prev, 0.0)
        self._t_prev = t
        u_prev, self._u_prev = self._u_prev, cmd.velocity
        if not np.any(cmd.velocity) or not self.drive.ready():
            self.drive.hold()
            return cmd._replace(twist=ZERO_TWIST)
        rate = (cmd.velocity - u_prev) / h if h > 0.0 else None
        twist, moved = self.drive.command(cmd.velocity, h, rate)
        if self._applied is not None:
            self._applied(moved)
        return cmd._replace(twist=twist)

    def __getattr__(self, name: str) -> object:
        return getattr(self.controller, name)
