#!/usr/bin/env python3
"""
Measure the recorder's throughput: the highest message rate it records with zero drops.

For each message size a publisher in this process (rclpy, private context, reliable QoS,
``std_msgs/String`` of that many bytes) publishes at a rate that grows by ``--factor`` at every
step, to a real ``recorder`` process recording that one topic; after each step the recorder is
stopped with SIGINT and its bag read back.  The ladder stops at the first step that loses
messages or that the publisher itself cannot keep up with (then the figure is a lower bound,
marked ``>=``).

Usage::

    python benchmarks/bench_recorder.py [--sizes 64 1024 16384 262144] [--seconds 2]
        [--factor 1.5] [--first-rate 500] [--json results.json]

The publisher shares the machine with the recorder, so on a small machine the figures include
its cost too.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in domain
``--domain-id`` (default 85).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field
import json
import os
from pathlib import Path
import platform
import signal
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

#: First rate of the ladder, in messages per second.
FIRST_RATE = 500
#: Default factor between the rates of successive steps.
DEFAULT_FACTOR = 1.5
#: Highest rate tried, in messages per second.
MAX_RATE = 128_000
#: Highest payload bandwidth tried, in bytes per second (keeps big messages in reach).
MAX_BANDWIDTH = 1_000_000_000
#: The publisher counts as keeping up if it reaches this fraction of the target rate.
PUBLISHER_MARGIN = 0.9
#: History depth of the benchmark publisher.
PUBLISHER_DEPTH = 1000


@dataclass
class Step:
    """One rate step of the ladder."""

    target_rate: float
    published: int
    written: int
    publish_rate: float
    bag_bytes: int
    recorder_cpu_us_per_message: float

    @property
    def dropped(self) -> int:
        """Return the messages published but not in the bag."""
        return self.published - self.written


@dataclass
class SizeResult:
    """The ladder of one message size and its outcome."""

    size_bytes: int
    steps: list[Step] = field(default_factory=list)
    max_rate: float = 0.0
    megabytes_per_second: float = 0.0
    publisher_limited: bool = False


def _environment(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    return env


def _cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time of a process (Linux ``/proc``; 0 elsewhere)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _run_step(node, size: int, rate: float, seconds: float, workdir: Path,
              domain_id: int) -> Step:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from formation_keeper.bag.reader import BagReader

    topic = f'/fk_bench_{os.getpid()}/s{size}_r{int(rate)}'
    bag = workdir / f'bag_{size}_{int(rate)}'
    log = open(workdir / f'recorder_{size}_{int(rate)}.log', 'w')  # noqa: SIM115
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'formation_keeper.nodes.recorder', '--ros-args',
         '-p', f'bag_path:={bag}', '-p', f'topics:=[{topic}]'],
        env=_environment(domain_id), stdout=log, stderr=subprocess.STDOUT)
    try:
        publisher = node.create_publisher(
            String, topic, QoSProfile(depth=PUBLISHER_DEPTH,
                                      reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 20.0
        while publisher.get_subscription_count() < 1:
            if time.monotonic() > deadline or recorder.poll() is not None:
                raise RuntimeError(f'recorder did not subscribe to {topic}; see {log.name}')
            time.sleep(0.05)
        cpu_before = _cpu_seconds(recorder.pid)
        payload = bytes(serialize_message(String(data='x' * max(size - 9, 0))))
        total = int(rate * seconds)
        sent = 0
        start = time.perf_counter()
        while sent < total:
            due = min(total, int((time.perf_counter() - start) * rate) + 1)
            while sent < due:
                publisher.publish(payload)
                sent += 1
            if sent < total:
                time.sleep(0.0005)
        elapsed = time.perf_counter() - start
        publisher.wait_for_all_acked()
        time.sleep(0.5)
        cpu = _cpu_seconds(recorder.pid) - cpu_before
        recorder.send_signal(signal.SIGINT)
        recorder.wait(30)
        node.destroy_publisher(publisher)
        reader = BagReader(bag)
        written = reader.topics[topic].message_count if topic in reader.topics else 0
        bag_bytes = sum(p.stat().st_size for p in reader.files)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        log.close()
    return Step(rate, total, written, total / elapsed, bag_bytes, cpu / max(written, 1) * 1e6)


def _measure_size(node, size: int, seconds: float, factor: float, first_rate: float,
                  workdir: Path, domain_id: int) -> SizeResult:
    result = SizeResult(size)
    rate = first_rate
    while rate <= MAX_RATE and rate * size <= MAX_BANDWIDTH:
        step = _run_step(node, size, rate, seconds, workdir, domain_id)
        result.steps.append(step)
        print(f'  {size:>8} B  target {rate:>8.0f}/s  published {step.publish_rate:>8.0f}/s  '
              f'written {step.written}/{step.published}  dropped {step.dropped}  '
              f'recorder CPU {step.recorder_cpu_us_per_message:.0f} us/message', flush=True)
        if step.dropped:
            break
        result.max_rate = step.publish_rate
        result.megabytes_per_second = step.publish_rate * size / 1e6
        if step.publish_rate < PUBLISHER_MARGIN * rate:
            result.publisher_limited = True
            break
        rate = round(rate * factor, -2)
    else:
        result.publisher_limited = True
    return result


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print (and optionally save) the results."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--sizes', type=int, nargs='+', default=[64, 1024, 16384, 262144],
                        help='message sizes in bytes')
    parser.add_argument('--seconds', type=float, default=2.0, help='duration of each step')
    parser.add_argument('--factor', type=float, default=DEFAULT_FACTOR,
                        help='ratio between the rates of successive steps (> 1)')
    parser.add_argument('--first-rate', type=float, default=FIRST_RATE,
                        help='rate of the first step, messages per second')
    parser.add_argument('--domain-id', type=int, default=85, help='ROS_DOMAIN_ID to use')
    parser.add_argument('--json', type=Path, help='write the results to this JSON file')
    args = parser.parse_args(argv)

    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    node = Node(f'fk_bench_publisher_{os.getpid()}', context=context)
    results: list[SizeResult] = []
    print(f'recorder throughput on {platform.node()} ({os.cpu_count()} CPUs, '
          f'Python {platform.python_version()}), {args.seconds:g} s per step', flush=True)
    try:
        with tempfile.TemporaryDirectory(prefix='fk_bench_') as workdir:
            for size in args.sizes:
                results.append(_measure_size(node, size, args.seconds, args.factor,
                                             args.first_rate, Path(workdir), args.domain_id))
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)

    print('\nhighest rate recorded with zero drops:')
    print(f'  {"size":>9}  {"messages/s":>12}  {"MB/s":>8}')
    for result in results:
        bound = '>=' if result.publisher_limited else '  '
        print(f'  {result.size_bytes:>7} B  {bound}{result.max_rate:>10.0f}  '
              f'{result.megabytes_per_second:>8.2f}')
    if args.json:
        document = {
            'machine': {'node': platform.node(), 'cpus': os.cpu_count(),
                        'python': platform.python_version(), 'platform': platform.platform()},
            'seconds_per_step': args.seconds,
            'results': [{**asdict(r), 'steps': [{**asdict(s), 'dropped': s.dropped}
                                                 for s in r.steps]} for r in results],
        }
        args.json.write_text(json.dumps(document, indent=2) + '\n')
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
