"""
The input log carries the run-time events and the variances, and ``replay`` reproduces a run
that had them (docs/algorithm.md Sec. 9.10): the codec, and a headless run written to a bag as
the node writes its log, replayed to the bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile, SupervisorConfig
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.geometry import least_squares_target
from formation_keeper.core.inputlog import (
    decode_inputs,
    ENABLE,
    encode_inputs,
    Event,
    RESET,
    RESHAPE,
)
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Command, Status, Verdict

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'default.yaml'


def test_variances_and_events_round_trip_and_old_records_read_the_same() -> None:
    """Each optional block decodes as written; a record without them is as before."""
    samples = [(0, 0.01, 5.0, 0.0), (2, 0.015, 4.0, 0.0)]
    odom = [(0.012, 0.1, 0.2, 0.0, -0.3)]
    events = [Event(ENABLE, 1, 0, (0.0,)), Event(RESET, 2, 0),
              Event(RESHAPE, 2, 0, (1.0, 2.0, 3.0, 0.0, 0.0, 4.0, 0.0, 2.0, 3.0))]
    plain = encode_inputs(0.02, 1, (0.1, 0.2), Status.OK, samples)
    assert len(plain) == 6 + 4 * 2       # no block written: the layout of old logs
    assert encode_inputs(0.02, 1, (0.1, 0.2), Status.OK, samples, (), [0.0, 0.0]) == plain
    for odometry in ([], odom):
        for variances in ([], [0.0025, -1.0]):
            for evs in ([], events, [Event(RESET, 2, len(odometry))]):
                data = encode_inputs(0.02, 1, (0.1, 0.2), Status.DISABLED, samples, odometry,
                                     variances, evs)
                tick = decode_inputs(data)
                assert tick.samples == tuple(samples) and tick.odometry == tuple(odometry)
                assert tick.variances == tuple(variances) and tick.events == tuple(evs)
                assert tick.status == Status.DISABLED
    with pytest.raises(ValueError):
        encode_inputs(0.0, 0, (0, 0), Status.OK, samples, (), [0.1])
    full = encode_inputs(0.02, 1, (0.1, 0.2), Status.OK, samples, odom, [0.1, 0.2], events)
    for bad, words in ((full[:-1], 'cut short'), (full + [0.0], 'left over')):
        with pytest.raises(FormationKeeperError, match=words):
            decode_inputs(bad)
    broken = list(full)
    broken[6 + 8 + 1 + 5 + 1 + 2 + 1] = 9.0     # the first event's kind
    with pytest.raises(FormationKeeperError, match='malformed event'):
        decode_inputs(broken)


class Logged(Supervisor):
    """
    A supervisor that writes the input log as the node does, with scripted run-time events.

    ``script`` maps a tick index to a list of (samples before, what) pairs: the event is
    applied once that many samples of the tick were offered. Every sample gets a variance
    (every 50th a negative one, which the core counts as bad).
    """

    def __init__(self, config: SupervisorConfig, params: dict[str, Any],
                 script: dict[int, list[tuple[int, str, tuple[float, ...]]]]) -> None:
        super().__init__(config)
        self.params = params
        self.script = script
        self.records: list[list[float]] = []
        self._tick = 0
        self._samples: list[tuple[int, float, float, float]] = []
        self._variances: list[float] = []
        self._events: list[Event] = []
        self._offered = 0

    def _due(self, count: int) -> None:
        for before, kind, args in list(self.script.get(self._tick, [])):
            if before == count:
                self.script[self._tick].remove((before, kind, args))
                if kind == ENABLE:
                    self.set_enabled(bool(args[0]))
                elif kind == RESET:
                    self.restart()
                else:
                    n = self.n
                    self.reshape(SupervisorConfig.from_params(
                        {**self.params, 'desired_distances': list(args[:n]),
                         'nominal_neighbor_positions': list(args[n:])}))
                self._events.append(Event(kind, count, 0, args))

    def add_range(self, link: int, t: float, value: float, stamp: float = 0.0,
                  variance: float = 0.0) -> Verdict:
        """Offer the sample with a variance, log it, then apply what is due after it."""
        self._due(len(self._samples))
        self._offered += 1
        variance = -1.0 if self._offered % 50 == 7 else 0.0025
        verdict = super().add_range(link, t, value, stamp, variance)
        self._samples.append((link, t, value, stamp))
        self._variances.append(variance)
        return verdict

    def update(self, t: float, ranges: Any = None) -> Command:
        """Apply what is due after this tick's samples, tick, and write the record."""
        self._due(len(self._samples))
        cmd = super().update(t, ranges)
        self.records.append(encode_inputs(t, self._tick, cmd.velocity, cmd.status,
                                          self._samples, (), self._variances, self._events))
        self._samples, self._variances, self._events = [], [], []
        self._tick += 1
        return cmd


def _bag(path: Path, params: dict[str, Any], records: list[list[float]]) -> Path:
    """A bag holding ``~/config`` and ``~/inputs`` as the recorder writes them."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, String
    import yaml

    from formation_keeper.bag.writer import BagWriter
    writer = BagWriter(path)
    writer.add_topic('/supervisor/config', 'std_msgs/msg/String')
    writer.add_topic('/supervisor/inputs', 'std_msgs/msg/Float64MultiArray')
    writer.write('/supervisor/config', serialize_message(String(data=yaml.safe_dump(params))), 1)
    for k, record in enumerate(records):
        writer.write('/supervisor/inputs', serialize_message(Float64MultiArray(data=record)),
                     2 + k)
    writer.close()
    return path


def test_a_log_with_every_kind_of_event_replays_to_the_bit(tmp_path: Path) -> None:
    """
    Disable and enable, a reset, a new place and a new nominal shape, some between samples of
    a tick, over a closed loop with variances: the replay commands exactly what was commanded.
    """
    pytest.importorskip('rclpy')
    from formation_keeper.analysis.replay import replay
    f = ScenarioFile.load(CONFIG)
    params = {k: list(v) if isinstance(v, tuple) else v for k, v in f.raw['supervisor'].items()}
    cfg = f.supervisor
    x = np.array(f.scenario.neighbor_positions)
    place = least_squares_target(x, np.array(cfg.desired_distances))
    d_new = np.linalg.norm(x - (place + [1.0, -0.5]), axis=1).tolist()
    flat = [v for xy in cfg.nominal_neighbor_positions for v in xy]
    moved = [v + 0.01 * k for k, v in enumerate(flat)]       # a slightly different shape
    script: dict[int, list[tuple[int, str, tuple[float, ...]]]] = {
        900: [(2, ENABLE, (0.0,))], 1100: [(0, ENABLE, (1.0,))],
        1300: [(1, RESET, ())], 1800: [(3, RESHAPE, (*d_new, *flat))],
        2300: [(0, RESHAPE, (*d_new, *moved))]}
    sup = Logged(cfg, params, script)
    run = simulate(f.scenario, cfg, 55.0, controller=sup)
    assert not any(script.values())                          # every event happened
    statuses = set(run.status)
    assert {Status.DISABLED, Status.WAITING, Status.OK} <= statuses
    assert sup.reshapes == 2 and sup.restarts == 1
    assert sum(s.bad_variance for s in sup.links) > 0
    result = replay(_bag(tmp_path / 'bag', params, sup.records))
    summary = result.summary
    assert summary['source'] == 'input_log' and summary['reproducible'], summary
    assert summary['max_command_difference_mps'] == 0.0, summary
    assert summary['reproduced'] and summary['events'] == {ENABLE: 2, RESET: 1, RESHAPE: 2}
    assert np.array_equal(result.velocity, run.velocity)
    # The events matter: without them the same samples command something else.
    plain = [encode_inputs(*_without_events(r)) for r in sup.records]
    other = replay(_bag(tmp_path / 'plain', params, plain)).summary
    assert other['max_command_difference_mps'] > 0.1


def _without_events(record: list[float]) -> tuple[Any, ...]:
    tick = decode_inputs(record)
    return (tick.t, tick.tick, tick.velocity, tick.status, tick.samples, tick.odometry,
            tick.variances)
