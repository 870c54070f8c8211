"""
Headless closed loop of a whole formation: the leaders on their path, every follower's loop.

The single-agent loop of :func:`formation_keeper.core.simulate.simulate`, run for every
follower of a :class:`~formation_keeper.core.formation.Formation` in one process:

* **Ranges.** Each follower's links sample at ``range_rate`` with a random phase per link, and
  its noise model (``noise_std``, or its own ``follower_noise_std``; outliers and dropouts as
  configured) corrupts them, as for one agent. Follower ``k`` (file order) draws them from
  ``default_rng(seed)`` for ``k = 0`` (so that one follower is the single-agent run) and from
  ``default_rng([seed, 1, k])`` otherwise; its odometry from ``default_rng([seed, 105])``
  (``[seed, 105, k]``). A range is measured from the true positions at its sample time: a
  leader's in closed form on the path (:class:`~formation_keeper.core.scenario.Truth`), a
  follower's (its tag's) from the command it holds over the control period, interpolated
  exactly as the single-agent loop interpolates agent 0 (a point moves linearly over a hold;
  a :class:`~formation_keeper.core.body.Body` is advanced to the sample's time). All the
  formation's samples are offered in one time order.
* **Ticks.** At each control tick every follower is first moved to the tick with the command it
  held since the last one, then the followers are updated one after the other in placement
  order (:attr:`Formation.order`). A follower's samples up to the tick depend only on
  commands issued before it, so the order of the updates does not change the result; it is the
  order in which a follower's neighbours are updated before it.
* **Metrics.** Per follower, the keys of :func:`~formation_keeper.core.metrics.run_metrics` on
  its truth-based range-error norm ``sqrt(sum_i (||x_i - x_f|| - d_i)^2)`` over its own
  neighbours (moving followers included), plus the distance from its target in the shape
  (carried along the path, eq. 6) at the end. For the formation, the same keys on the worst
  follower's norm at each tick (converged when every follower is under the threshold to the end
  of the run), with the slowest follower named.

A formation of one follower that ranges to leaders only is the single-agent scenario
(:meth:`Formation.scenario_of`), and this loop gives its trajectory to the bit
(``test/test_formation.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.body import Body
from formation_keeper.core.drive import Drive
from formation_keeper.core.formation import Formation
from formation_keeper.core.geometry import rotation
from formation_keeper.core.metrics import DEFAULT_THRESHOLD, run_metrics
from formation_keeper.core.scenario import Truth
from formation_keeper.core.simulate import noise_model, sample_schedule, SimResult
from formation_keeper.core.supervisor import Supervisor

FloatArray = NDArray[np.float64]


@dataclass
class FormationResult:
    """Time series of a formation's run (one row per control tick) and its metrics."""

    formation: Formation
    t: FloatArray
    leaders: FloatArray              # (N, L, 2) world frame
    followers: FloatArray            # (N, F, 2) tags, world frame, file order
    targets: FloatArray              # (N, F, 2) the followers' targets on the path
    velocity: FloatArray             # (N, F, 2) commands, each follower's frame
    range_error: FloatArray          # (N, F) truth-based norms
    ranges_true: list[FloatArray]    # per follower (N, n_f)
    neighbors: list[FloatArray]      # per follower (N, n_f, 2)
    status: list[list[str]]          # per follower
    switch_times: list[list[float]]  # per follower
    g_hat: list[FloatArray]          # per follower (N, n_e * 2)
    monitor_signal: FloatArray       # (N, F): the last row only (as simulate)
    yaw: FloatArray | None = None    # (N, F) base headings (NaN for a point follower)
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def formation_error(self) -> FloatArray:
        """The worst follower's range-error norm at each tick ((N,))."""
        result: FloatArray = np.max(self.range_error, axis=1)
        return result

    def follower(self, name: str) -> SimResult:
        """Follower ``name``'s run as a single-agent :class:`SimResult`."""
        k = self.formation.index(name)
        has_yaw = self.yaw is not None and not np.all(np.isnan(self.yaw[:, k]))
        return SimResult(self.t, self.followers[:, k], self.neighbors[k], self.ranges_true[k],
                         self.range_error[:, k], self.velocity[:, k], self.status[k],
                         self.switch_times[k], self.g_hat[k], self.monitor_signal[:, k],
                         dict(self.metrics['followers'][name]),
                         yaw=self.yaw[:, k] if has_yaw and self.yaw is not None else None)

    def columns(self) -> dict[str, FloatArray]:
        """Flat named columns for CSV/NPZ output (see the README's formation section)."""
        out: dict[str, FloatArray] = {'t': self.t}
        for i, name in enumerate(self.formation.leader_names):
            out[f'x_{name}'] = self.leaders[:, i, 0]
            out[f'y_{name}'] = self.leaders[:, i, 1]
        for k, f in enumerate(self.formation.followers):
            name = f.name
            out[f'x_{name}'] = self.followers[:, k, 0]
            out[f'y_{name}'] = self.followers[:, k, 1]
            if self.yaw is not None and not np.all(np.isnan(self.yaw[:, k])):
                out[f'yaw_{name}'] = self.yaw[:, k]
            out[f'target_x_{name}'] = self.targets[:, k, 0]
            out[f'target_y_{name}'] = self.targets[:, k, 1]
            for i, other in enumerate(f.supervisor.neighbor_names):
                out[f'range_true_{name}_{other}'] = self.ranges_true[k][:, i]
            out[f'range_error_{name}'] = self.range_error[:, k]
            out[f'ux_{name}'] = self.velocity[:, k, 0]
            out[f'uy_{name}'] = self.velocity[:, k, 1]
            out[f'switched_{name}'] = np.isin(self.t, np.array(self.switch_times[k])
                                              ).astype(float)
        out['formation_error'] = self.formation_error
        return out


def simulate_formation(formation: Formation, duration: float, seed: int | None = None,
                       threshold: float = DEFAULT_THRESHOLD) -> FormationResult:
    """
    Run every follower's closed loop for ``duration`` s (module docstring); ``seed`` overrides
    the file's.
    """
    base_seed = formation.leaders.seed if seed is None else seed
    leaders = Truth(formation.leaders)
    followers = formation.followers
    count = len(followers)
    sups = [Supervisor(f.supervisor) for f in followers]
    dt = 1.0 / followers[0].supervisor.control_rate
    ticks = int(np.floor(duration / dt + 1e-9)) + 1

    # Every sample of every follower: time, follower, link, noise offset, and the neighbour:
    # a leader's position at the sample time (closed form), or the follower it ranges to.
    times_all, owner_all, link_all, off_all, nb_all, xy_all = [], [], [], [], [], []
    bodies: list[Body | None] = []
    odom_rngs = []
    for k, f in enumerate(followers):
        rng = np.random.default_rng(base_seed if k == 0 else [base_seed, 1, k])
        odom_rngs.append(np.random.default_rng([base_seed, 105] if k == 0
                                               else [base_seed, 105, k]))
        links = formation.links(k)
        times, link = sample_schedule(len(links), f.truth.range_rate, duration, rng)
        offsets = noise_model(f.truth).corrupt(np.zeros(times.shape[0]), link, rng)
        is_leader = np.array([lead for lead, _ in links])[link]
        index = np.array([i for _, i in links])[link]
        xy = np.full((times.shape[0], 2), np.nan)
        if np.any(is_leader):
            xy[is_leader] = leaders.sample_positions(times[is_leader], index[is_leader])
        times_all.append(times)
        owner_all.append(np.full(times.shape[0], k))
        link_all.append(link)
        off_all.append(offsets)
        nb_all.append(np.where(is_leader, -1, index))
        xy_all.append(xy)
        ideal = Body.is_ideal(f.truth) and Drive(f.supervisor).ideal
        bodies.append(None if ideal else Body(f.truth))
    order_s = np.argsort(np.concatenate(times_all), kind='stable')
    times_l = np.concatenate(times_all)[order_s].tolist()
    owner_l = np.concatenate(owner_all)[order_s].tolist()
    link_l = np.concatenate(link_all)[order_s].tolist()
    off_l = np.concatenate(off_all)[order_s].tolist()
    nb_l = np.concatenate(nb_all)[order_s].tolist()
    xy_l = np.concatenate(xy_all)[order_s].tolist()
    n_samples = len(times_l)

    # Followers' states: position (the tag), the world velocity of the command held (points),
    # the base twist (bodies), the command frame's rotation.
    rots = [rotation(f.truth.agent0_heading).ravel().tolist() for f in followers]
    px = [float(f.truth.agent0_position[0]) for f in followers]
    py = [float(f.truth.agent0_position[1]) for f in followers]
    for k, body in enumerate(bodies):
        if body is not None:
            px[k], py[k] = body.tag_position()
    vx = [0.0] * count
    vy = [0.0] * count
    twists = [(0.0, 0.0, 0.0)] * count
    adds = [s.add_range for s in sups]
    updates = [s.update for s in sups]
    odometry = [getattr(s, 'add_odometry', None) for s in sups]
    xs: list[list[float]] = [[] for _ in followers]
    ys: list[list[float]] = [[] for _ in followers]
    yaws: list[list[float]] = [[] for _ in followers]
    cmds: list[list[list[float]]] = [[] for _ in followers]
    status: list[list[str]] = [[] for _ in followers]
    switches: list[list[float]] = [[] for _ in followers]
    g_hats: list[list[FloatArray]] = [[] for _ in followers]
    hypot = math.hypot
    order = formation.order
    j = 0
    t_hold = 0.0
    for tick in range(ticks):
        t = tick * dt
        # Offer every sample up to t, each measured where the agents were at its time.
        while j < n_samples and times_l[j] <= t:
            ts = times_l[j]
            k = owner_l[j]
            off = off_l[j]
            body = bodies[k]
            if body is not None:
                body.advance(ts, twists[k])
            if off == off:  # not a dropout (NaN)
                m = nb_l[j]
                if m < 0 and body is None:   # the single-agent expression, to the bit
                    xi, yi = xy_l[j]
                    y = hypot(xi - px[k] - vx[k] * (ts - t_hold),
                              yi - py[k] - vy[k] * (ts - t_hold)) + off
                else:
                    if body is None:
                        ox, oy = px[k] + vx[k] * (ts - t_hold), py[k] + vy[k] * (ts - t_hold)
                    else:
                        ox, oy = body.tag_position()
                    if m < 0:
                        xi, yi = xy_l[j]
                    elif bodies[m] is None:
                        xi, yi = px[m] + vx[m] * (ts - t_hold), py[m] + vy[m] * (ts - t_hold)
                    else:
                        other = bodies[m]
                        assert other is not None
                        other.advance(ts, twists[m])
                        xi, yi = other.tag_position()
                    y = hypot(xi - ox, yi - oy) + off
                adds[k](link_l[j], ts, y)
            j += 1
        for k in range(count):
            body = bodies[k]
            if body is None:
                px[k] += vx[k] * (t - t_hold)
                py[k] += vy[k] * (t - t_hold)
                yaws[k].append(math.nan)
            else:
                body.advance(t, twists[k])
                px[k], py[k] = body.tag_position()
                yaws[k].append(body.psi)
                add_odometry = odometry[k]
                if add_odometry is not None:
                    add_odometry(t, *body.odometry(odom_rngs[k]))
        t_hold = t
        for k in order:
            cmd = updates[k](t)
            velocity_now = cmd.velocity.tolist()
            c0, c1 = velocity_now
            r00, r01, r10, r11 = rots[k]
            vx[k] = r00 * c0 + r01 * c1
            vy[k] = r10 * c0 + r11 * c1
            if bodies[k] is not None:
                twists[k] = cmd.base_twist()
            xs[k].append(px[k])
            ys[k].append(py[k])
            cmds[k].append(velocity_now)
            status[k].append(cmd.status)
            if cmd.switched:
                switches[k].append(t)
            g_hats[k].append(sups[k].g_hat)   # replaced, never mutated, on a switch
    return _result(formation, sups, ticks, dt, leaders, xs, ys, yaws, cmds, status, switches,
                   g_hats, bodies, threshold)


def _result(formation: Formation, sups: list[Supervisor], ticks: int, dt: float,
            leaders: Truth, xs: list[list[float]], ys: list[list[float]],
            yaws: list[list[float]], cmds: list[list[list[float]]], status: list[list[str]],
            switches: list[list[float]], g_hats: list[list[FloatArray]],
            bodies: list[Body | None], threshold: float) -> FormationResult:
    """The time series and metrics of a finished run (the arithmetic of simulate's end)."""
    count = len(sups)
    tgrid: FloatArray = np.arange(ticks, dtype=float) * dt
    lead = leaders.neighbors_at(tgrid)
    agents = np.stack([np.column_stack([xs[k], ys[k]]) for k in range(count)], axis=1)
    targets = leaders.carry(np.array([formation.shape[f.name] for f in formation.followers]),
                            tgrid)
    errors = np.empty((ticks, count))
    ranges: list[FloatArray] = []
    neighbors: list[FloatArray] = []
    g_hat: list[FloatArray] = []
    monitor = np.full((ticks, count), np.nan)
    per_follower: dict[str, dict[str, Any]] = {}
    for k, f in enumerate(formation.followers):
        sup = sups[k]
        nbrs = np.stack([lead[:, i] if is_leader else agents[:, i]
                         for is_leader, i in formation.links(k)], axis=1)
        agent0 = agents[:, k]
        rel = nbrs - agent0[:, None, :]
        ranges_true = np.linalg.norm(rel, axis=2)
        desired = np.array(f.supervisor.desired_distances)
        err: FloatArray = np.sqrt(np.sum((ranges_true - desired[None, :])**2, axis=1))
        errors[:, k] = err
        ranges.append(ranges_true)
        neighbors.append(nbrs)
        gh = np.array([g.ravel() for g in g_hats[k]])
        g_hat.append(gh)
        gated = sum(s.gated for s in sup.links)
        in_set = all(sup.pset.in_cover(g.reshape(sup.n_e, 2)) for g in np.unique(gh, axis=0))
        monitor[-1, k] = sup.snapshot().monitor_signal
        metrics = run_metrics(tgrid, err, len(switches[k]), gated, in_set, threshold)
        metrics['final_target_distance_m'] = float(np.linalg.norm(agent0[-1] - targets[-1, k]))
        metrics['neighbor_names'] = list(f.supervisor.neighbor_names)
        per_follower[f.name] = metrics
    total = formation_metrics(tgrid, errors, per_follower, threshold)
    total['placement_order'] = [formation.followers[k].name for k in formation.order]
    yaw = np.array(yaws, dtype=float).T if any(b is not None for b in bodies) else None
    velocity = np.stack([np.array(c, dtype=float).reshape(ticks, 2) for c in cmds], axis=1)
    return FormationResult(formation, tgrid, lead, agents, targets, velocity, errors, ranges,
                           neighbors, status, switches, g_hat, monitor, yaw,
                           {'formation': total, 'followers': per_follower})


def formation_metrics(t: FloatArray, errors: FloatArray, per_follower: dict[str, dict[str, Any]],
                      threshold: float = DEFAULT_THRESHOLD) -> dict[str, Any]:
    """
    The formation's metrics: :func:`run_metrics` on the worst follower's norm at each time
    (``errors`` (N, F), columns in ``per_follower``'s order), the switches and gated samples
    summed, and the slowest follower: the last to converge, or of those that never did, the
    one furthest off (steady RMS).
    """
    worst: FloatArray = np.max(errors, axis=1)
    total = run_metrics(t, worst, sum(m['switches'] for m in per_follower.values()),
                        sum(m['gated_samples'] for m in per_follower.values()),
                        all(m['ghat_stayed_in_parameter_set'] for m in per_follower.values()),
                        threshold)
    times = {n: m['convergence_time_s'] for n, m in per_follower.items()}
    never = [n for n, c in times.items() if c is None]
    total['slowest_follower'] = (
        max(never, key=lambda n: per_follower[n]['steady_rms_range_error_m'] or 0.0) if never
        else max(times, key=lambda n: times[n]))
    total['followers_converged'] = sum(c is not None for c in times.values())
    total['followers'] = len(per_follower)
    total['max_steady_rms_range_error_m'] = max(m['steady_rms_range_error_m'] or 0.0
                                                for m in per_follower.values())
    return total
