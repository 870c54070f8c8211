"""
Headless closed-loop simulation: truth, noisy asynchronous ranges, a controller, metrics.

Each link samples at ``range_rate`` with its own random phase; samples are corrupted by the
scenario's :class:`NoiseModel` and offered to the controller in time order, then the controller
ticks at its ``control_rate`` (with the scenario's ``tick_on_range``, also at each range's
arrival, as the node does: :func:`range_tick_times`) and its command is held until the next
tick. Runs are seeded and deterministic.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.body import Body
from formation_keeper.core.config import ScenarioConfig, SupervisorConfig
from formation_keeper.core.drive import Drive, DrivenController
from formation_keeper.core.metrics import DEFAULT_THRESHOLD, run_metrics
from formation_keeper.core.noise import NoiseModel
from formation_keeper.core.scenario import Truth
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Controller

FloatArray = NDArray[np.float64]


@dataclass
class SimResult:
    """Time series of a run (one row per control tick) and its metrics."""

    t: FloatArray
    agent0: FloatArray            # (N, 2) world frame
    neighbors: FloatArray         # (N, n, 2)
    ranges_true: FloatArray       # (N, n)
    range_error: FloatArray       # (N,) truth-based norm
    velocity: FloatArray          # (N, 2) command, agent 0's frame
    status: list[str]
    switch_times: list[float]
    g_hat: FloatArray             # (N, n_e * 2) flattened estimate (NaN for baselines)
    monitor_signal: FloatArray    # (N,)
    metrics: dict[str, Any] = field(default_factory=dict)
    target: FloatArray | None = None   # (N, 2) least-squares target, if requested
    yaw: FloatArray | None = None      # (N,) base heading (world), with a base model

    def columns(self) -> dict[str, FloatArray]:
        """Flat named columns for CSV/NPZ output."""
        out: dict[str, FloatArray] = {'t': self.t, 'x0': self.agent0[:, 0],
                                      'y0': self.agent0[:, 1]}
        for i in range(self.neighbors.shape[1]):
            out[f'x{i + 1}'] = self.neighbors[:, i, 0]
            out[f'y{i + 1}'] = self.neighbors[:, i, 1]
            out[f'range_true_{i + 1}'] = self.ranges_true[:, i]
        if self.yaw is not None:
            out['yaw0'] = self.yaw
        out['range_error'] = self.range_error
        out['ux'] = self.velocity[:, 0]
        out['uy'] = self.velocity[:, 1]
        for j in range(self.g_hat.shape[1]):
            out[f'ghat_{j}'] = self.g_hat[:, j]
        out['monitor_signal'] = self.monitor_signal
        out['switched'] = np.isin(self.t, np.array(self.switch_times)).astype(float)
        return out


def sample_schedule(n: int, rate: float, duration: float,
                    rng: np.random.Generator) -> tuple[FloatArray, NDArray[np.int64]]:
    """Sample times and links of every range sample, sorted by time (random phase per link)."""
    period = 1.0 / rate
    count = int(np.floor(duration * rate)) + 1
    phases = rng.random(n) * period
    times = (np.arange(count)[None, :] * period + phases[:, None]).ravel()
    links = np.repeat(np.arange(n), count)
    order = np.argsort(times, kind='stable')
    times, links = times[order], links[order]
    keep = times <= duration
    return times[keep], links[keep].astype(np.int64)


def range_tick_times(arrivals: FloatArray, period: float, duration: float) -> FloatArray:
    """
    Tick times of a supervisor that ticks at each range's arrival (``arrivals``, s) and on
    its control timer of ``period`` only after a period without a tick, from 0 to
    ``duration``: the node's ``tick_on_range`` (docs/algorithm.md Sec. 9.1).
    """
    out = [0.0]
    last = 0.0
    for a in np.unique(arrivals[arrivals <= duration]).tolist():
        while a - last > period:
            last += period
            out.append(last)
        if a > last:
            out.append(a)
            last = a
    while duration - last >= period:
        last += period
        out.append(last)
    return np.array(out)


class _Wire:
    """
    The body behind a wire: a command takes effect ``delay`` s after it was sent (the
    ``transport_delay`` of the scenario), and :meth:`advance` applies each in turn.
    """

    def __init__(self, body: Body, delay: float) -> None:
        self.body = body
        self.delay = delay
        self.twist = (0.0, 0.0, 0.0)
        self.pending: deque[tuple[float, tuple[float, float, float]]] = deque()

    def advance(self, t: float) -> None:
        """Move the body to ``t``, switching commands as they arrive."""
        body, pending = self.body, self.pending
        while pending and pending[0][0] <= t:
            t_arrival, twist = pending.popleft()
            body.advance(t_arrival, self.twist)
            self.twist = twist
        body.advance(t, self.twist)

    def send(self, t: float, twist: tuple[float, float, float]) -> None:
        """A command sent at ``t``."""
        if self.delay > 0.0:
            self.pending.append((t + self.delay, twist))
        else:
            self.twist = twist


def noise_model(cfg: ScenarioConfig) -> NoiseModel:
    """The :class:`NoiseModel` a scenario describes."""
    return NoiseModel(cfg.noise_std, cfg.noise_bound, cfg.outlier_rate, cfg.outlier_min,
                      cfg.outlier_max, cfg.dropout_rate, cfg.range_bias)


def simulate(scenario: ScenarioConfig, supervisor: SupervisorConfig, duration: float,
             seed: int | None = None, threshold: float = DEFAULT_THRESHOLD,
             controller: Controller | None = None,
             controller_factory: Callable[[Truth], Controller] | None = None,
             velocity_changes: Sequence[tuple[float, float, float]] = (),
             range_hook: Callable[[FloatArray, NDArray[np.int64], FloatArray], FloatArray]
             | None = None,
             base_hook: Callable[[float, tuple[float, float, float]],
                                 tuple[float, float, float]] | None = None,
             track_target: bool = False) -> SimResult:
    """
    Run one closed-loop scenario for ``duration`` s and return its :class:`SimResult`.

    ``seed`` overrides the scenario's seed. ``controller`` (or ``controller_factory``, given the
    truth, for baselines that cheat) replaces the supervisor. The neighbours follow the
    scenario's path (:class:`Truth`), or ``velocity_changes`` (``(start time, vx, vy)``:
    piecewise-constant velocities; not with a path). ``range_hook(times, links, y)`` may
    rewrite the measured ranges (fault injection); ``base_hook(t, twist)`` what the base does
    with the command issued at ``t`` (an e-stop: zero; it implies the base model of the loop).
    ``track_target`` also records the least-squares target (slower; for convergence-rate
    tests).
    """
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    truth = Truth(scenario, velocity_changes)
    if controller is None:
        controller = controller_factory(truth) if controller_factory else Supervisor(supervisor)
    # A base model (a unicycle, lag, an acceleration limit, odometry): agent 0 is a Body, fed
    # its odometry at every tick, and a baseline drives it through the supervisor's Drive.
    # Without one the loop below is the paper's point, integrated in closed form.
    drive = Drive(supervisor)
    body = None
    delay, jitter = scenario.transport_delay, scenario.tick_jitter
    if base_hook is not None or delay > 0.0 or jitter > 0.0 or \
            not (Body.is_ideal(scenario) and drive.ideal):
        body = Body(scenario)
        if not isinstance(controller, Supervisor) and not drive.ideal:
            controller = DrivenController(controller, drive)
    odom_rng = np.random.default_rng([scenario.seed if seed is None else seed, 105])
    add_odometry = getattr(controller, 'add_odometry', None)
    times, links = sample_schedule(scenario.n, scenario.range_rate, duration, rng)
    offsets = noise_model(scenario).corrupt(np.zeros(times.shape[0]), links, rng)
    if range_hook is not None:
        offsets = range_hook(times, links, offsets)
    desired = np.array(supervisor.desired_distances)
    dt = 1.0 / supervisor.control_rate
    grid = (range_tick_times(times[~np.isnan(offsets)] + delay, dt, duration).tolist()
            if scenario.tick_on_range else None)
    ticks = int(np.floor(duration / dt + 1e-9)) + 1 if grid is None else len(grid)
    n = scenario.n
    nbrs = np.empty((ticks, n, 2))
    monitor = np.full(ticks, np.nan)
    sup = controller if isinstance(controller, Supervisor) else None
    status: list[str] = []
    switch_times: list[float] = []
    j = 0
    n_samples = times.shape[0]
    # The neighbours' motion does not depend on the control: their positions at every sample
    # time are computed at once, in closed form on any path; only agent 0's position is
    # integrated in the loop, in floats (a numpy call per tick costs more than the arithmetic).
    # A baseline built from the truth reads it during the run, so the truth object is then
    # kept up to date at every tick.
    sample_xy = truth.sample_positions(times, links).tolist()
    times_l = times.tolist()
    links_l = links.tolist()
    offsets_l = offsets.tolist()
    r00, r01, r10, r11 = truth.rot.ravel().tolist()
    x0x, x0y = truth.x0.tolist()
    t_hold = truth.t
    c0 = c1 = 0.0
    keep_truth = controller_factory is not None
    xs: list[float] = []
    ys: list[float] = []
    cmds: list[list[float]] = []
    g_hats: list[FloatArray] = []
    add_range = controller.add_range
    update = controller.update
    hypot = math.hypot
    yaws: list[float] = []
    tick_times: list[float] = []
    wire = _Wire(body, delay) if body is not None else None
    arriving: deque[tuple[float, int, float]] = deque()   # ranges on the wire
    lateness = (np.random.default_rng([scenario.seed if seed is None else seed, 13])
                .uniform(0.0, jitter, ticks).tolist() if jitter > 0.0 else None)
    for tick in range(ticks):
        t = tick * dt if grid is None else grid[tick]
        if lateness is not None:
            t = max(t + lateness[tick], tick_times[-1] + 1e-6 if tick_times else 0.0)
        if wire is None:
            # World velocity of agent 0 over the hold interval (its command frame is rotated).
            vx = r00 * c0 + r01 * c1
            vy = r10 * c0 + r11 * c1
            # Offer every sample up to t, each measured where the agents were at its time.
            while j < n_samples and times_l[j] <= t:
                off = offsets_l[j]
                if off == off:  # not a dropout (NaN)
                    ts = times_l[j]
                    xi, yi = sample_xy[j]
                    add_range(links_l[j], ts, hypot(xi - x0x - vx * (ts - t_hold),
                                                    yi - x0y - vy * (ts - t_hold)) + off)
                j += 1
            x0x += vx * (t - t_hold)
            x0y += vy * (t - t_hold)
        else:
            # The same, measured from the tag where the body is at each sample's time, and
            # received transport_delay later.
            while j < n_samples and times_l[j] <= t:
                off = offsets_l[j]
                wire.advance(times_l[j])
                if off == off:
                    px, py = wire.body.tag_position()
                    xi, yi = sample_xy[j]
                    arriving.append((times_l[j] + delay, links_l[j],
                                     hypot(xi - px, yi - py) + off))
                j += 1
            wire.advance(t)
            while arriving and arriving[0][0] <= t:
                t_arrival, link, value = arriving.popleft()
                add_range(link, t_arrival, value)
            tick_times.append(t)
            x0x, x0y = wire.body.tag_position()
            yaws.append(wire.body.psi)
            if add_odometry is not None:
                add_odometry(t, *wire.body.odometry(odom_rng))
        t_hold = t
        if keep_truth:
            truth.x0 = np.array([x0x, x0y])
            truth.t = t
        cmd = update(t)
        velocity_now = cmd.velocity.tolist()
        c0, c1 = velocity_now
        if wire is not None:
            twist = cmd.base_twist()
            wire.send(t, base_hook(t, twist) if base_hook is not None else twist)
        xs.append(x0x)
        ys.append(x0y)
        cmds.append(velocity_now)
        status.append(cmd.status)
        if cmd.switched:
            switch_times.append(t)
        if sup is not None:
            g_hats.append(sup.g_hat)   # replaced, never mutated, on a switch
    truth.x0 = np.array([x0x, x0y])
    truth.t = t_hold
    agent0 = np.column_stack([xs, ys])
    velocity = np.array(cmds, dtype=float).reshape(ticks, 2)
    g_hat = (np.array([g.ravel() for g in g_hats]) if sup is not None
             else np.full((ticks, 1), np.nan))
    # The ticks' times: nominal, or as late as the jitter made them.
    tgrid_all = np.array(tick_times) if lateness is not None else \
        np.arange(ticks, dtype=float) * dt if grid is None else np.array(grid)
    nbrs[:] = truth.neighbors_at(tgrid_all)
    rel = nbrs - agent0[:, None, :]
    ranges_true = np.linalg.norm(rel, axis=2)
    err: FloatArray = np.sqrt(np.sum((ranges_true - desired[None, :])**2, axis=1))
    tgrid: FloatArray = tgrid_all
    gated = 0
    in_set = True
    if sup is not None:
        gated = sum(s.gated for s in sup.links)
        uniq = np.unique(g_hat, axis=0)
        in_set = all(sup.pset.in_cover(g.reshape(sup.n_e, 2)) for g in uniq)
        monitor[-1] = sup.snapshot().monitor_signal
    switches = len(switch_times)
    result = SimResult(tgrid, agent0, nbrs, ranges_true, err, velocity, status, switch_times,
                       g_hat, monitor)
    if body is not None:
        result.yaw = np.array(yaws)
    result.metrics = run_metrics(tgrid, err, switches, gated, in_set, threshold)
    if track_target:
        from formation_keeper.core.geometry import least_squares_target
        # The target moves with the formation (eq. 6): find it at the end (near agent 0),
        # then carry that formation-fixed point along the path.
        target_end = least_squares_target(nbrs[-1], desired, guess=agent0[-1])
        result.target = truth.carry(truth.initial(target_end, float(tgrid[-1]))[None, :],
                                    tgrid)[:, 0, :]
    return result
