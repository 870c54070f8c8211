"""
Offline replay of a recorded run through the core supervisor.

The supervisor node publishes, at every control tick, what it saw and what it did on
``~/inputs`` (``std_msgs/Float64MultiArray``, layout below) and its parameters once on
``~/config`` (``std_msgs/String``, YAML, transient local). Replaying the input log with the
recorded parameters re-runs the very same arithmetic in the same order, so the replayed commands
must equal the recorded ones to the last bit: a determinism check that makes a field run
debuggable. With other parameters (``--params``) the replay shows what they would have
commanded. A bag without an input log (a field bag of range drivers only) is replayed from its
``range/<name>`` topics with receive times as sample times and ticks at ``control_rate``.

The input log's layout and codec are :mod:`formation_keeper.core.inputlog`, which the node
imports too. It carries the samples' variances and the run-time events (enable, reset,
reshape; docs/algorithm.md Sec. 9.10), which the replay applies at the same place among the
samples. A log that does not start at tick 0 (the recorder joined late) cannot reproduce the
commands: the replay says so instead of comparing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from numpy.typing import NDArray
import yaml

from formation_keeper.core.config import (
    load_params_file,
    load_params_sections,
    SUPERVISOR_PARAMETERS,
    SupervisorConfig,
)
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.inputbatch import message_records
from formation_keeper.core.inputlog import decode_inputs, ENABLE, Event, RESET, RESHAPE, Tick
from formation_keeper.core.parameter_set import ParameterSet
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Status, Verdict

FloatArray = NDArray[np.float64]

# Replayed and recorded commands agree if they differ by at most this (m/s); the same code on
# the same inputs gives identical floats, so anything above it means a real difference.
REPRODUCTION_TOLERANCE = 1e-9
_SUPERVISOR_KEYS = {spec.name for spec in SUPERVISOR_PARAMETERS}


@dataclass
class ReplayResult:
    """Replayed signals over time and the comparison with the recording."""

    t: FloatArray
    velocity: FloatArray
    recorded_velocity: FloatArray | None
    status: list[str]
    g_hat: FloatArray
    monitor_signal: FloatArray
    e: FloatArray
    e_hat: FloatArray
    switch_times: list[float]
    verdicts: list[tuple[int, float, float, str]]
    source: str
    summary: dict[str, Any] = field(default_factory=dict)
    pset: ParameterSet | None = None     # the replayed supervisor's parameter set P


def _topic(topics: Iterable[str], suffix: str, namespace: str | None = None) -> str | None:
    """
    The topic ending in ``suffix`` (the first in sorted order), or with ``namespace`` exactly
    ``/<namespace>/<suffix>``.
    """
    if namespace is not None:
        exact = f'/{namespace}/{suffix.lstrip("/")}'
        return exact if exact in set(topics) else None
    found = sorted(t for t in topics if t == suffix or t.endswith('/' + suffix.lstrip('/')))
    return found[0] if found else None


def recorded_config(reader: Any, namespace: str | None = None) -> dict[str, Any] | None:
    """The supervisor parameters recorded on ``.../supervisor/config``, if any."""
    from formation_keeper.ros_messages import deserialize
    topic = _topic(reader.topics, 'supervisor/config', namespace)
    if topic is None:
        return None
    for msg in reader.messages([topic]):
        text = deserialize(msg.data, msg.type).data
        doc = yaml.safe_load(text)
        if isinstance(doc, dict):
            return doc
    return None


def supervisor_params(reader: Any, params_file: str | Path | None,
                      namespace: str | None = None) -> tuple[dict[str, Any], str]:
    """
    Parameters for the replay: ``params_file``'s supervisor section (with ``namespace``, its
    ``/<namespace>/supervisor`` section), else the recorded ones.
    """
    if params_file is not None and namespace is not None:
        wanted = f'{namespace}/supervisor'
        for key, section in load_params_sections(params_file):
            if key.strip('/') == wanted:
                return section, str(params_file)
        raise FormationKeeperError(f'{params_file}: no "/{wanted}" section')
    if params_file is not None:
        sections = load_params_file(params_file)
        if 'supervisor' not in sections:
            raise FormationKeeperError(f'{params_file}: no "supervisor" section')
        return sections['supervisor'], str(params_file)
    params = recorded_config(reader, namespace)
    if params is None:
        raise FormationKeeperError(
            f'bag {reader.path} holds no recorded supervisor parameters (topic '
            '.../supervisor/config); pass --params FILE with a supervisor section')
    return params, 'recorded'


def _ticks_from_input_log(reader: Any, topic: str) -> list[Tick]:
    from formation_keeper.ros_messages import deserialize
    ticks = []
    for msg in reader.messages([topic]):
        # A batch of several ticks' records, or one record (logs before batching).
        for record in message_records(deserialize(msg.data, msg.type)):
            ticks.append(decode_inputs(list(record)))
    return ticks


def _ticks_from_ranges(reader: Any, cfg: SupervisorConfig,
                       namespace: str | None = None) -> list[Tick]:
    from formation_keeper.ros_messages import deserialize
    topics = {}
    for i, name in enumerate(cfg.neighbor_names):
        topic = _topic(reader.topics, f'range/{name}', namespace)
        if topic is not None:
            topics[topic] = i
    if not topics:
        raise FormationKeeperError(
            f'bag {reader.path} has no range topics (range/<name> for '
            f'{", ".join(cfg.neighbor_names)}) and no supervisor input log: nothing to replay')
    samples = []
    for msg in reader.messages(list(topics)):
        rng = deserialize(msg.data, msg.type)
        stamp = float(rng.header.stamp.sec) + 1e-9 * float(rng.header.stamp.nanosec)
        samples.append((topics[msg.topic], msg.log_time_ns * 1e-9, float(rng.range), stamp))
    if not samples:
        raise FormationKeeperError(f'bag {reader.path}: the range topics hold no messages')
    dt = 1.0 / cfg.control_rate
    t0 = samples[0][1]
    ticks: list[Tick] = []
    j = 0
    t = t0
    end = samples[-1][1]
    while t <= end + dt:
        batch = []
        while j < len(samples) and samples[j][1] <= t:
            batch.append(samples[j])
            j += 1
        ticks.append(Tick(t, len(ticks), (math.nan, math.nan), 'unknown', tuple(batch)))
        t += dt
    return ticks


def replay(bag: str | Path, params_file: str | Path | None = None,
           namespace: str | None = None) -> ReplayResult:
    """
    Re-run the core supervisor on a bag's recorded inputs (see the module docstring); with
    ``namespace``, the supervisor ``/<namespace>/supervisor`` of a formation's bag.
    """
    from formation_keeper.bag.reader import BagReader
    reader = BagReader(bag)
    params, params_source = supervisor_params(reader, params_file, namespace)
    cfg = SupervisorConfig.from_params(
        {k: v for k, v in params.items() if k in _SUPERVISOR_KEYS})
    log_topic = _topic(reader.topics, 'supervisor/inputs', namespace)
    if log_topic is not None and reader.topics[log_topic].message_count > 0:
        ticks = _ticks_from_input_log(reader, log_topic)
        source = 'input_log'
    else:
        ticks = _ticks_from_ranges(reader, cfg, namespace)
        source = 'range_topics'
    sup = Supervisor(cfg)
    events = {ENABLE: 0, RESET: 0, RESHAPE: 0}
    n_ticks = len(ticks)
    vel = np.zeros((n_ticks, 2))
    rec = np.array([tk.velocity for tk in ticks], dtype=float)
    g_hat = np.zeros((n_ticks, sup.n_e * 2))
    mon = np.zeros(n_ticks)
    e = np.zeros((n_ticks, sup.n_e))
    e_hat = np.zeros((n_ticks, sup.n_e))
    status: list[str] = []
    switches: list[float] = []
    verdicts: list[tuple[int, float, float, str]] = []
    for i, tk in enumerate(ticks):
        feed = _TickFeed(sup, tk, verdicts)
        for event in tk.events:
            feed.offer_until(event.samples_before, event.odometry_before)
            apply_event(sup, event, params)
            events[event.kind] += 1
        feed.offer_until(len(tk.samples), len(tk.odometry))
        cmd = sup.update(tk.t)
        snap = sup.snapshot()
        vel[i] = cmd.velocity
        g_hat[i] = snap.g_hat.ravel()
        mon[i] = snap.monitor_signal
        e[i] = snap.e
        e_hat[i] = snap.e_hat
        status.append(cmd.status)
        if cmd.switched:
            switches.append(tk.t)
    t = np.array([tk.t for tk in ticks])
    recorded = rec if source == 'input_log' else None
    summary: dict[str, Any] = {'bag': str(bag), 'source': source, 'parameters': params_source,
                               'ticks': n_ticks, 'switches': len(switches),
                               'samples': len(verdicts),
                               'gated': sum(1 for v in verdicts if v[3] == Verdict.GATED),
                               'invalid': sum(1 for v in verdicts if v[3] == Verdict.INVALID),
                               'events': events}
    if recorded is not None and n_ticks and ticks[0].tick != 0:
        summary['reproducible'] = False
        summary['first_tick'] = ticks[0].tick
        recorded = None
    elif recorded is not None and n_ticks:
        gaps = int(np.sum(np.diff([tk.tick for tk in ticks]) != 1))
        summary['reproducible'] = gaps == 0
        summary['missing_tick_gaps'] = gaps
        diff = float(np.max(np.abs(vel - recorded)))
        summary['max_command_difference_mps'] = diff
        summary['reproduced'] = bool(diff <= REPRODUCTION_TOLERANCE)
    return ReplayResult(t, vel, recorded, status, g_hat, mon, e, e_hat, switches, verdicts,
                        source, summary, sup.pset)


class _TickFeed:
    """Offers one record's samples and odometry to the supervisor, in order, up to a place."""

    def __init__(self, sup: Supervisor, tick: Tick,
                 verdicts: list[tuple[int, float, float, str]]) -> None:
        self.sup = sup
        self.tick = tick
        self.variances = tick.variances or (0.0,) * len(tick.samples)
        self.verdicts = verdicts
        self.samples = 0
        self.odometry = 0

    def offer_until(self, samples: int, odometry: int) -> None:
        """Offer the samples before index ``samples`` and odometry before ``odometry``."""
        sup, tk = self.sup, self.tick
        for j in range(self.samples, samples):
            link, ts, y, stamp = tk.samples[j]
            if 0 <= link < sup.n:
                self.verdicts.append((link, ts, y,
                                      sup.add_range(link, ts, y, stamp, self.variances[j])))
        for odom in tk.odometry[self.odometry:odometry]:
            sup.add_odometry(*odom)
        self.samples = max(self.samples, samples)
        self.odometry = max(self.odometry, odometry)


def apply_event(sup: Supervisor, event: Event, params: dict[str, Any]) -> None:
    """
    Apply one run-time event of the input log to ``sup`` as the node did.

    A reshape's configuration is validated from ``params`` (the replay's parameters) with the
    event's distances and positions, as the node validated its own; P is built again, which
    gives the node's P (its construction is deterministic).
    """
    if event.kind == ENABLE:
        sup.set_enabled(bool(event.args and event.args[0] != 0.0))
    elif event.kind == RESET:
        sup.restart()
    elif event.kind == RESHAPE:
        n = sup.n
        if len(event.args) != 3 * n:
            raise FormationKeeperError(f'a reshape event of the input log holds '
                                       f'{len(event.args)} values, not {3 * n}')
        shape = {'desired_distances': list(event.args[:n]),
                 'nominal_neighbor_positions': list(event.args[n:])}
        sup.reshape(SupervisorConfig.from_params(
            {**{k: v for k, v in params.items() if k in _SUPERVISOR_KEYS}, **shape}))


def write_replay(result: ReplayResult, out: str | Path) -> list[Path]:
    """Write ``replay.json``, ``replay.csv`` (internal signals) and ``replay.png``."""
    from formation_keeper.analysis.plots import plot_replay
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cols: dict[str, FloatArray] = {'t': result.t, 'vx': result.velocity[:, 0],
                                   'vy': result.velocity[:, 1]}
    if result.recorded_velocity is not None:
        cols['recorded_vx'] = result.recorded_velocity[:, 0]
        cols['recorded_vy'] = result.recorded_velocity[:, 1]
    cols['status'] = np.array([Status.code_of(s) for s in result.status], dtype=float)
    for j in range(result.g_hat.shape[1]):
        cols[f'ghat_{j}'] = result.g_hat[:, j]
    cols['monitor_signal'] = result.monitor_signal
    for j in range(result.e.shape[1]):
        cols[f'e_{j}'] = result.e[:, j]
        cols[f'e_hat_{j}'] = result.e_hat[:, j]
    names = list(cols)
    data = np.column_stack([cols[k] for k in names]) if len(result.t) else np.zeros((0, 1))
    csv = out / 'replay.csv'
    np.savetxt(csv, data, delimiter=',', header=','.join(names), comments='', fmt='%.12g')
    js = out / 'replay.json'
    js.write_text(json.dumps(result.summary, indent=2) + '\n')
    png = plot_replay(out / 'replay.png', result)
    return [js, csv, png]
