"""
The truth of a scenario: neighbours in formation (eq. 1) and agent 0 as a kinematic point (eq. 2).

Neighbours move as ``x_i(t) = x_i(0) + integral of v``, with ``v`` constant (the paper) or
piecewise constant (a manoeuvre, beyond the paper). Agent 0 follows ``dx_0/dt = R(theta) u_0``:
its velocity command is given in its own frame, rotated by a heading ``theta`` that the
supervisor does not know. Commands are held between control ticks (zero-order hold).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import ScenarioConfig, SupervisorConfig
from formation_keeper.core.geometry import cross2, rotation

FloatArray = NDArray[np.float64]


class Truth:
    """Positions of every agent over time, advanced by agent 0's commands."""

    def __init__(self, cfg: ScenarioConfig,
                 velocity_changes: Sequence[tuple[float, float, float]] = ()) -> None:
        self.cfg = cfg
        self.x_init = np.array(cfg.neighbor_positions, dtype=float)
        self.heading = cfg.agent0_heading
        self.rot = rotation(cfg.agent0_heading)
        self.t = 0.0
        self.x0 = np.array(cfg.agent0_position, dtype=float)
        # Piecewise-constant formation velocity: (start time, vx, vy), sorted.
        changes = [(0.0, *cfg.formation_velocity)] + sorted(
            (float(t), float(vx), float(vy)) for t, vx, vy in velocity_changes)
        self._changes = changes
        offsets = [np.zeros(2)]
        for (t0, vx, vy), (t1, _, _) in zip(changes, changes[1:]):
            offsets.append(offsets[-1] + np.array([vx, vy]) * (t1 - t0))
        self._offsets = offsets
        self._starts = np.array([c[0] for c in changes])

    def formation_velocity(self, t: float) -> FloatArray:
        """``v`` at time ``t``."""
        i = int(np.searchsorted(self._starts, t, side='right') - 1)
        _, vx, vy = self._changes[max(i, 0)]
        return np.array([vx, vy])

    def displacement(self, t: float) -> FloatArray:
        """``integral_0^t v``: how far the formation has moved."""
        i = max(int(np.searchsorted(self._starts, t, side='right') - 1), 0)
        t0, vx, vy = self._changes[i]
        return self._offsets[i] + np.array([vx, vy]) * (t - t0)

    def displacements(self, times: FloatArray) -> FloatArray:
        """:meth:`displacement` at many times at once ((N, 2))."""
        times = np.asarray(times, dtype=float)
        idx = np.maximum(np.searchsorted(self._starts, times, side='right') - 1, 0)
        starts = self._starts[idx]
        vel = np.array([[c[1], c[2]] for c in self._changes])[idx]
        offsets = np.array(self._offsets)[idx]
        return offsets + vel * (times - starts)[:, None]

    def neighbors(self, t: float) -> FloatArray:
        """Neighbour positions (n x 2) at time ``t``."""
        return self.x_init + self.displacement(t)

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
