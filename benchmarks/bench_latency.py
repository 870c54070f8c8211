"""
Range-to-command latency of a real supervisor process over DDS, beside a bare rclpy echo.

Usage::

    python benchmarks/bench_latency.py [--duration 10] [--domain-id 44] [--json out.json]

The benchmark process publishes ``range/n1..n3`` at 47 Hz like a UWB driver (every ``n1`` value
unique, so each sample can be traced), and measures on this machine, in the same run:

* **echo**: a tiny rclpy process that republishes each ``range/n1`` as a ``Twist`` at once —
  the floor that DDS and rclpy set (publish -> echo's Twist received here);
* **supervisor, first tick**: publish -> the ``cmd_vel`` of the tick that took the sample in
  (its record in the input log ``~/inputs`` lists the samples each tick took in; with
  ``tick_on_range`` that is the tick the sample's arrival triggered, else the next timer tick);
* **supervisor, first reflecting command**: publish -> the first ``cmd_vel`` that depends on
  the sample. With ``error_hold: latest`` the tick that takes a sample in integrates with it,
  so that is the same command; with ``previous`` the step of a tick uses the error of the
  previous tick (zero-order hold), so it is the command of the tick after
  (docs/algorithm.md Sec. 9.1). The supervisor's ``~/config`` says which;
* **tick -> received**: a command's stamp (its tick's clock time) -> its receipt here
  (computation plus transport);

and the supervisor's CPU share at the 50 Hz control rate with three links at 47 Hz
(``utime + stime`` from ``/proc/<pid>/stat`` over the measurement window, in % of one core),
and the echo's. ``ratio_to_echo`` divides the supervisor's figures by the echo's of the same
run: on a shared machine only such ratios compare between runs. This process subscribes to
``~/state`` and ``~/inputs`` as a recorder would, so the supervisor pays for sending them.
Commands are matched to ticks by ``use_stamped_cmd_vel:=true`` (stamp = the tick's time ``t``
in its input-log record). ``--param NAME:=VALUE`` passes a parameter to the supervisor (to
measure ``executor:=single_threaded``, ``tick_on_range:=false``, ...).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import platform
import signal
import subprocess
import sys
import time
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from formation_keeper.core.types import Status  # noqa: E402
from formation_keeper.launcher import (  # noqa: E402
    child_environment,
    node_command,
    pick_domain_from,
    proc_cpu_seconds,
)

CONFIG = ROOT / 'config' / 'default.yaml'
NAMES = ('n1', 'n2', 'n3')
DESIRED = (2.8284, 2.8284, 5.4641)
# Not a divisor of the 50 Hz control rate: the phase between a sample and the next tick sweeps
# uniformly, as with a real sensor whose clock is not the controller's.
RANGE_RATE = 47.0
# n1's values cycle through base + STEP * k, k < CYCLE: unique within a cycle in float32.
STEP = 1e-5
CYCLE = 5000
WARM_UP = 2.0
STARTUP_TIMEOUT = 30.0


def run_echo() -> int:
    """The echo process: every ``range/n1`` straight back as a ``Twist`` on ``echo/cmd_vel``."""
    from geometry_msgs.msg import Twist
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Range

    rclpy.init()
    node = rclpy.create_node('latency_echo')
    pub = node.create_publisher(Twist, 'echo/cmd_vel', 10)

    def on_range(msg: Range) -> None:
        out = Twist()
        out.linear.x = float(msg.range)
        pub.publish(out)

    node.create_subscription(Range, 'range/n1', on_range, qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _percentiles(values_s: list[float]) -> dict[str, Any]:
    if not values_s:
        return {'count': 0}
    ms = np.array(values_s) * 1e3
    return {'count': int(ms.size), 'p50_ms': float(np.percentile(ms, 50)),
            'p90_ms': float(np.percentile(ms, 90)), 'p99_ms': float(np.percentile(ms, 99)),
            'max_ms': float(ms.max()), 'mean_ms': float(ms.mean())}


def measure(duration: float, domain: int, params: list[str] | None = None) -> dict[str, Any]:
    """Start supervisor and echo, feed ranges, return the figures."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    from geometry_msgs.msg import Twist, TwistStamped
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import (
        DurabilityPolicy,
        qos_profile_sensor_data,
        QoSProfile,
        ReliabilityPolicy,
    )
    from sensor_msgs.msg import Range
    from std_msgs.msg import Float64MultiArray, String
    import yaml

    from formation_keeper.core.inputbatch import message_records
    from formation_keeper.core.inputlog import decode_inputs
    from formation_keeper.nodes import conversions as conv

    load_before = list(os.getloadavg())
    env = child_environment(domain)
    sup_argv = node_command('supervisor') + [
        '--ros-args', '--params-file', str(CONFIG), '-p', 'use_stamped_cmd_vel:=true',
        '-p', 'dwell_time_check:=false']
    for p in params or ():
        sup_argv += ['-p', p]
    supervisor = subprocess.Popen(sup_argv, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
    echo = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), '--echo'], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(args=[], context=context, domain_id=domain)
    node = rclpy.create_node('latency_bench', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pubs = [node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data) for n in NAMES]
    sent: dict[float, float] = {}          # n1 value (as float32) -> send time
    seq = [0]
    measuring = [False]
    records: list[tuple[int, int, list[float]]] = []  # (tick, t in ns, n1 values taken in)
    commands: dict[int, tuple[float, float]] = {}  # tick t in ns -> (received monotonic, wall)
    echoes: list[tuple[float, float]] = []   # (received, value)
    status = ['']
    config: dict[str, Any] = {}

    def send() -> None:
        k = seq[0] % CYCLE
        seq[0] += 1
        now = node.get_clock().now()
        for i, pub in enumerate(pubs):
            value = DESIRED[i] + (STEP * k if i == 0 else 0.0)
            msg = Range(radiation_type=conv.UWB_RADIATION_TYPE, min_range=0.05,
                        max_range=200.0, range=value, variance=0.0025)
            msg.header.stamp = now.to_msg()
            if i == 0:
                key = float(np.float32(value))
                if measuring[0]:
                    sent[key] = time.monotonic()
                else:
                    sent.pop(key, None)
            pub.publish(msg)

    def on_inputs(msg: Float64MultiArray) -> None:
        for record in message_records(msg):
            tick = decode_inputs(list(record))
            status[0] = tick.status
            if measuring[0]:
                records.append((tick.tick, int(round(tick.t * 1e9)),
                                [y for link, _, y, _ in tick.samples if link == 0]))

    def on_config(msg: String) -> None:
        config.update(yaml.safe_load(msg.data) or {})

    def on_cmd(msg: TwistStamped) -> None:
        if measuring[0]:
            stamp = msg.header.stamp
            commands[stamp.sec * 1_000_000_000 + stamp.nanosec] = (time.monotonic(),
                                                                   time.time())

    def on_echo(msg: Twist) -> None:
        if measuring[0]:
            echoes.append((time.monotonic(), float(np.float32(msg.linear.x))))

    node.create_subscription(Float64MultiArray, '/supervisor/inputs', on_inputs, 1000)
    node.create_subscription(Float64MultiArray, '/supervisor/state', lambda msg: None, 100)
    node.create_subscription(String, '/supervisor/config', on_config, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    node.create_subscription(TwistStamped, 'cmd_vel', on_cmd, 100)
    node.create_subscription(Twist, 'echo/cmd_vel', on_echo, 100)
    node.create_timer(1.0 / RANGE_RATE, send)
    try:
        end = time.monotonic() + STARTUP_TIMEOUT
        while status[0] != Status.OK or node.count_subscribers('range/n1') < 2 or not config:
            executor.spin_once(timeout_sec=0.01)
            if time.monotonic() > end:
                raise RuntimeError('supervisor or echo did not come up')
        end = time.monotonic() + WARM_UP
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        measuring[0] = True
        cpu0 = {p.pid: proc_cpu_seconds(p.pid) for p in (supervisor, echo)}
        wall0 = time.monotonic()
        end = wall0 + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        cpu1 = {p.pid: proc_cpu_seconds(p.pid) for p in (supervisor, echo)}
        wall = time.monotonic() - wall0
        measuring[0] = False
        for _ in range(20):                        # collect what is in flight
            executor.spin_once(timeout_sec=0.01)
    finally:
        for p in (supervisor, echo):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (supervisor, echo):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    echo_lat = [t - sent[v] for t, v in echoes if v in sent]
    # The tick that took each n1 sample in, and the tick after it (records arrive in order).
    records.sort()
    hold = str(config.get('error_hold', 'previous'))
    first_tick: list[float] = []
    reflecting: list[float] = []
    for i, (_, t_ns, values) in enumerate(records):
        nxt = records[i + 1][1] if i + 1 < len(records) else None
        for value in values:
            key = float(np.float32(value))
            if key not in sent or t_ns not in commands:
                continue
            first_tick.append(commands[t_ns][0] - sent[key])
            reflect = t_ns if hold == 'latest' else nxt
            if reflect in commands:
                reflecting.append(commands[reflect][0] - sent[key])
    transport = [wall_rx - t_ns * 1e-9 for t_ns, (_, wall_rx) in commands.items()]
    period = 1.0 / 50.0
    cpu = {'supervisor': 100.0 * (cpu1[supervisor.pid] - cpu0[supervisor.pid]) / wall,
           'echo': 100.0 * (cpu1[echo.pid] - cpu0[echo.pid]) / wall}
    figures = {'echo': _percentiles(echo_lat),
               'supervisor_first_tick': _percentiles(first_tick),
               'supervisor_first_reflecting_command': _percentiles(reflecting)}
    return {
        'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                    'platform': platform.platform(), 'loadavg_1_5_15_before': load_before,
                    'loadavg_1_5_15_after': list(os.getloadavg())},
        'control_rate_hz': 50.0, 'range_rate_hz': RANGE_RATE, 'duration_s': wall,
        'samples_sent': len(sent), 'ticks': len(records),
        'tick_rate_hz': len(records) / wall,
        'supervisor_parameters': {k: config.get(k) for k in ('error_hold', 'control_rate')},
        'supervisor_node_parameters': list(params or ()),
        **figures,
        'supervisor_tick_to_received': _percentiles(transport),
        'control_period_ms': period * 1e3,
        'cpu_percent_of_one_core': cpu,
        'ratio_to_echo': _ratios(figures, cpu),
    }


def _ratios(figures: dict[str, Any], cpu: dict[str, float]) -> dict[str, float]:
    """The supervisor's latency percentiles and CPU divided by the echo's of the same run."""
    echo = figures['echo']
    out: dict[str, float] = {}
    for key in ('supervisor_first_tick', 'supervisor_first_reflecting_command'):
        for q in ('p50_ms', 'p99_ms'):
            if figures[key].get('count') and echo.get('count'):
                out[f'{key}_{q[:3]}'] = figures[key][q] / echo[q]
    if cpu['echo'] > 0.0:
        out['cpu'] = cpu['supervisor'] / cpu['echo']
    return out


def _print(result: dict[str, Any]) -> None:
    print(f'machine: {result["machine"]["cpus"]} CPUs, Python {result["machine"]["python"]}, '
          f'{result["machine"]["platform"]}')
    print(f'ranges at {result["range_rate_hz"]:g} Hz per link, control at '
          f'{result["control_rate_hz"]:g} Hz (period {result["control_period_ms"]:g} ms), '
          f'{result["duration_s"]:.1f} s measured')
    rows = [('echo (rclpy, Range -> Twist)', 'echo'),
            ('supervisor: first tick holding it', 'supervisor_first_tick'),
            ('supervisor: first reflecting cmd_vel', 'supervisor_first_reflecting_command'),
            ('supervisor: tick stamp -> received', 'supervisor_tick_to_received')]
    print(f'{"latency":40s} {"n":>6s} {"p50 ms":>8s} {"p99 ms":>8s} {"max ms":>8s}')
    for label, key in rows:
        r = result[key]
        if not r.get('count'):
            print(f'{label:40s} {0:6d}')
            continue
        print(f'{label:40s} {r["count"]:6d} {r["p50_ms"]:8.2f} {r["p99_ms"]:8.2f} '
              f'{r["max_ms"]:8.2f}')
    cpu = result['cpu_percent_of_one_core']
    print(f'CPU (% of one core): supervisor {cpu["supervisor"]:.1f}, echo {cpu["echo"]:.1f}')
    ratio = result['ratio_to_echo']
    key = 'supervisor_first_reflecting_command'
    p50, p99 = (ratio.get(f'{key}_{q}', math.nan) for q in ('p50', 'p99'))
    print(f'ratios to the echo: first reflecting cmd_vel p50 {p50:.2f}, p99 {p99:.2f}; CPU '
          f'{ratio.get("cpu", math.nan):.2f} '
          f'({result["tick_rate_hz"]:.0f} ticks/s, error_hold '
          f'{result["supervisor_parameters"]["error_hold"]}; load '
          f'{" ".join(f"{x:.1f}" for x in result["machine"]["loadavg_1_5_15_before"])} before, '
          f'{" ".join(f"{x:.1f}" for x in result["machine"]["loadavg_1_5_15_after"])} after)')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--duration', type=float, default=10.0, help='measured seconds')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: the first unused of 44, 47, 50)')
    parser.add_argument('--json', type=Path, default=None, help='write the figures here')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help="a parameter of the supervisor (repeatable), e.g. "
                        "'executor:=single_threaded'")
    parser.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        return run_echo()
    domain = args.domain_id if args.domain_id is not None else pick_domain_from((44, 47, 50))
    result = measure(args.duration, domain, args.param)
    _print(result)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + '\n')
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
