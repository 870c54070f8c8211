"""
Tests of the ``supervisor`` node: its parameters in-process, and a real process fed by the test.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of
these tests' own (``FK_TEST_DOMAIN_ID_SUPERVISOR``, else the first unused of 31, 34, 37, 40);
the in-process node lives on a private ``Context``.
"""

from __future__ import annotations

from collections.abc import Iterator
import math
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
import numpy as np  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from ros_util import (  # noqa: E402
    node_environment,
    pick_test_domain,
    private_context,
    SimClockFeeder,
    Spinner,
)
from sensor_msgs.msg import Range  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from formation_keeper.core.config import load_params_file  # noqa: E402
from formation_keeper.core.types import Status  # noqa: E402
from formation_keeper.nodes import conversions as conv  # noqa: E402
from formation_keeper.nodes.supervisor import (  # noqa: E402
    ALL_PARAMETERS,
    DIAGNOSTIC_NAME,
    SupervisorNode,
)

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
# The module's own domain: $DOMAIN_ENV, else the first of these that no participant on this
# machine uses (another run of the suite may be going on).
DOMAIN_ENV = 'FK_TEST_DOMAIN_ID_SUPERVISOR'
DOMAIN_ID = pick_test_domain(DOMAIN_ENV)
NAMES = ('n1', 'n2', 'n3')
# Geometry of the default scenario at t = 0 (config/default.yaml, neighbor_sim section).
NEIGHBORS = np.array([[10.0, 5.0], [13.5103, 6.9177], [10.0944, 8.9989]])
AGENT0 = np.array([5.0713, 1.8395])
TRUE_RANGES = np.linalg.norm(NEIGHBORS - AGENT0[None, :], axis=1)
RANGE_RATE = 50.0
STALE_TIMEOUT = 0.5       # default.yaml keeps the default
CONTROL_PERIOD = 1.0 / 50.0
# Scheduling slack of this test's own executor and of DDS on a loaded machine (s).
SLACK = 0.15
DISCOVERY_TIMEOUT = 15.0


def _environment() -> dict[str, str]:
    return node_environment(DOMAIN_ID)


def _supervisor_argv(*parameters: str) -> list[str]:
    argv = [sys.executable, '-m', 'formation_keeper.nodes.supervisor', '--ros-args',
            '--params-file', str(CONFIG)]
    for p in parameters:
        argv += ['-p', p]
    return argv


@pytest.fixture(scope='module')
def context() -> Iterator[Context]:
    """A private rclpy context on this module's domain, localhost only."""
    yield from private_context(DOMAIN_ID)


def _overrides(**extra: Any) -> list[Parameter]:
    values = dict(load_params_file(CONFIG)['supervisor'])
    values['dwell_time_check'] = False
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


# ------------------------------------------------------------------------------ parameters
def test_parameters_declared_with_descriptors(context: Context) -> None:
    """Every parameter has its spec's description and unit, type, range and read-only flag."""
    node = SupervisorNode(context=context, parameter_overrides=_overrides())
    try:
        names = [s.name for s in ALL_PARAMETERS]
        descriptors = node.describe_parameters(names)
        types = {'double': ParameterType.PARAMETER_DOUBLE,
                 'integer': ParameterType.PARAMETER_INTEGER,
                 'bool': ParameterType.PARAMETER_BOOL,
                 'string': ParameterType.PARAMETER_STRING,
                 'double[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
                 'string[]': ParameterType.PARAMETER_STRING_ARRAY}
        for spec, d in zip(ALL_PARAMETERS, descriptors):
            assert d.name == spec.name
            assert d.type == types[spec.type], spec.name
            assert d.description.startswith(spec.description[:20]), spec.name
            if spec.unit:
                assert f'Unit: {spec.unit}.' in d.description, spec.name
            assert d.read_only == spec.read_only, spec.name
            assert not d.dynamic_typing
            if spec.type == 'double' and spec.minimum is not None:
                (r,) = d.floating_point_range
                assert (r.from_value, r.to_value) == (spec.minimum, spec.maximum), spec.name
            if spec.type == 'integer' and spec.minimum is not None:
                (r,) = d.integer_range
                assert (r.from_value, r.to_value) == (spec.minimum, spec.maximum), spec.name
        assert list(node.get_parameter('desired_distances').value) == [2.8284, 2.8284, 5.4641]
        # Read-only parameters refuse changes, with a reason.
        (result,) = node.set_parameters([Parameter('max_speed', value=1.0)])
        assert not result.successful and 'read-only' in result.reason
        # The core got what the parameters say.
        assert node.config.max_speed == 2.0
        assert len(node.supervisor.pset.balls) > 0
    finally:
        node.destroy_node()


@pytest.mark.parametrize('parameter,value', [
    ('nominal_neighbor_positions', '[0.0, 0.0, 2.0, 0.0, 4.0, 0.0]'),   # co-linear
    ('desired_distances', '[2.8284, -1.0, 5.4641]'),                     # negative
    ('desired_distances', '[2.8284, 2.8284]'),                           # wrong length
    ('max_speed', '1000.0'),                                             # out of range
    ('control_rate', '50'),                                              # integer for double
    ('executor', 'multi_threaded'),                                      # no such executor
])
def test_bad_parameter_exits_non_zero_naming_it(parameter: str, value: str) -> None:
    """One error line naming the parameter, exit code 2, no traceback."""
    proc = subprocess.run(_supervisor_argv(f'{parameter}:={value}', 'dwell_time_check:=false'),
                          env=_environment(), capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"parameter '{parameter}'" in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if '[ERROR]' in line]
    assert len(errors) == 1, proc.stderr


# ------------------------------------------------------------------------- live process
class Harness(Spinner):
    """This test's node: feeds ranges at RANGE_RATE, records cmd_vel and /diagnostics."""

    def __init__(self, context: Context) -> None:
        self.node = Node('supervisor_test_harness', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.pubs = [self.node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data)
                     for n in NAMES]
        self.enabled = [True] * len(NAMES)
        self.last_sent = [math.nan] * len(NAMES)
        self.bad_values: list[float] = []     # sent on n1 instead of a good sample
        self.commands: list[tuple[float, np.ndarray]] = []
        self.diagnostics: list[tuple[float, DiagnosticStatus]] = []
        self.node.create_subscription(Twist, 'cmd_vel', self._on_cmd, 10)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.node.create_timer(1.0 / RANGE_RATE, self._send)
        self.process: subprocess.Popen[bytes] | None = None

    def _on_cmd(self, msg: Twist) -> None:
        self.commands.append((time.monotonic(), conv.twist_to_velocity(msg)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DIAGNOSTIC_NAME:
                self.diagnostics.append((time.monotonic(), status))

    def _send(self) -> None:
        now = self.node.get_clock().now()
        for i, pub in enumerate(self.pubs):
            if not self.enabled[i]:
                continue
            value = float(TRUE_RANGES[i])
            if i == 0 and self.bad_values:
                value = self.bad_values.pop(0)
            msg = conv.range_message(value, 0.0, 'base_link', 0.05, 200.0, 0.0025)
            msg.range = value    # send exactly this (no REP 117 re-encoding)
            msg.header.stamp = now.to_msg()
            pub.publish(msg)
            self.last_sent[i] = time.monotonic()


    def latest_status(self, since: float) -> DiagnosticStatus | None:
        """The last supervisor status received after ``since`` (monotonic s)."""
        found = [s for t, s in self.diagnostics if t >= since]
        return found[-1] if found else None

    def close(self) -> None:
        """Destroy the harness node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def live(context: Context, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    """A real supervisor process beside this test's harness node."""
    log = tmp_path_factory.mktemp('supervisor') / 'supervisor.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen(_supervisor_argv('dwell_time_check:=false'), env=_environment(),
                                stdout=out, stderr=subprocess.STDOUT)
        harness = Harness(context)
        harness.process = proc
        try:
            assert harness.spin_until(lambda: len(harness.commands) > 10, DISCOVERY_TIMEOUT), (
                log.read_text())
            yield harness
        finally:
            harness.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=10)
    assert code == 0, log.read_text()


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_live_supervisor_commands_are_finite(live: Harness) -> None:
    """Fed consistent ranges, the process commands finite, non-zero velocities."""
    start = time.monotonic()
    assert live.spin_until(lambda: sum(t > start for t, _ in live.commands) > 40, 5.0)
    recent = [v for t, v in live.commands if t > start]
    assert all(np.all(np.isfinite(v)) for v in recent)
    assert any(np.linalg.norm(v) > 0.0 for v in recent)
    assert all(np.linalg.norm(v) <= 2.0 + 1e-9 for v in recent)   # max_speed


def test_invalid_ranges_never_give_non_finite_commands(live: Harness) -> None:
    """NaN, +-Inf, negative and out-of-range samples are counted in /diagnostics, not used."""
    bad = [math.nan, math.inf, -math.inf, -1.0, 500.0, 0.01] * 3
    before = len(live.commands)
    live.bad_values.extend(bad)
    assert live.spin_until(lambda: not live.bad_values, 3.0)
    mark = time.monotonic()
    live.spin_for(0.2)
    assert all(np.all(np.isfinite(v)) for _, v in live.commands[before:])
    assert live.spin_until(lambda: live.latest_status(mark) is not None, 3.0)
    values = _values(live.latest_status(mark))
    assert int(values['n1 invalid']) >= len(bad)
    kinds = values['n1 invalid kinds']
    for kind in (conv.NOT_A_NUMBER, conv.NO_RETURN, conv.TOO_CLOSE, conv.BELOW_MIN,
                 conv.ABOVE_MAX):
        assert kind in kinds, kinds


def test_stale_link_gives_zero_command_then_resumes(live: Harness) -> None:
    """A silent link: zero within stale_timeout + one period, STALE diagnostic; then resume."""
    assert live.spin_until(lambda: np.linalg.norm(live.commands[-1][1]) > 0.0, 3.0)
    live.enabled[1] = False
    live.spin_for(0.05)
    stopped = live.last_sent[1]
    assert live.spin_until(
        lambda: any(t > stopped and not np.any(v) for t, v in live.commands), 2.0)
    first_zero = min(t for t, v in live.commands if t > stopped and not np.any(v))
    assert first_zero - stopped <= STALE_TIMEOUT + CONTROL_PERIOD + SLACK
    # Not before the timeout: commands stay non-zero until then.
    early = [v for t, v in live.commands if stopped < t < stopped + STALE_TIMEOUT - SLACK]
    assert early and all(np.any(v) for v in early)
    # Zero from then on, and a STALE diagnostic naming the link.
    mark = time.monotonic()
    live.spin_until(lambda: (s := live.latest_status(mark)) is not None
                    and s.level == DiagnosticStatus.STALE, 3.0)
    status = live.latest_status(mark)
    assert status is not None and status.level == DiagnosticStatus.STALE, status
    assert 'n2' in status.message
    assert all(not np.any(v) for t, v in live.commands if t > first_zero + 0.05)

    # Resume: non-zero commands again and the diagnostic leaves STALE.
    live.enabled[1] = True
    resumed = time.monotonic()
    assert live.spin_until(
        lambda: any(t > resumed and np.any(v) for t, v in live.commands), 2.0)
    mark = time.monotonic()
    live.spin_until(lambda: live.latest_status(mark) is not None, 3.0)
    status = live.latest_status(mark)
    assert status is not None and status.level != DiagnosticStatus.STALE, status


def test_final_zero_command_on_sigint(live: Harness) -> None:
    """SIGINT: the supervisor publishes a last zero command before it exits with code 0."""
    assert live.process is not None
    assert live.spin_until(lambda: np.any(live.commands[-1][1]), 3.0)
    live.process.send_signal(signal.SIGINT)
    assert live.spin_until(lambda: live.process.poll() is not None, 5.0)
    live.spin_for(0.2)
    assert live.process.returncode == 0
    assert not np.any(live.commands[-1][1]), live.commands[-3:]


@pytest.mark.parametrize('executor', ['single_threaded', 'events'])
def test_sigterm_gives_a_final_zero_command_in_either_executor(
        context: Context, executor: str, tmp_path: Path) -> None:
    """SIGTERM: in either executor the process sends a last zero command and exits with 0."""
    harness = Harness(context)
    with open(tmp_path / 'supervisor.log', 'w') as out:
        proc = subprocess.Popen(_supervisor_argv('dwell_time_check:=false',
                                                 f'executor:={executor}'),
                                env=_environment(), stdout=out, stderr=subprocess.STDOUT)
    try:
        assert harness.spin_until(lambda: any(np.any(v) for _, v in harness.commands),
                                  DISCOVERY_TIMEOUT), (tmp_path / 'supervisor.log').read_text()
        proc.send_signal(signal.SIGTERM)
        assert harness.spin_until(lambda: proc.poll() is not None, 10.0)
        harness.spin_for(0.2)
        assert proc.returncode == 0, (tmp_path / 'supervisor.log').read_text()
        assert not np.any(harness.commands[-1][1]), harness.commands[-3:]
    finally:
        harness.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_time_going_backwards_resets(context: Context) -> None:
    """In-process on sim time: /clock jumps back, the state resets and /diagnostics warns."""
    node = SupervisorNode(context=context, parameter_overrides=_overrides(use_sim_time=True))
    rig = SimClockFeeder(context, node, 'supervisor_test_clock', NAMES, TRUE_RANGES)
    feeder, run = rig.node, rig.run
    statuses: list[DiagnosticStatus] = []
    states: list[dict[str, float]] = []
    feeder.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda m: statuses.extend(m.status), 10)
    feeder.create_subscription(Float64MultiArray, '/supervisor/state',
                               lambda m: states.append(conv.multiarray_to_dict(m)), 10)

    try:
        run(100.0, 3.0)
        assert states and states[-1]['status'] == Status.OK.code
        assert node.supervisor.time_resets == 0
        run(10.0, 2.5)
        assert node.supervisor.time_resets == 1
        assert Status.TIME_RESET.code in [s['status'] for s in states]
        assert states[-1]['status'] == Status.OK.code      # running again
        warned = [s for s in statuses if s.level == DiagnosticStatus.WARN
                  and 'time went backwards' in s.message]
        assert warned, [(s.level, s.message) for s in statuses]
    finally:
        rig.close()


# ------------------------------------------------------------------- ticks on arrival
def test_a_range_ticks_at_once_and_its_command_depends_on_it(context: Context) -> None:
    """
    tick_on_range with error_hold latest: each range is taken in by a tick at its arrival,
    whose cmd_vel depends on it (replaying the input log with that one sample changed changes
    that command and none before); the replay reproduces every command to the bit.
    """
    from rclpy.serialization import deserialize_message, serialize_message

    from formation_keeper.core.inputbatch import message_records
    from formation_keeper.core.inputlog import decode_inputs
    from formation_keeper.core.supervisor import Supervisor

    node = SupervisorNode(context=context, parameter_overrides=_overrides(
        error_hold='latest', tick_on_range=True, range_tick_delay=0.0, min_tick_interval=0.0,
        inputs_period=0.05))
    records: list[Any] = []
    commands: list[Any] = []

    def capture(sink: list[Any], msg_type: Any) -> Any:
        def publish(msg: Any) -> None:
            sink.append(deserialize_message(msg, msg_type) if isinstance(msg, bytes) else msg)
        return publish

    node._inputs_pub.publish = capture(records, Float64MultiArray)
    node._cmd_pub.publish = capture(commands, Twist)
    try:
        for k in range(30):
            for i, y in enumerate(TRUE_RANGES):
                msg = conv.range_message(float(y) + 0.01 * math.sin(k + i), 0.0, 'base_link',
                                         0.05, 200.0, 0.0025)
                msg.header.stamp = conv.seconds_to_time(1.0 + 0.02 * k)
                node._on_range(i, serialize_message(msg))    # as the raw subscription gives it
                time.sleep(0.002)      # ticks some ms apart, as ranges arrive
        node.stop()                    # sends the last batch of the input log
    finally:
        node.destroy_node()
    ticks = [decode_inputs(list(record)) for r in records for record in message_records(r)]
    assert len(records) < 90 and len(ticks) == len(commands) - 1 == 90   # and the final zero
    assert [len(tk.samples) for tk in ticks] == [1] * 90
    assert all(tk.samples[0][1] == tk.t for tk in ticks)        # ticked on arrival
    assert ticks[-1].status == Status.OK

    def replay(nudge: float) -> np.ndarray:
        sup = Supervisor(node.config)
        out = []
        for j, tk in enumerate(ticks):
            for link, ts, y, stamp in tk.samples:
                sup.add_range(link, ts, y + (nudge if j == len(ticks) - 1 else 0.0), stamp)
            out.append(sup.update(tk.t).velocity)
        return np.array(out)

    same = replay(0.0)
    assert np.array_equal(same, np.array([tk.velocity for tk in ticks]))
    assert np.array_equal(same, np.array([[c.linear.x, c.linear.y] for c in commands[:-1]]))
    nudged = replay(0.01)
    assert np.array_equal(nudged[:-1], same[:-1])
    assert np.any(nudged[-1] != same[-1])


def test_range_ticks_merge_a_burst_and_the_state_decimates() -> None:
    """RangeTicks: a range within min_tick_interval waits for one tick; RateDecimator's grid."""
    from formation_keeper.nodes.ticks import RangeTicks, RateDecimator
    ticks = RangeTicks(0.002)
    assert ticks.on_range(10.0) == 0.0
    ticks.ticked(10.0)
    wait = ticks.on_range(10.0005)
    assert wait == pytest.approx(0.0015)
    assert ticks.on_range(10.0007) is None          # the same deferred tick takes it in
    ticks.ticked(10.002)
    assert ticks.on_range(10.0041) == 0.0
    assert RangeTicks(0.0).on_range(1.0) == 0.0
    burst = RangeTicks(0.002, 0.0005)          # a burst's first range waits for the rest
    assert burst.on_range(5.0) == 0.0005
    assert burst.on_range(5.0002) is None
    burst.ticked(5.0005)
    assert burst.on_range(5.001) == pytest.approx(0.0015)
    # 50 Hz of a jittery 50 Hz timer: every tick; of 140 Hz ticks: about 50 Hz.
    state = RateDecimator(50.0)
    rng = np.random.default_rng(1)
    times = 0.02 * np.arange(500) + rng.uniform(0.0, 0.004, 500)
    assert all(state.due(float(t)) for t in times)
    fast = RateDecimator(50.0)
    times = np.cumsum(rng.uniform(0.0, 1.0 / 70.0, 1400))
    published = sum(fast.due(float(t)) for t in times)
    assert abs(published / times[-1] - 50.0) < 2.0
    assert fast.due(0.0)                             # time went backwards: a new grid
    assert not RateDecimator(0.0).due(1.0)


def test_serialized_loop_messages_are_what_rclpy_decodes() -> None:
    """The wire's cmd_vel, ~/state and ~/inputs bytes decode to the messages they stand for."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import deserialize_message

    from formation_keeper.core.config import SupervisorConfig
    from formation_keeper.core.supervisor import Supervisor
    from formation_keeper.nodes.wire import Float64ArrayWire, RangeWire, TwistWire
    sup = Supervisor(SupervisorConfig.from_params(load_params_file(CONFIG)['supervisor']))
    layout = conv.state_layout(NAMES, sup.n_e)
    state = conv.state_vector(sup.snapshot(0.0))
    wire = Float64ArrayWire(layout)
    assert wire.verified()
    msg = deserialize_message(wire.encode(state), Float64MultiArray)
    expected = conv.state_to_multiarray(sup.snapshot(0.0), NAMES)
    assert msg.layout == expected.layout
    assert np.array_equal(msg.data, expected.data, equal_nan=True)
    assert Float64ArrayWire().verified()
    for frame in ('', 'base_link', 'abc'):
        stamped = TwistWire(True, frame)
        assert stamped.verified()
        got = deserialize_message(stamped.encode((0.1, -0.2, 0.3), 5.25), TwistStamped)
        assert got == conv.base_twist_to_twist_stamped((0.1, -0.2, 0.3), 5.25, frame)
    assert RangeWire().verified()
    plain = TwistWire(False)
    assert plain.verified()
    assert deserialize_message(plain.encode((0.1, -0.2, 0.3)), Twist) == \
        conv.base_twist_to_twist((0.1, -0.2, 0.3))


def test_callbacks_after_a_teardown_do_nothing(context: Context) -> None:
    """
    The events executor may deliver what a subscription, timer or service had queued after a
    lifecycle clean-up destroyed it: each such call returns without touching the (gone) core
    (a fresh-suite run saw the lifecycle node die of one, 'NoneType' has no 'add_range').
    """
    from rclpy.serialization import serialize_message
    from std_srvs.srv import Trigger

    node = SupervisorNode(context=context, parameter_overrides=_overrides())
    try:
        node._teardown()
        assert node.supervisor is None
        data = serialize_message(conv.range_message(5.0, 0.0, 'base_link', 0.05, 200.0, 0.0))
        node._on_range(0, data)
        node._on_odom(conv.odometry_message((0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0))
        node._on_tick()
        node._on_deferred_tick()
        node._on_watchdog()
        node._on_diagnostics()
        response = node._on_reset(Trigger.Request(), Trigger.Response())
        assert not response.success and 'not configured' in response.message
    finally:
        node.destroy_node()
