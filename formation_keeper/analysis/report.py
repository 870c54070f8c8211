"""
``formation-keeper analyze``: metrics and plots of a recorded run.

Metrics have the keys of ``metrics.json`` from ``simulate``. They come from the truth poses
(``truth/agent0`` and ``truth/<name>``, as ``neighbor_sim`` publishes them) when the bag has
them, otherwise from the measured ranges; ``metrics_source`` says which. With an input log,
only the time the supervisor was running counts. When the bag holds the
supervisor's input log, the run is also replayed to recover the switching instants, the estimate
and the gate's verdict on every sample.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_keeper.analysis.replay import _topic, replay, ReplayResult, supervisor_params
from formation_keeper.core.config import SUPERVISOR_PARAMETERS, SupervisorConfig
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.metrics import DEFAULT_THRESHOLD, run_metrics
from formation_keeper.core.types import Verdict

FloatArray = NDArray[np.float64]
_KEYS = {spec.name for spec in SUPERVISOR_PARAMETERS}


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
