"""
The ``supervisor_lifecycle`` node driven over DDS as a lifecycle manager drives it: the
``lifecycle_msgs`` services ``~/change_state`` and ``~/get_state`` of a real node process.

The node runs as a child process in a namespace of this process's own; the test's node feeds
it the ranges of a fixed geometry, follows ``cmd_vel`` and ``~/state`` and makes the
transitions. Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a
domain of these tests' own (``FK_TEST_DOMAIN_ID_LIFECYCLE``, else the first free of 71, 74,
77). Conditions are waited for with generous timeouts.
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

from geometry_msgs.msg import Twist  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from ros_util import (  # noqa: E402
    node_environment,
    NodeProcess,
    pick_test_domain,
    private_context,
    Spinner,
)
from sensor_msgs.msg import Range  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from formation_keeper.core.config import load_params_file  # noqa: E402
from formation_keeper.core.types import Status  # noqa: E402
from formation_keeper.nodes import conversions as conv  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_LIFECYCLE')
NAMESPACE = f'/fk_lc_{os.getpid()}'
RANGES = (5.8, 9.4, 8.3)      # a fixed geometry: agent 0 keeps being commanded
TIMEOUT = 45.0
QUIET = 1.0                   # s without a command that count as silence


class Manager(Spinner):
    """A lifecycle manager in miniature, which also feeds ranges and follows the outputs."""

    def __init__(self, context: Context) -> None:
        self.node = Node('lifecycle_test_manager', namespace=NAMESPACE, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.states: list[tuple[float, dict[str, float]]] = []
        n = self.node
        n.create_subscription(Twist, 'cmd_vel', lambda m: self.commands.append(
            (time.monotonic(), conv.twist_to_velocity(m))), 10)
        n.create_subscription(Float64MultiArray, 'supervisor/state', lambda m: self.states.append(
            (time.monotonic(), conv.multiarray_to_dict(m))), 10)
        self.pubs = [n.create_publisher(Range, f'range/{name}', qos_profile_sensor_data)
                     for name in ('n1', 'n2', 'n3')]
        n.create_timer(0.02, self._send)

    def _send(self) -> None:
        stamp = self.node.get_clock().now().to_msg()
        for pub, y in zip(self.pubs, RANGES):
            msg = conv.range_message(y, 0.0, 'base_link', 0.05, 200.0, 0.0025)
            msg.header.stamp = stamp
            pub.publish(msg)

    def _call(self, srv_type: Any, name: str, request: Any, resend: float | None = None) -> Any:
        return self.call_service(self.node, srv_type, name, request, TIMEOUT, resend)

    def state(self) -> int:
        """The node's primary state id (``~/get_state``; a query, so sent again if unanswered)."""
        return self._call(GetState, 'supervisor/get_state', GetState.Request(),
                          resend=5.0).current_state.id

    def change(self, transition: int) -> bool:
        """Request a transition (``~/change_state``); return whether it succeeded."""
        request = ChangeState.Request(transition=Transition(id=transition))
        return self._call(ChangeState, 'supervisor/change_state', request).success

    def set_parameter(self, name: str, value: Any) -> Any:
        """Set one parameter of the node through its service."""
        request = SetParameters.Request(parameters=[Parameter(name, value=value)
                                                    .to_parameter_msg()])
        (result,) = self._call(SetParameters, 'supervisor/set_parameters', request).results
        return result

    def commands_since(self, since: float) -> list[np.ndarray]:
        """The commands received after ``since`` (monotonic s)."""
        return [v for t, v in self.commands if t > since]

    def states_since(self, since: float) -> list[dict[str, float]]:
        """The states received after ``since``."""
        return [s for t, s in self.states if t > since]

    def close(self) -> None:
        """Destroy the node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def managed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Manager, NodeProcess]]:
    """The lifecycle node process, unconfigured, and its manager."""
    context = next(contexts := private_context(DOMAIN_ID))
    log = tmp_path_factory.mktemp('lifecycle') / 'supervisor_lifecycle.log'
    argv = [sys.executable, '-m', 'formation_keeper.nodes.supervisor_lifecycle', '--ros-args',
            '-r', f'__ns:={NAMESPACE}', '--params-file', str(CONFIG),
            '-p', 'dwell_time_check:=false']
    proc = NodeProcess(argv, log, node_environment(DOMAIN_ID))
    manager = Manager(context)
    try:
        yield manager, proc
    finally:
        manager.close()
        code = proc.stop()
        for _ in contexts:
            pass
    assert code == 0, proc.output()


def test_unconfigured_it_only_answers_and_a_bad_parameter_fails_configure(
        managed: tuple[Manager, NodeProcess]) -> None:
    """Unconfigured: no topics yet; configure with a bad value fails, naming it, and stays."""
    mgr, proc = managed
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert not mgr.commands and not mgr.states
    good = load_params_file(CONFIG)['supervisor']['desired_distances']
    assert mgr.set_parameter('desired_distances', [2.0, 3.0]).successful   # checked later
    assert not mgr.change(Transition.TRANSITION_CONFIGURE)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert mgr.spin_until(lambda: "parameter 'desired_distances'" in proc.output(), TIMEOUT)
    assert mgr.set_parameter('desired_distances', list(good)).successful
    assert proc.alive()


def test_configure_builds_it_inactive_and_silent(managed: tuple[Manager, NodeProcess]) -> None:
    """Configured: ~/state runs, disabled by the lifecycle; cmd_vel says nothing."""
    mgr, _ = managed
    mark = time.monotonic()
    assert mgr.change(Transition.TRANSITION_CONFIGURE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert mgr.spin_until(lambda: len(mgr.states_since(mark)) > 25, TIMEOUT)
    assert {s['status'] for s in mgr.states_since(mark)} == {float(Status.DISABLED.code)}
    assert not mgr.commands_since(mark)
    # Configured, the start-up parameters are refused, saying what to do.
    result = mgr.set_parameter('max_speed', 1.0)
    assert not result.successful and 'cannot change while the supervisor is configured' \
        in result.reason, result.reason


def test_activate_runs_control(managed: tuple[Manager, NodeProcess]) -> None:
    """Active: non-zero commands and status ok."""
    mgr, _ = managed
    mark = time.monotonic()
    assert mgr.change(Transition.TRANSITION_ACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_ACTIVE
    assert mgr.spin_until(lambda: sum(s['status'] == Status.OK.code
                                      for s in mgr.states_since(mark)) > 50, TIMEOUT)
    assert any(np.any(v) for v in mgr.commands_since(mark))


def test_deactivate_sends_zero_keeps_the_estimator_and_activate_resumes(
        managed: tuple[Manager, NodeProcess]) -> None:
    """Deactivate: a last zero command, silence, a frozen estimator; activate goes on."""
    mgr, _ = managed
    mark = time.monotonic()
    assert mgr.change(Transition.TRANSITION_DEACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert mgr.spin_until(lambda: len(mgr.states_since(mark)) > 25
                          and mgr.states_since(mark)[-1]['status'] == Status.DISABLED.code,
                          TIMEOUT)
    after = mgr.commands_since(mark)
    assert after and not np.any(after[-1]), after[-3:]
    quiet = time.monotonic()
    mgr.spin_until(lambda: False, QUIET)
    assert not mgr.commands_since(quiet + 0.1)
    frozen = [s for s in mgr.states_since(mark) if s['status'] == Status.DISABLED.code]
    for label in ('vx', 'vy', 'e_hat_0', 'monitor_signal'):
        assert len({s[label] for s in frozen}) == 1, label
    kept = frozen[-1]
    running = [s for _, s in mgr.states if s['status'] == Status.OK.code][-25:]
    mark = time.monotonic()
    assert mgr.change(Transition.TRANSITION_ACTIVATE)
    assert mgr.spin_until(lambda: sum(s['status'] == Status.OK.code
                                      for s in mgr.states_since(mark)) > 25, TIMEOUT)
    after = [s for s in mgr.states_since(mark) if s['status'] == Status.OK.code]
    # The command goes on from the one kept at the rate it has around the pause (the ranges
    # did not change): no jump, however late the tick.
    around = max(_rate(a, b) for window in (running, after)
                 for a, b in zip(window, window[1:]))
    assert _rate(kept, after[0]) <= 3.0 * around + 0.1, (_rate(kept, after[0]), around)


def _rate(a: dict[str, float], b: dict[str, float]) -> float:
    """How fast the kept command u_0 changed from state ``a`` to ``b`` (m/s^2)."""
    return math.hypot(b['vx'] - a['vx'], b['vy'] - a['vy']) / (b['t'] - a['t'])


def test_cleanup_and_shutdown(managed: tuple[Manager, NodeProcess]) -> None:
    """Cleanup drops the core (no more state), configure works again, shutdown finalizes."""
    mgr, proc = managed
    assert mgr.change(Transition.TRANSITION_DEACTIVATE)
    assert mgr.change(Transition.TRANSITION_CLEANUP)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    mark = time.monotonic()
    mgr.spin_until(lambda: False, QUIET)
    assert not mgr.states_since(mark + 0.2)
    assert mgr.change(Transition.TRANSITION_CONFIGURE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert mgr.change(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert mgr.state() == State.PRIMARY_STATE_FINALIZED
    assert proc.alive()
