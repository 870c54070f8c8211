"""
The supervisor's run-time control over DDS (docs/algorithm.md Sec. 9.10): ``~/enable``,
``~/reset`` and a new shape set as parameters, on real node processes.

The supervisor (and, for the closed loop, ``neighbor_sim``) run as child processes in a
namespace of this process's own; the test's node publishes the ranges of a fixed geometry (the
open loop) or watches the simulated truth (the closed loop), calls the services as an operator
would, and keeps the input log to replay it. Discovery stays on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of these tests' own
(``FK_TEST_DOMAIN_ID_CONTROL``, else the first free of 52, 55, 58). Conditions are waited for
with generous timeouts, never fixed windows.
"""

from __future__ import annotations

from collections.abc import Iterator
import math
import os
from pathlib import Path
import sys
import time
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    qos_profile_sensor_data,
    QoSProfile,
    ReliabilityPolicy,
)
from ros_util import (  # noqa: E402
    node_environment,
    NodeProcess,
    pick_test_domain,
    private_context,
    Spinner,
)
from sensor_msgs.msg import Range  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from formation_keeper.core.config import load_params_file  # noqa: E402
from formation_keeper.core.geometry import least_squares_target  # noqa: E402
from formation_keeper.core.types import Status  # noqa: E402
from formation_keeper.nodes import conversions as conv  # noqa: E402
from formation_keeper.nodes.supervisor import DIAGNOSTIC_NAME  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_CONTROL')
NAMESPACE = f'/fk_ctl_{os.getpid()}'
NAMES = ('n1', 'n2', 'n3')
# The default scenario's geometry at t = 0 (config/default.yaml, neighbor_sim section).
NEIGHBORS = np.array([[10.0, 5.0], [13.5103, 6.9177], [10.0944, 8.9989]])
AGENT0 = np.array([5.0713, 1.8395])
TRUE_RANGES = np.linalg.norm(NEIGHBORS - AGENT0[None, :], axis=1)
TIMEOUT = 45.0
CONTROL_PERIOD = 1.0 / 50.0
SLACK = 0.15          # scheduling slack of this test's executor and of DDS (s)
LOG_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _argv(module: str, *parameters: str) -> list[str]:
    argv = [sys.executable, '-m', f'formation_keeper.nodes.{module}', '--ros-args',
            '-r', f'__ns:={NAMESPACE}', '--params-file', str(CONFIG)]
    for p in parameters:
        argv += ['-p', p]
    return argv


@pytest.fixture(scope='module')
def context() -> Iterator[Context]:
    """A private rclpy context on this module's domain, localhost only."""
    yield from private_context(DOMAIN_ID)


class Operator(Spinner):
    """This test's node: records commands, state, diagnostics, the input log; calls services."""

    def __init__(self, context: Context, name: str, feed_ranges: bool) -> None:
        self.node = Node(name, namespace=NAMESPACE, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.states: list[tuple[float, dict[str, float]]] = []
        self.diagnostics: list[tuple[float, DiagnosticStatus]] = []
        self.inputs: list[Float64MultiArray] = []     # the input log's messages (batches)
        self.config: str | None = None
        self.poses: dict[str, np.ndarray] = {}
        self.track: list[tuple[float, np.ndarray, np.ndarray]] = []   # (t, agent 0, nbrs)
        self.sent = 0
        n = self.node
        n.create_subscription(Twist, 'cmd_vel', self._on_cmd, 10)
        n.create_subscription(Float64MultiArray, 'supervisor/state', self._on_state, 10)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        n.create_subscription(Float64MultiArray, 'supervisor/inputs',
                              self.inputs.append, LOG_QOS)
        n.create_subscription(String, 'supervisor/config', self._on_config, LOG_QOS)
        if feed_ranges:
            self.pubs = [n.create_publisher(Range, f'range/{name}', qos_profile_sensor_data)
                         for name in NAMES]
            n.create_timer(0.02, self._send)
        else:
            for name in ('agent0',) + NAMES:
                n.create_subscription(PoseStamped, f'truth/{name}',
                                      lambda m, name=name: self._on_pose(name, m), 10)

    def _on_cmd(self, msg: Twist) -> None:
        self.commands.append((time.monotonic(), conv.twist_to_velocity(msg)))

    def _on_state(self, msg: Float64MultiArray) -> None:
        self.states.append((time.monotonic(), conv.multiarray_to_dict(msg)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DIAGNOSTIC_NAME and status.hardware_id.startswith(NAMESPACE):
                self.diagnostics.append((time.monotonic(), status))

    def _on_config(self, msg: String) -> None:
        self.config = msg.data

    def _on_pose(self, name: str, msg: PoseStamped) -> None:
        self.poses[name] = np.array([msg.pose.position.x, msg.pose.position.y])
        if name == 'agent0' and all(n in self.poses for n in NAMES):
            self.track.append((time.monotonic(), self.poses['agent0'],
                               np.array([self.poses[n] for n in NAMES])))

    def _send(self) -> None:
        stamp = self.node.get_clock().now().to_msg()
        for pub, y in zip(self.pubs, TRUE_RANGES):
            self.sent += 1
            # Every 25th sample reports a negative variance: bad data, counted, not used.
            variance = -1.0 if self.sent % 25 == 0 else 0.0025
            msg = conv.range_message(float(y), 0.0, 'base_link', 0.05, 200.0, variance)
            msg.header.stamp = stamp
            pub.publish(msg)

    def call(self, srv_type: Any, name: str, request: Any) -> Any:
        """Call ``name`` once it is there; return the response (fails after TIMEOUT)."""
        return self.call_service(self.node, srv_type, name, request, TIMEOUT)

    def set_parameters(self, *params: Parameter) -> list[Any]:
        """Set parameters of the supervisor through its service, as ``ros2 param set`` does."""
        request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in params])
        return list(self.call(SetParameters, 'supervisor/set_parameters', request).results)

    def states_since(self, since: float) -> list[dict[str, float]]:
        """The states received after ``since`` (monotonic s)."""
        return [s for t, s in self.states if t > since]

    def status_since(self, since: float) -> DiagnosticStatus | None:
        """The last supervisor diagnostic received after ``since``."""
        found = [s for t, s in self.diagnostics if t > since]
        return found[-1] if found else None

    def close(self) -> None:
        """Destroy the node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


# ------------------------------------------------------------------------------ open loop
@pytest.fixture(scope='module')
def open_loop(context: Context, tmp_path_factory: pytest.TempPathFactory
              ) -> Iterator[tuple[Operator, NodeProcess]]:
    """A supervisor process fed constant ranges (it keeps commanding: agent 0 never moves)."""
    log = tmp_path_factory.mktemp('control') / 'supervisor.log'
    operator = Operator(context, 'control_test_operator', feed_ranges=True)
    # The operator subscribes before the supervisor starts: its log is kept from tick 0.
    proc = NodeProcess(_argv('supervisor', 'dwell_time_check:=false'), log,
                       node_environment(DOMAIN_ID))
    try:
        assert operator.spin_until(
            lambda: any(s['status'] == Status.OK.code for _, s in operator.states), TIMEOUT), \
            proc.output()
        yield operator, proc
    finally:
        operator.close()
        code = proc.stop()
    assert code == 0, proc.output()


def test_enable_false_commands_zero_at_once_and_freezes_the_integrators(
        open_loop: tuple[Operator, NodeProcess]) -> None:
    """~/enable false: a zero command at once, status disabled in ~/state and /diagnostics."""
    op, _ = open_loop
    assert op.spin_until(lambda: sum(s['status'] == Status.OK.code for _, s in op.states) > 50
                         and np.any(op.commands[-1][1]), TIMEOUT)
    asked = time.monotonic()
    response = op.call(SetBool, 'supervisor/enable', SetBool.Request(data=False))
    answered = time.monotonic()
    assert response.success and 'disabled' in response.message
    assert op.spin_until(lambda: any(t > asked and not np.any(v) for t, v in op.commands),
                         TIMEOUT)
    first_zero = next(t for t, v in op.commands if t > asked and not np.any(v))
    assert first_zero - answered <= CONTROL_PERIOD + SLACK
    mark = time.monotonic()
    assert op.spin_until(lambda: len(op.states_since(mark)) > 50, TIMEOUT)
    assert all(not np.any(v) for t, v in op.commands if t > first_zero)
    states = op.states_since(mark)
    assert {s['status'] for s in states} == {float(Status.DISABLED.code)}
    assert all(s['enabled'] == 0.0 for s in states)
    # Frozen: the kept command u_0, the monitor and the dwell timer do not move.
    for label in ('vx', 'vy', 'monitor_signal', 'time_since_switch', 'e_hat_0'):
        assert len({s[label] for s in states}) == 1, label
    assert op.spin_until(lambda: (s := op.status_since(mark)) is not None
                         and 'disabled by request' in s.message, TIMEOUT)
    status = op.status_since(mark)
    assert status.level == DiagnosticStatus.OK, status.message
    assert {kv.key: kv.value for kv in status.values}['enabled'] == 'false'


def test_enable_true_resumes_where_control_stopped(
        open_loop: tuple[Operator, NodeProcess]) -> None:
    """~/enable true: the commands continue from the kept u_0 (nothing moved meanwhile)."""
    op, _ = open_loop
    kept = op.states[-1][1]
    assert kept['status'] == Status.DISABLED.code
    asked = time.monotonic()
    response = op.call(SetBool, 'supervisor/enable', SetBool.Request(data=True))
    assert response.success and 'enabled' in response.message
    assert op.spin_until(lambda: sum(s['status'] == Status.OK.code
                                     for s in op.states_since(asked)) > 26, TIMEOUT)
    after = [s for s in op.states_since(asked) if s['status'] == Status.OK.code]
    first = after[0]
    # The command goes on from the kept one at the rate it has around the pause (the ranges
    # did not change, so neither did e): no jump, however late the tick.
    history = [s for _, s in op.states]
    k = next(i for i, s in enumerate(history) if s['status'] == Status.DISABLED.code)
    before = history[k - 26:k]
    assert all(s['status'] == Status.OK.code for s in before)
    around = max(_rate(a, b) for window in (before, after[:26])
                 for a, b in zip(window, window[1:]))
    assert _rate(kept, first) <= 3.0 * around + 0.1, (_rate(kept, first), around)
    assert first['enabled'] == 1.0
    assert op.spin_until(lambda: any(t > asked and np.any(v) for t, v in op.commands), TIMEOUT)


def _rate(a: dict[str, float], b: dict[str, float]) -> float:
    """How fast the kept command u_0 changed from state ``a`` to ``b`` (m/s^2)."""
    return math.hypot(b['vx'] - a['vx'], b['vy'] - a['vy']) / (b['t'] - a['t'])


def test_reset_starts_from_scratch(open_loop: tuple[Operator, NodeProcess]) -> None:
    """~/reset: waiting until every link delivers again, then a start from zero."""
    op, _ = open_loop
    assert op.spin_until(lambda: op.states[-1][1]['status'] == Status.OK.code, TIMEOUT)
    before = op.states[-1][1]
    speed = math.hypot(before['vx'], before['vy'])
    assert speed > 0.05
    asked = time.monotonic()
    response = op.call(Trigger, 'supervisor/reset', Trigger.Request())
    assert response.success and 'reset' in response.message
    assert op.spin_until(lambda: any(s['status'] == Status.OK.code and s['restarts'] == 1.0
                                     for s in op.states_since(asked)), TIMEOUT)
    states = [s for s in op.states_since(asked) if s['restarts'] == 1.0]
    assert states[0]['status'] == Status.WAITING.code
    first = next(s for s in states if s['status'] == Status.OK.code)
    assert math.hypot(first['vx'], first['vy']) < 0.1 * speed       # u_0 started from 0
    mark = time.monotonic()
    assert op.spin_until(lambda: op.status_since(mark) is not None, TIMEOUT)
    values = {kv.key: kv.value for kv in op.status_since(mark).values}
    assert values['resets by request'] == '1'
    assert int(values['n1 bad variance']) > 0     # the negative variances, counted


def test_refused_shape_changes_say_why(open_loop: tuple[Operator, NodeProcess]) -> None:
    """A bad shape is refused with the start-up error; a read-only parameter says so."""
    op, _ = open_loop
    for name, value, words in (
            ('desired_distances', [2.0, 3.0], "parameter 'desired_distances': expected 3"),
            ('desired_distances', [2.0, -1.0, 3.0], 'must be positive'),
            ('nominal_neighbor_positions', [0.0, 0.0, 2.0, 0.0, 4.0, 0.0], 'co-linear')):
        (result,) = op.set_parameters(Parameter(name, value=value))
        assert not result.successful and words in result.reason, result.reason
    (result,) = op.set_parameters(Parameter('max_speed', value=1.0))
    assert not result.successful and 'read-only' in result.reason, result.reason
    assert op.states[-1][1]['reshapes'] == 0.0


def test_the_session_replays_to_the_bit(open_loop: tuple[Operator, NodeProcess],
                                        tmp_path: Path) -> None:
    """The input log of this session (disable, enable, reset, bad variances) replays exactly."""
    from rclpy.serialization import serialize_message

    from formation_keeper.analysis.replay import replay
    from formation_keeper.bag.writer import BagWriter
    from formation_keeper.core.inputbatch import message_records
    from formation_keeper.core.inputlog import decode_inputs
    op, _ = open_loop
    assert op.config is not None and op.inputs
    # The batch with the reset may reach this process seconds after the tests above saw its
    # effects (a reliable sample lost and repaired at the writer's next heartbeat, on a loaded
    # machine: a fresh-clone CI run found it missing): wait for it, decoding each batch once.
    kinds: list[str] = []
    seen = [0]

    def reset_logged() -> bool:
        for m in op.inputs[seen[0]:]:
            kinds.extend(ev.kind for r in message_records(m) for ev in decode_inputs(r).events)
        seen[0] = len(op.inputs)
        return 'reset' in kinds

    assert op.spin_until(reset_logged, TIMEOUT), kinds
    writer = BagWriter(tmp_path / 'bag')
    writer.add_topic(f'{NAMESPACE}/supervisor/config', 'std_msgs/msg/String')
    writer.add_topic(f'{NAMESPACE}/supervisor/inputs', 'std_msgs/msg/Float64MultiArray')
    writer.write(f'{NAMESPACE}/supervisor/config', serialize_message(String(data=op.config)), 1)
    for k, msg in enumerate(op.inputs):
        writer.write(f'{NAMESPACE}/supervisor/inputs', serialize_message(msg), 2 + k)
    writer.close()
    assert kinds == ['enable', 'enable', 'reset'], kinds
    summary = replay(tmp_path / 'bag').summary
    assert summary['reproducible'] and summary['reproduced'], summary
    assert summary['max_command_difference_mps'] == 0.0


def test_a_shape_whose_cover_fails_is_set_back(context: Context) -> None:
    """
    In-process: a shape whose geometry is fine but whose P would touch singular matrices (a
    triangle a tenth of the size with the same geometry_tolerance) is accepted, fails on the
    worker, and the parameters are set back to the shape in use.
    """
    from formation_keeper.nodes.supervisor import SupervisorNode
    values = dict(load_params_file(CONFIG)['supervisor'], dwell_time_check=False)
    node = SupervisorNode(context=context, namespace=f'{NAMESPACE}_inproc',
                          parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        small = {k: [0.1 * v for v in values[k]]
                 for k in ('desired_distances', 'nominal_neighbor_positions')}
        result = node.set_parameters_atomically([Parameter(k, value=v)
                                                 for k, v in small.items()])
        assert result.successful, result.reason
        end = time.monotonic() + TIMEOUT
        while time.monotonic() < end and \
                list(node.get_parameter('desired_distances').value) != values['desired_distances']:
            executor.spin_once(timeout_sec=0.02)
        assert list(node.get_parameter('desired_distances').value) == values['desired_distances']
        assert list(node.get_parameter('nominal_neighbor_positions').value) == \
            values['nominal_neighbor_positions']
        assert node.supervisor.reshapes == 0
        assert node.config.desired_distances == tuple(values['desired_distances'])
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


# ---------------------------------------------------------------------------- closed loop
def test_reshaping_over_dds_moves_agent0_to_its_new_place(
        context: Context, tmp_path: Path) -> None:
    """
    neighbor_sim and the supervisor: once on station, desired_distances is set for a place
    1.5 m away; agent 0 goes there with a peak error to it of at most 1.5 m + 10 %.
    """
    op = Operator(context, 'reshape_test_operator', feed_ranges=False)
    env = node_environment(DOMAIN_ID)
    desired = load_params_file(CONFIG)['supervisor']['desired_distances']
    sim = NodeProcess(_argv('neighbor_sim', f'desired_distances:={list(desired)}'),
                      tmp_path / 'neighbor_sim.log', env)
    sup = NodeProcess(_argv('supervisor', 'dwell_time_check:=false'),
                      tmp_path / 'supervisor.log', env)
    try:
        def error_to(d: np.ndarray) -> float:
            _, x0, nbrs = op.track[-1]
            return float(np.linalg.norm(x0 - least_squares_target(nbrs, d, guess=x0)))

        old = np.array(desired)
        assert op.spin_until(lambda: len(op.track) > 10 and error_to(old) < 0.05, 90.0), (
            sup.output()[-2000:])
        _, x0, nbrs = op.track[-1]
        new_place = least_squares_target(nbrs, old, guess=x0) + np.array([1.2, -0.9])
        new = np.linalg.norm(nbrs - new_place, axis=1)
        asked = time.monotonic()
        (result,) = op.set_parameters(Parameter('desired_distances', value=new.tolist()))
        assert result.successful, result.reason
        errors: list[float] = []

        def arrived() -> bool:
            errors.append(error_to(new))
            return errors[-1] < 0.05 and time.monotonic() - asked > 5.0

        assert op.spin_until(arrived, 60.0), (errors[::20], sup.output()[-2000:])
        assert max(errors) <= 1.1 * 1.5, max(errors)
        assert op.states[-1][1]['reshapes'] == 1.0
        assert sim.alive() and sup.alive()
        assert 'new shape 1' in sup.output()
    finally:
        op.close()
        codes = sup.stop(), sim.stop()
    assert codes == (0, 0), sup.output()[-2000:]
