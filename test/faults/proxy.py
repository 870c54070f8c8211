"""
A fault-injection proxy for range links: ``raw/range/<name>`` in, ``range/<name>`` out.

Start the simulator with its ranges remapped (``neighbor_sim --ros-args -r
range/n1:=raw/range/n1 ...``) and this proxy between it and the supervisor. Every sample is
forwarded unchanged unless a fault of the schedule is active for its link:

=============  ===================================================================================
kind           effect while active (``rate`` = fraction of the link's samples affected)
=============  ===================================================================================
drop           nothing is forwarded (a silent link)
freeze         nothing is forwarded on any link (``links`` ignored): the whole sensor stops
rate_limit     at most ``hz`` samples per second are forwarded
garbage        ``range`` replaced by one of ``values`` (NaN, +-Inf, negative, zero, 500 m ...)
nlos           ``range`` increased by U(``min``, ``max``) m (non-line-of-sight excess path)
future_stamp   header stamp set ``offset`` s ahead of the proxy's clock
duplicate      the sample is sent twice
reorder        after the sample, the one received ``lag`` samples earlier is sent again
=============  ===================================================================================

The schedule is JSON or YAML (text or a file name): a list of faults, or a mapping with
``faults`` (and optionally ``seed``). A fault is a mapping with ``kind`` and optionally
``links`` (list of names or ``'*'``, default all), ``start``/``end`` (s of schedule time,
default 0 / forever), ``rate`` (default 1) and the kind's own keys. Schedule time counts from
the first sample the proxy receives (``clock: first_sample``, default) or from the proxy's start
(``clock: start``); :meth:`FaultProxy.elapsed` gives it, so a test hosting the proxy in-process
can add faults relative to "now" with :meth:`FaultProxy.add_fault`.

Run it as ``python test/faults/proxy.py --names n1 n2 n3 --schedule '[{"kind": "drop", "links":
["n2"], "start": 5, "end": 10}]' --ros-args -r __ns:=/a0`` (``test`` is also the name of the
standard library's test package, so ``python -m test.faults.proxy`` only works where that is
not installed; with ``PYTHONPATH=test``, ``python -m faults.proxy`` does), or import
:class:`FaultProxy` and add it to an executor. Transitions are logged; counts per fault kind and
link are in :attr:`FaultProxy.counts`, printed at exit.
"""

from __future__ import annotations

import argparse
from collections import Counter, deque
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import random
import sys
import time
from typing import Any, Iterable, Mapping, Sequence

KINDS = ('drop', 'freeze', 'rate_limit', 'garbage', 'nlos', 'future_stamp', 'duplicate',
         'reorder')
#: Garbage values by name (schedule files may use these strings or plain numbers).
NAMED_VALUES = {'nan': math.nan, 'inf': math.inf, '+inf': math.inf, '-inf': -math.inf}
#: Default garbage: every REP 117 flag plus values the supervisor's bounds must reject.
DEFAULT_GARBAGE = (math.nan, math.inf, -math.inf, -1.0, 0.0, 500.0)
#: Period of the check that logs schedule transitions (s).
TRANSITION_PERIOD = 0.05


@dataclass(frozen=True)
class Fault:
    """One entry of a fault schedule (see the module docstring)."""

    kind: str
    links: tuple[str, ...] | None = None      # None: every link
    start: float = 0.0
    end: float = math.inf
    rate: float = 1.0
    values: tuple[float, ...] = DEFAULT_GARBAGE
    min: float = 0.5
    max: float = 3.0
    offset: float = 5.0
    hz: float = 1.0
    lag: int = 3

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f'unknown fault kind {self.kind!r}; one of {", ".join(KINDS)}')
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f'{self.kind}: rate must be in [0, 1], got {self.rate}')
        if not self.end >= self.start:
            raise ValueError(f'{self.kind}: end {self.end} before start {self.start}')
        if self.kind == 'rate_limit' and not self.hz > 0.0:
            raise ValueError(f'rate_limit: hz must be positive, got {self.hz}')
        if self.kind == 'nlos' and not 0.0 <= self.min <= self.max:
            raise ValueError(f'nlos: need 0 <= min <= max, got {self.min}, {self.max}')
        if self.kind == 'reorder' and self.lag < 1:
            raise ValueError(f'reorder: lag must be >= 1, got {self.lag}')
        if self.kind == 'garbage' and not self.values:
            raise ValueError('garbage: values must not be empty')

    @classmethod
    def from_mapping(cls, item: Mapping[str, Any]) -> 'Fault':
        """A fault from one schedule entry (unknown keys are refused)."""
        data = dict(item)
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f'unknown keys {sorted(unknown)} in fault {item!r}')
        links = data.get('links')
        if links is None or links == '*' or links == ['*']:
            data['links'] = None
        elif isinstance(links, str):
            data['links'] = (links,)
        else:
            data['links'] = tuple(str(n) for n in links)
        if 'values' in data:
            data['values'] = tuple(_value(v) for v in data['values'])
        for key in ('start', 'end', 'rate', 'min', 'max', 'offset', 'hz'):
            if key in data:
                data[key] = _value(data[key])
        if 'lag' in data:
            data['lag'] = int(data['lag'])
        return cls(**data)

    def active(self, t: float) -> bool:
        """Whether the fault is on at schedule time ``t``."""
        return self.start <= t < self.end

    def applies_to(self, link: str) -> bool:
        """Whether the fault concerns ``link``."""
        return self.kind == 'freeze' or self.links is None or link in self.links

    def label(self) -> str:
        """Short description for logs."""
        who = 'all links' if self.links is None or self.kind == 'freeze' else ','.join(self.links)
        return f'{self.kind} on {who}'


def _value(v: Any) -> float:
    if isinstance(v, str):
        key = v.strip().lower()
        if key in NAMED_VALUES:
            return NAMED_VALUES[key]
        if key in ('inf', 'infinity', '.inf'):
            return math.inf
    return float(v)


@dataclass
class Schedule:
    """A list of faults, a seed for the random choices and the schedule's clock origin."""

    faults: list[Fault] = field(default_factory=list)
    seed: int = 1
    clock: str = 'first_sample'     # or 'start'


def parse_schedule(text: str | Path | Sequence[Mapping[str, Any]] | Mapping[str, Any] | None
                   ) -> Schedule:
    """A :class:`Schedule` from JSON/YAML text, a file name, or already-parsed data."""
    if text is None or text == '':
        return Schedule()
    data: Any = text
    if isinstance(text, Path) or (isinstance(text, str) and Path(text).is_file()):
        data = Path(text).read_text()
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except json.JSONDecodeError:
            import yaml
            data = yaml.safe_load(data)
    if data is None:
        return Schedule()
    if isinstance(data, Mapping):
        clock = str(data.get('clock', 'first_sample'))
        if clock not in ('first_sample', 'start'):
            raise ValueError(f"clock must be 'first_sample' or 'start', got {clock!r}")
        return Schedule([Fault.from_mapping(f) for f in data.get('faults', [])],
                        int(data.get('seed', 1)), clock)
    if isinstance(data, list):
        return Schedule([Fault.from_mapping(f) for f in data])
    raise ValueError(f'a schedule is a list of faults or a mapping, got {type(data).__name__}')


def _node_base() -> type:
    from rclpy.node import Node
    return Node


class FaultProxy(_node_base()):  # type: ignore[misc]
    """The proxy node; see the module docstring."""

    def __init__(self, names: Iterable[str], schedule: Schedule | None = None,
                 input_prefix: str = 'raw/range', output_prefix: str = 'range',
                 node_name: str = 'fault_proxy', **kwargs: Any) -> None:
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Range

        super().__init__(node_name, **kwargs)
        self.names = tuple(names)
        self.schedule = schedule or Schedule()
        self.rng = random.Random(self.schedule.seed)
        self.counts: Counter[tuple[str, str]] = Counter()   # (kind, link) -> samples affected
        self.received: Counter[str] = Counter()
        self.forwarded: Counter[str] = Counter()
        # Monotonic time (CLOCK_MONOTONIC, shared by every process of this machine) of the
        # last forwarded sample per link, and of every schedule transition.
        self.last_forward: dict[str, float] = dict.fromkeys(self.names, math.nan)
        # The same on the system clock (time.time(): the clock of ROS time stamps).
        self.last_forward_wall: dict[str, float] = dict.fromkeys(self.names, math.nan)
        # Every forward's monotonic time, per link.
        self.forward_times: dict[str, list[float]] = {n: [] for n in self.names}
        self.transitions: list[tuple[float, str, bool]] = []
        self._origin: float | None = time.monotonic() if self.schedule.clock == 'start' else None
        self._last_limited: dict[str, float] = dict.fromkeys(self.names, -math.inf)
        self._history: dict[str, deque[Any]] = {n: deque(maxlen=64) for n in self.names}
        self._was_active: dict[int, bool] = {}
        self._pubs = {n: self.create_publisher(Range, f'{output_prefix}/{n}',
                                               qos_profile_sensor_data) for n in self.names}
        for n in self.names:
            self.create_subscription(Range, f'{input_prefix}/{n}',
                                     lambda msg, link=n: self._on_range(link, msg),
                                     qos_profile_sensor_data)
        self.create_timer(TRANSITION_PERIOD, self._check_transitions)
        self.get_logger().info(
            f'proxy {input_prefix}/{{{",".join(self.names)}}} -> {output_prefix}/...: '
            f'{len(self.schedule.faults)} fault(s): '
            + '; '.join(f'{f.label()} [{f.start:g}, {f.end:g}) s'
                        for f in self.schedule.faults))

    # ---------------------------------------------------------------------------- schedule
    def elapsed(self) -> float:
        """Schedule time (s); 0 before the clock started."""
        return 0.0 if self._origin is None else time.monotonic() - self._origin

    def add_fault(self, fault: Fault) -> Fault:
        """Add a fault to the running schedule; return it."""
        self.schedule.faults.append(fault)
        return fault

    def fault_now(self, kind: str, duration: float = math.inf, **options: Any) -> Fault:
        """Start a fault of ``kind`` now for ``duration`` s (``options``: Fault fields)."""
        if self._origin is None:
            self._origin = time.monotonic()
        t = self.elapsed()
        links = options.pop('links', None)
        if isinstance(links, str):
            links = (links,)
        return self.add_fault(Fault(kind, tuple(links) if links else None, t, t + duration,
                                    **options))

    def clear(self) -> None:
        """End every fault now."""
        t = self.elapsed()
        self.schedule.faults = [f if f.end <= t else Fault(**{**vars(f), 'end': max(t, f.start)})
                                for f in self.schedule.faults]

    def _active(self, link: str, t: float) -> list[Fault]:
        return [f for f in self.schedule.faults if f.active(t) and f.applies_to(link)]

    def _check_transitions(self) -> None:
        t = self.elapsed()
        for i, f in enumerate(self.schedule.faults):
            on = self._origin is not None and f.active(t)
            if self._was_active.get(i, False) != on:
                self._was_active[i] = on
                self.transitions.append((time.monotonic(), f.label(), on))
                self.get_logger().info(f'{"start" if on else "end"} of {f.label()} at '
                                       f't = {t:.2f} s')

    # ----------------------------------------------------------------------------- samples
    def _hit(self, fault: Fault, link: str) -> bool:
        if fault.rate < 1.0 and self.rng.random() >= fault.rate:
            return False
        self.counts[(fault.kind, link)] += 1
        return True

    def _on_range(self, link: str, msg: Any) -> None:
        if self._origin is None:
            self._origin = time.monotonic()
        self.received[link] += 1
        t = self.elapsed()
        active = self._active(link, t)
        kinds = {f.kind: f for f in active}
        original = _copy_range(msg)
        for kind in ('freeze', 'drop'):
            if kind in kinds and self._hit(kinds[kind], link):
                return
        if 'rate_limit' in kinds:
            f = kinds['rate_limit']
            if t - self._last_limited[link] < 1.0 / f.hz:
                self.counts[('rate_limit', link)] += 1
                return
            self._last_limited[link] = t
        if 'nlos' in kinds and self._hit(kinds['nlos'], link):
            f = kinds['nlos']
            msg.range = float(msg.range) + self.rng.uniform(f.min, f.max)
        if 'garbage' in kinds and self._hit(kinds['garbage'], link):
            msg.range = float(self.rng.choice(kinds['garbage'].values))
        if 'future_stamp' in kinds and self._hit(kinds['future_stamp'], link):
            ns = self.get_clock().now().nanoseconds + int(kinds['future_stamp'].offset * 1e9)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(ns, 0), 1_000_000_000)
        self._send(link, msg)
        if 'duplicate' in kinds and self._hit(kinds['duplicate'], link):
            self._send(link, msg)
        history = self._history[link]
        if 'reorder' in kinds:
            f = kinds['reorder']
            if len(history) >= f.lag and self._hit(f, link):
                self._send(link, history[-f.lag])
        history.append(original)

    def _send(self, link: str, msg: Any) -> None:
        self._pubs[link].publish(msg)
        self.forwarded[link] += 1
        self.last_forward[link] = time.monotonic()
        self.last_forward_wall[link] = time.time()
        self.forward_times[link].append(self.last_forward[link])

    def summary(self) -> str:
        """Received/forwarded per link and samples affected per fault kind."""
        links = ', '.join(f'{n}: {self.received[n]} in, {self.forwarded[n]} out'
                          for n in self.names)
        faults = ', '.join(f'{k} {n}: {c}' for (k, n), c in sorted(self.counts.items()))
        return f'{links}; affected: {faults or "none"}'


def _copy_range(msg: Any) -> Any:
    from sensor_msgs.msg import Range
    out = Range(radiation_type=msg.radiation_type, field_of_view=msg.field_of_view,
                min_range=msg.min_range, max_range=msg.max_range, range=msg.range,
                variance=msg.variance)
    out.header.stamp.sec = msg.header.stamp.sec
    out.header.stamp.nanosec = msg.header.stamp.nanosec
    out.header.frame_id = msg.header.frame_id
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python test/faults/proxy.py --names n1 n2 n3 --schedule JSON [--ros-args ...]``."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(prog='fault proxy', description=__doc__.split('\n\n')[0])
    parser.add_argument('--names', nargs='+', default=['n1', 'n2', 'n3'])
    parser.add_argument('--schedule', default='', help='JSON/YAML text or file')
    parser.add_argument('--input-prefix', default='raw/range')
    parser.add_argument('--output-prefix', default='range')
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node: FaultProxy | None = None
    try:
        node = FaultProxy(args.names, parse_schedule(args.schedule), args.input_prefix,
                          args.output_prefix)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            print(f'[fault_proxy] {node.summary()}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
