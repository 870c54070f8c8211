"""
``formation-keeper analyze``: metrics and plots of a recorded run.

Metrics have the keys of ``metrics.json`` from ``simulate``; a formation's bag (one supervisor
per namespace, as ``formation-keeper launch`` of a formation file records it) gets those of a
formation's ``simulate``: ``followers`` and ``formation`` (:func:`analyze_formation`).
They come from the truth poses (``truth/agent0`` and ``truth/<name>``, as ``neighbor_sim``
publishes them) when the bag has them, otherwise from the measured ranges; ``metrics_source``
says which. With an input log, only the time the supervisor was running counts. When the bag
holds the supervisor's input log, the run is also replayed to recover the switching instants,
the estimate and the gate's verdict on every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_keeper.analysis.replay import _topic, replay, ReplayResult, supervisor_params
from formation_keeper.core.config import SUPERVISOR_PARAMETERS, SupervisorConfig
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.formation_sim import formation_metrics
from formation_keeper.core.geometry import desired_place
from formation_keeper.core.metrics import DEFAULT_THRESHOLD, run_metrics
from formation_keeper.core.types import Verdict

FloatArray = NDArray[np.float64]
_KEYS = {spec.name for spec in SUPERVISOR_PARAMETERS}
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _poses(reader: Any, topic: str) -> tuple[FloatArray, FloatArray]:
    from formation_keeper.ros_messages import deserialize
    t, xy = [], []
    for m in reader.messages([topic]):
        msg = deserialize(m.data, m.type)
        t.append(_stamp(msg))
        xy.append((msg.pose.position.x, msg.pose.position.y))
    return np.array(t), np.array(xy).reshape(-1, 2)


def _ranges(reader: Any, topic: str) -> tuple[FloatArray, FloatArray]:
    from formation_keeper.ros_messages import deserialize
    t, y = [], []
    for m in reader.messages([topic]):
        t.append(m.log_time_ns * 1e-9)
        y.append(float(deserialize(m.data, m.type).range))
    return np.array(t), np.array(y)


def _interp(t: FloatArray, ts: FloatArray, xy: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t, ts, xy[:, 0]), np.interp(t, ts, xy[:, 1])])


def analyze(bag: str | Path, out: str | Path, params_file: str | Path | None = None,
            threshold: float = DEFAULT_THRESHOLD) -> dict[str, Any]:
    """Write ``metrics.json`` and ``analysis.png`` for ``bag`` into ``out``; return metrics."""
    from formation_keeper.analysis.plots import plot_analysis
    from formation_keeper.bag.reader import BagReader
    reader = BagReader(bag)
    namespaces = formation_namespaces(reader.topics)
    if namespaces:
        return analyze_formation(reader, bag, out, namespaces, params_file, threshold)
    params, _ = supervisor_params(reader, params_file)
    cfg = SupervisorConfig.from_params({k: v for k, v in params.items() if k in _KEYS})
    desired = np.array(cfg.desired_distances)
    names = cfg.neighbor_names
    range_topics = {n: _topic(reader.topics, f'range/{n}') for n in names}
    truth_topics = {n: _topic(reader.topics, f'truth/{n}') for n in ('agent0',) + names}
    replayed: ReplayResult | None = None
    replay_error: str | None = None
    try:
        replayed = replay(bag, params_file)
    except FormationKeeperError as exc:
        replay_error = str(exc)
        if not any(range_topics.values()) and not all(truth_topics.values()):
            raise FormationKeeperError(
                f'bag {bag} has neither range topics (range/<name> for {", ".join(names)}) '
                'nor truth poses: nothing to analyse') from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    agent0 = neighbors = None
    if all(truth_topics.values()):
        t, agent0 = _poses(reader, str(truth_topics['agent0']))
        if t.size < 2:
            raise FormationKeeperError(f'bag {bag}: too few truth poses to analyse')
        neighbors = np.stack([_interp(t, *_poses(reader, str(truth_topics[n])))
                              for n in names], axis=1)
        if replayed is not None and len(replayed.t):
            # Only while the supervisor ran: the launcher stops it first, and the truth after
            # that (agent 0 halted, the formation moving on) is not the controller's doing.
            keep = (t >= replayed.t[0]) & (t <= replayed.t[-1])
            if np.count_nonzero(keep) >= 2:
                t, agent0, neighbors = t[keep], agent0[keep], neighbors[keep]
        err = np.sqrt(np.sum((np.linalg.norm(neighbors - agent0[:, None, :], axis=2)
                              - desired[None, :])**2, axis=1))
        source = 'truth'
    else:
        series = {n: _ranges(reader, str(tp)) for n, tp in range_topics.items() if tp}
        if len(series) < len(names):
            missing = [n for n in names if n not in series]
            raise FormationKeeperError(f'bag {bag} lacks range topics for {", ".join(missing)} '
                                       'and has no truth poses')
        t = series[names[0]][0]
        ys = np.column_stack([np.interp(t, *series[n]) for n in names])
        err = np.sqrt(np.sum((ys - desired[None, :])**2, axis=1))
        source = 'ranges'
    switches = len(replayed.switch_times) if replayed else 0
    gated = replayed.summary['gated'] if replayed else 0
    in_set = True
    if replayed is not None and replayed.pset is not None:
        pset = replayed.pset
        uniq = np.unique(replayed.g_hat, axis=0)
        in_set = all(pset.in_cover(g.reshape(-1, 2)) for g in uniq)
    # Times in metrics.json count from the start of the run, as in simulate.
    metrics = run_metrics(t - t[0], err, switches, gated, in_set, threshold)
    metrics['metrics_source'] = source
    metrics['bag'] = str(bag)
    if replayed is not None:
        metrics['replay'] = replayed.summary
    else:
        # Said, not swallowed: without the replay there are no switches or gate verdicts.
        metrics['replay'] = {'error': replay_error}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    residuals = None
    if replayed is not None and agent0 is not None and neighbors is not None:
        residuals = []
        for link, ts, y, verdict in replayed.verdicts:
            if verdict == Verdict.INVALID or not t[0] <= ts <= t[-1]:
                continue
            p0 = _interp(np.array([ts]), t, agent0)[0]
            pi = _interp(np.array([ts]), t, neighbors[:, link, :])[0]
            residuals.append((link, ts, y - float(np.hypot(*(pi - p0))),
                              verdict == Verdict.GATED))
    plot_analysis(out / 'analysis.png', t, err, agent0, neighbors, replayed, residuals,
                  threshold, names, source)
    return metrics


# ------------------------------------------------------------------------------ formations
def formation_namespaces(topics: Any) -> list[str]:
    """
    The followers of a formation's bag: each namespace ``f`` with a supervisor's parameters
    (``/f/supervisor/config``) and a truth pose (``/truth/f``); empty for a single agent.
    """
    names = set(topics)
    out = []
    for topic in sorted(names):
        parts = topic.strip('/').split('/')
        if len(parts) == 3 and parts[1:] == ['supervisor', 'config'] \
                and f'/truth/{parts[0]}' in names:
            out.append(parts[0])
    return out


@dataclass
class BagFormation:
    """A formation's run read from a bag, in the fields :func:`plot_formation` draws."""

    formation: Any
    t: FloatArray
    leaders: FloatArray              # (N, L, 2)
    followers: FloatArray            # (N, F, 2)
    targets: FloatArray              # (N, F, 2): NaN but the last row
    velocity: FloatArray             # (N, F, 2)
    range_error: FloatArray          # (N, F)
    neighbors: list[FloatArray]      # per follower (N, n_f, 2)

    @property
    def formation_error(self) -> FloatArray:
        """The worst follower's norm at each time."""
        result: FloatArray = np.max(self.range_error, axis=1)
        return result


@dataclass
class _Names:
    """The agents' names, as plot_formation reads them from a Formation."""

    leader_names: tuple[str, ...]
    followers: tuple[Any, ...]


@dataclass
class _Named:
    name: str


def analyze_formation(reader: Any, bag: str | Path, out: str | Path, namespaces: list[str],
                      params_file: str | Path | None = None,
                      threshold: float = DEFAULT_THRESHOLD) -> dict[str, Any]:
    """
    ``analyze`` of a formation's bag: metrics per follower and for the formation, one plot.

    Each follower (namespace) is replayed from its own input log (``/<f>/supervisor/inputs``)
    with its recorded parameters (or ``params_file``'s ``/<f>/supervisor`` section). Its error
    is the truth range-error norm over its own neighbours (``/truth/<agent>`` poses, leaders
    and followers), on the times of the followers' poses while every supervisor ran; the
    formation's is the worst follower's. ``final_target_distance_m`` is the distance from the
    point at the desired distances from the neighbours' final positions.
    """
    from formation_keeper.analysis.plots import plot_formation
    configs: dict[str, SupervisorConfig] = {}
    for ns in namespaces:
        params, _ = supervisor_params(reader, params_file, ns)
        configs[ns] = SupervisorConfig.from_params({k: v for k, v in params.items()
                                                    if k in _KEYS})
    poses = {topic.rsplit('/', 1)[1]: _poses(reader, topic)
             for topic, info in reader.topics.items()
             if topic.startswith('/truth/') and topic.count('/') == 2 and info.type == POSE_TYPE}
    for ns, cfg in configs.items():
        missing = [n for n in cfg.neighbor_names if n not in poses or poses[n][0].size < 2]
        if missing or poses[ns][0].size < 2:
            raise FormationKeeperError(f'bag {bag}: follower {ns} lacks truth poses of '
                                       f'{", ".join(missing or [ns])} (/truth/<agent>)')
    replays: dict[str, ReplayResult | None] = {}
    errors: dict[str, str] = {}
    for ns in namespaces:
        try:
            replays[ns] = replay(bag, params_file, ns)
        except FormationKeeperError as exc:
            replays[ns] = None
            errors[ns] = str(exc)
    t = poses[namespaces[0]][0]
    ran = [r for r in replays.values() if r is not None and len(r.t)]
    if ran:   # while every supervisor ran (the launcher stops them first)
        keep = (t >= max(float(r.t[0]) for r in ran)) & (t <= min(float(r.t[-1]) for r in ran))
        if np.count_nonzero(keep) >= 2:
            t = t[keep]
    where = {name: _interp(t, *xy) for name, xy in poses.items()}
    leaders = sorted(n for n in poses if n not in configs)
    per: dict[str, dict[str, Any]] = {}
    err = np.empty((t.size, len(namespaces)))
    velocity = np.zeros((t.size, len(namespaces), 2))
    targets = np.full((t.size, len(namespaces), 2), np.nan)
    neighbors = []
    for k, ns in enumerate(namespaces):
        cfg = configs[ns]
        nbrs = np.stack([where[n] for n in cfg.neighbor_names], axis=1)
        neighbors.append(nbrs)
        err[:, k] = np.sqrt(np.sum((np.linalg.norm(nbrs - where[ns][:, None, :], axis=2)
                                    - np.array(cfg.desired_distances)[None, :])**2, axis=1))
        rep = replays[ns]
        in_set = True
        if rep is not None and rep.pset is not None:
            in_set = all(rep.pset.in_cover(g.reshape(-1, 2)) for g in np.unique(rep.g_hat, axis=0))
        if rep is not None and len(rep.t):
            velocity[:, k] = _interp(t, rep.t, rep.velocity)
        metrics = run_metrics(t - t[0], err[:, k], len(rep.switch_times) if rep else 0,
                              rep.summary['gated'] if rep else 0, in_set, threshold)
        try:
            targets[-1, k] = desired_place(nbrs[-1], np.array(cfg.desired_distances),
                                           cfg.target_side)
            metrics['final_target_distance_m'] = float(np.linalg.norm(where[ns][-1]
                                                                      - targets[-1, k]))
        except FormationKeeperError:
            metrics['final_target_distance_m'] = None   # the circles do not meet there
        metrics['neighbor_names'] = list(cfg.neighbor_names)
        metrics['replay'] = rep.summary if rep is not None else {'error': errors[ns]}
        per[ns] = metrics
    total = formation_metrics(t - t[0], err, per, threshold)
    metrics_all = {'formation': total, 'followers': per, 'metrics_source': 'truth',
                   'bag': str(bag)}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'metrics.json').write_text(json.dumps(metrics_all, indent=2) + '\n')
    view = BagFormation(_Names(tuple(leaders), tuple(_Named(ns) for ns in namespaces)),
                        t - t[0], np.stack([where[n] for n in leaders], axis=1) if leaders
                        else np.zeros((t.size, 0, 2)),
                        np.stack([where[ns] for ns in namespaces], axis=1), targets, velocity,
                        err, neighbors)
    plot_formation(out / 'analysis.png', view, threshold,
                   f'{bag}: {total["followers_converged"]} of {total["followers"]} followers '
                   f'converged; the formation '
                   + (f'from t = {total["convergence_time_s"]:.1f} s'
                      if total['converged'] else 'did not converge'))
    return metrics_all
