"""
Range calibration and quality over DDS: a supervisor process with range_offsets and range_scales.

This test's node plays the UWB driver (three ranges at 50 Hz, n2's with a negative variance, which
is bad data) in a domain of its own (``FK_TEST_DOMAIN_ID_RANGE_QUALITY``, else the first unused of
72, 75, 78), localhost only, and reads the supervisor's ``~/state`` and ``/diagnostics``.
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

DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_RANGE_QUALITY')
CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'default.yaml'
RAW = (6.0, 6.5, 7.0)
VARIANCES = (0.0025, -1.0, 0.0)
TIMEOUT = 60.0


class _Driver(Spinner):
    """Publishes the ranges; keeps the latest supervisor state and diagnostic values."""

    def __init__(self, context: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Range
        from std_msgs.msg import Float64MultiArray

        from formation_keeper.nodes import conversions as conv
        self.node = Node('uwb_driver_under_test', context=context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.pubs = [self.node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data)
                     for n in ('n1', 'n2', 'n3')]
        self.state: dict[str, float] = {}
        self.values: dict[str, str] = {}

        def on_state(msg: Float64MultiArray) -> None:
            self.state = conv.multiarray_to_dict(msg)

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                if status.name.startswith('supervisor'):
                    self.values = {kv.key: kv.value for kv in status.values}

        self.node.create_subscription(Float64MultiArray, 'supervisor/state', on_state, 10)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        self.node.create_timer(0.02, self._publish)

    def _publish(self) -> None:
        from formation_keeper.nodes import conversions as conv
        t = time.time()
        for pub, y, var in zip(self.pubs, RAW, VARIANCES):
            pub.publish(conv.range_message(y, t, 'base_link', 0.05, 200.0, var))


@pytest.fixture
def driver() -> Iterator[_Driver]:
    for context in private_context(DOMAIN_ID):
        observer = _Driver(context)
        yield observer
        observer.node.destroy_node()


def test_offsets_scales_and_bad_variance_over_dds(driver: _Driver, tmp_path: Path) -> None:
    """Held ranges are (raw - offset) * scale; a negative variance is counted per link."""
    argv = [sys.executable, '-m', 'formation_keeper.nodes.supervisor', '--ros-args',
            '--params-file', str(CONFIG), '-p', 'dwell_time_check:=false',
            '-p', 'range_offsets:=[0.5, 0.0, 0.25]', '-p', 'range_scales:=[1.0, 1.0, 0.5]',
            '-p', 'diagnostics_period:=0.2']
    proc = NodeProcess(argv, tmp_path / 'supervisor.log', node_environment(DOMAIN_ID))
    try:
        def seen() -> bool:
            return (driver.state.get('held_n3', 0.0) > 0.0
                    and int(driver.values.get('n2 bad variance', '0')) > 10)

        assert driver.spin_until(seen, TIMEOUT), (driver.state, driver.values,
                                                  proc.output()[-2000:])
        assert driver.state['held_n1'] == pytest.approx(5.5)
        assert driver.state['held_n2'] == pytest.approx(6.5)
        assert driver.state['held_n3'] == pytest.approx((7.0 - 0.25) * 0.5)
        assert driver.values['n1 bad variance'] == '0'
        assert driver.values['n3 bad variance'] == '0'
    finally:
        assert proc.stop() == 0, proc.output()[-2000:]
