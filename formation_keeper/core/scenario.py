"""
The truth of a scenario: neighbours in formation (eq. 1) and agent 0 as a kinematic point (eq. 2).

The formation moves along its path (:mod:`formation_keeper.core.path`): an offset ``p(t)`` and a
heading ``psi(t)``. With a constant velocity ``v`` (the paper) or piecewise-constant velocities
(a manoeuvre of the tests), ``p(t) = integral_0^t v`` and ``x_i(t) = x_i(0) + p(t)``. With
``path_segments`` the same holds while the shape keeps its orientation; with
``formation_rotates`` the shape also turns with the heading, about the neighbours' centroid
``c_0`` at t = 0, as a convoy does::

    x_i(t) = c_0 + p(t) + R(psi(t) - psi(0)) (x_i(0) - c_0)

(docs/algorithm.md Sec. 1). Agent 0 follows ``dx_0/dt = R(theta) u_0``: its velocity command is
given in its own frame, rotated by a heading ``theta`` that the supervisor does not know.
Commands are held between control ticks (zero-order hold).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import ScenarioConfig, SupervisorConfig
from formation_keeper.core.geometry import cross2, rotation
from formation_keeper.core.path import formation_motion

FloatArray = NDArray[np.float64]


class Truth:
    """
    Positions of every agent over time, advanced by agent 0's commands.

    The neighbours follow the scenario's path (``velocity_changes``, ``(start time, vx, vy)``,
    gives piecewise-constant velocities instead; not with a path). Formation-fixed points (a
    neighbour, the target ``x*``, eq. 6) are named by where they are at t = 0.
    """

    def __init__(self, cfg: ScenarioConfig,
                 velocity_changes: Sequence[tuple[float, float, float]] = ()) -> None:
        self.cfg = cfg
        self.x_init = np.array(cfg.neighbor_positions, dtype=float)
        self.heading = cfg.agent0_heading
        self.rot = rotation(cfg.agent0_heading)
        self.t = 0.0
        self.x0 = np.array(cfg.agent0_position, dtype=float)
        self.motion = formation_motion(cfg, velocity_changes)
        #: Whether the shape turns with the path (``formation_rotates`` and a turning path).
        self.rotates = cfg.formation_rotates and self.motion.turns
        #: ``c_0``: the centre the shape turns about.
        self.center = self.x_init.mean(axis=0)

    # ---------------------------------------------------------------- the formation's path
    def formation_velocity(self, t: float) -> FloatArray:
        """``dp/dt`` at time ``t``: the velocity of every neighbour, or of ``c_0 + p``."""
        result: FloatArray = self.motion.velocities(np.array([t]))[0]
        return result

    def formation_heading(self, t: float) -> float:
        """``psi(t)``: the path's heading (rad; constant without path_segments)."""
        return float(self.motion.headings(np.array([t]))[0])

    def displacement(self, t: float) -> FloatArray:
        """``p(t)``: how far the formation (its centroid) has moved."""
        return self.displacements(np.array([t]))[0]

    def displacements(self, times: FloatArray) -> FloatArray:
        """:meth:`displacement` at many times at once ((N, 2))."""
        return self.motion.offsets(np.asarray(times, dtype=float))

    def _turned(self, vectors: FloatArray, times: FloatArray, sign: float = 1.0) -> FloatArray:
        """Row ``k`` of ``vectors`` rotated by ``sign (psi(t_k) - psi(0))`` ((N, 2))."""
        turn = sign * (self.motion.headings(times) - self.motion.heading0)
        cos, sin = np.cos(turn), np.sin(turn)
        return np.column_stack([cos * vectors[:, 0] - sin * vectors[:, 1],
                                sin * vectors[:, 0] + cos * vectors[:, 1]])

    # -------------------------------------------------------------- formation-fixed points
    def follow(self, points: FloatArray, times: FloatArray) -> FloatArray:
        """
        Where formation-fixed points are: row ``k`` of ``points`` (where it is at t = 0) at
        ``times[k]`` ((N, 2); one point per time).
        """
        times = np.asarray(times, dtype=float)
        offsets = self.displacements(times)
        if not self.rotates:
            result: FloatArray = points + offsets
            return result
        return self.center + offsets + self._turned(points - self.center, times)

    def carry(self, points: FloatArray, times: FloatArray) -> FloatArray:
        """Formation-fixed points (``(k, 2)``, at t = 0) at every one of ``times`` ((N, k, 2))."""
        times = np.asarray(times, dtype=float)
        points = np.asarray(points, dtype=float)
        if not self.rotates:
            result: FloatArray = points[None, :, :] + self.displacements(times)[:, None, :]
            return result
        k = points.shape[0]
        flat = self.follow(np.tile(points, (times.shape[0], 1)), np.repeat(times, k))
        return flat.reshape(times.shape[0], k, 2)

    def initial(self, point: FloatArray, t: float) -> FloatArray:
        """Where the formation-fixed point that is at ``point`` at time ``t`` was at t = 0."""
        rel = np.asarray(point, dtype=float) - self.displacement(t)
        if not self.rotates:
            return rel
        return self.center + self._turned((rel - self.center)[None, :], np.array([t]), -1.0)[0]

    def point_velocity(self, point: FloatArray, t: float) -> FloatArray:
        """
        Velocity at ``t`` of the formation-fixed point that is at ``point`` at t = 0:
        ``dp/dt + omega J (x(t) - c_0 - p(t))`` (``J`` the quarter turn; ``dp/dt`` if the
        shape does not turn).
        """
        velocity = self.formation_velocity(t)
        if not self.rotates:
            return velocity
        times = np.array([t])
        rel = self._turned((np.asarray(point, dtype=float) - self.center)[None, :], times)[0]
        omega = float(self.motion.turn_rates(times)[0])
        return velocity + omega * np.array([-rel[1], rel[0]])

    # ------------------------------------------------------------------------ neighbours
    def neighbors(self, t: float) -> FloatArray:
        """Neighbour positions (n x 2) at time ``t``."""
        return self.carry(self.x_init, np.array([t]))[0]

    def neighbors_at(self, times: FloatArray) -> FloatArray:
        """Neighbour positions at many times at once ((N, n, 2))."""
        return self.carry(self.x_init, times)

    def sample_positions(self, times: FloatArray, links: NDArray[np.int64]) -> FloatArray:
        """Position of neighbour ``links[k]`` at ``times[k]`` ((N, 2)): where samples are."""
        return self.follow(self.x_init[links], times)

    # -------------------------------------------------------------------------- agent 0
    def agent0_at(self, t: float, command: FloatArray) -> FloatArray:
        """Agent 0's position at ``t >= self.t`` if ``command`` is held from ``self.t``."""
        return self.x0 + (self.rot @ command) * (t - self.t)

    def advance(self, t: float, command: FloatArray) -> None:
        """Move agent 0 to time ``t`` with ``command`` (its own frame) held."""
        self.x0 = self.agent0_at(t, command)
        self.t = t

    def ranges(self, t: float, command: FloatArray) -> FloatArray:
        """True ranges at ``t`` (within the current hold interval)."""
        return np.linalg.norm(self.neighbors(t) - self.agent0_at(t, command)[None, :], axis=1)


def range_error_norm(neighbors: FloatArray, x0: FloatArray, desired: FloatArray) -> float:
    """``sqrt(sum_i (||x_i - x_0|| - d_i)^2)``: the truth-based error of metrics.json."""
    r = np.linalg.norm(neighbors - x0[None, :], axis=1) - desired
    return float(math.sqrt(float(np.dot(r, r))))


def formation_scenario(shape: FloatArray, target: FloatArray, *, orientation: float = 0.0,
                       offset: Sequence[float] = (0.0, 0.0),
                       velocity: Sequence[float] = (0.0, 0.0),
                       start: Sequence[float] | None = None,
                       start_distance: float = 8.0, start_bearing: float = 0.0,
                       heading: float = 0.0, scenario_overrides: dict | None = None,
                       supervisor_overrides: dict | None = None
                       ) -> tuple[ScenarioConfig, SupervisorConfig]:
    """
    Build a consistent (truth, supervisor) pair from a formation-frame shape and target.

    The world formation is the shape rotated by ``orientation`` and shifted by ``offset``; the
    desired distances are exact (no miss-alignment) unless overridden. Agent 0 starts at
    ``start`` (world) or ``start_distance`` m from the target at ``start_bearing`` (rad).
    """
    shape = np.asarray(shape, dtype=float)
    target = np.asarray(target, dtype=float)
    rot = rotation(orientation)
    world = shape @ rot.T + np.asarray(offset, dtype=float)[None, :]
    target_world = rot @ target + np.asarray(offset, dtype=float)
    if start is None:
        start = target_world + start_distance * np.array([math.cos(start_bearing),
                                                          math.sin(start_bearing)])
    names = tuple(f'n{i + 1}' for i in range(shape.shape[0]))
    desired = tuple(float(d) for d in np.linalg.norm(shape - target[None, :], axis=1))
    scn = {'neighbor_names': list(names), 'neighbor_positions': [float(v) for v in world.ravel()],
           'formation_velocity': [float(v) for v in velocity],
           'agent0_position': [float(v) for v in start], 'agent0_heading': float(heading),
           'noise_std': 0.0}
    scn.update(scenario_overrides or {})
    sup = {'neighbor_names': list(names), 'desired_distances': list(desired),
           'nominal_neighbor_positions': [float(v) for v in shape.ravel()]}
    if shape.shape[0] == 2:
        side = cross2(shape[1] - shape[0], target - shape[0])
        sup['target_side'] = 1 if side >= 0 else -1
    sup.update(supervisor_overrides or {})
    return ScenarioConfig.from_params(scn), SupervisorConfig.from_params(sup)
