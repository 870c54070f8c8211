"""
The supervisor node on a real base, over DDS: odometry in, linear.x/angular.z out, STALE odom.

A real supervisor process (``python -m formation_keeper.nodes.supervisor``) on a unicycle base
that takes its heading and its estimator's input from ``odom``; this test's node plays the UWB
driver (three ranges at 50 Hz) and the base (``odom`` when asked), in a domain of its own
(``FK_TEST_DOMAIN_ID_BASES``, else the first unused of 71, 74, 77), localhost only.
"""

from __future__ import annotations

from pathlib import Path
import sys
import time
from typing import Any, Iterator

import pytest

pytest.importorskip('rclpy')

from ros_util import (  # noqa: E402
    node_environment,
    NodeProcess,
    pick_test_domain,
    private_context,
    Spinner,
)

DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_BASES')
CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'
RANGES = (6.0, 6.5, 7.0)      # far from the desired distances: the robot must move
TIMEOUT = 60.0


class _Base(Spinner):
    """The UWB driver and the base: publishes ranges (and odom on demand), records the rest."""

    def __init__(self, context: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Range
        self.node = Node('base_under_test', context=context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.ranges = [self.node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data)
                       for n in ('n1', 'n2', 'n3')]
        self.odom = self.node.create_publisher(Odometry, 'odom', 10)
        self.commands: list[Twist] = []
        self.diagnostics: list[str] = []
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Twist, 'cmd_vel', self.commands.append, reliable)
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: self.diagnostics.extend(f'{s.level[0]}:{s.message}' for s in m.status
                                              if s.name.startswith('supervisor')), 10)
        self.send_odom = False
        self.node.create_timer(0.02, self._publish)

    def _publish(self) -> None:
        from formation_keeper.nodes import conversions as conv
        t = time.time()
        for pub, y in zip(self.ranges, RANGES):
            pub.publish(conv.range_message(y, t, 'base_link', 0.05, 200.0, 0.0))
        if self.send_odom:
            self.odom.publish(conv.odometry_message((0.0, 0.0), 0.0, (0.0, 0.0, 0.0), t))


@pytest.fixture
def base() -> Iterator[_Base]:
    for context in private_context(DOMAIN_ID):
        observer = _Base(context)
        yield observer
        observer.node.destroy_node()


def _supervisor(tmp_path: Path) -> NodeProcess:
    argv = [sys.executable, '-m', 'formation_keeper.nodes.supervisor', '--ros-args',
            '--params-file', str(CONFIG), '-p', 'dwell_time_check:=false',
            '-p', 'base_type:=unicycle', '-p', 'velocity_source:=odom',
            '-p', 'tag_offset:=[0.2, 0.0]', '-p', 'diagnostics_period:=0.2']
    return NodeProcess(argv, tmp_path / 'supervisor.log', node_environment(DOMAIN_ID))


def test_missing_odometry_is_stale_and_odometry_starts_a_planar_command(
        base: _Base, tmp_path: Path) -> None:
    """No odom: STALE naming it, zero commands; odom arrives: control, linear.x/angular.z."""
    proc = _supervisor(tmp_path)
    try:
        assert base.spin_until(lambda: any('no odom' in d for d in base.diagnostics), TIMEOUT), \
            (base.diagnostics[-5:], proc.output()[-2000:])
        stale = [d for d in base.diagnostics if 'no odom' in d][-1]
        assert stale.startswith('3:'), stale        # DiagnosticStatus.STALE
        assert base.commands, 'no command while stale'
        assert all(c.linear.x == c.linear.y == c.angular.z == 0.0 for c in base.commands)
        seen = len(base.commands)
        base.send_odom = True
        assert base.spin_until(lambda: any(c.angular.z != 0.0 or c.linear.x != 0.0
                                           for c in base.commands[seen:]), TIMEOUT), \
            proc.output()[-2000:]
        assert all((c.linear.y, c.linear.z, c.angular.x, c.angular.y) == (0.0, 0.0, 0.0, 0.0)
                   for c in base.commands)
        assert 'unicycle base' in proc.output()
    finally:
        assert proc.stop() == 0, proc.output()[-2000:]
