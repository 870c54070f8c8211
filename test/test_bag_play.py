"""Play a bag written by `BagWriter` and receive it in this process (private contexts)."""

from __future__ import annotations

from collections.abc import Iterator
import os
from pathlib import Path
import threading
import time

from geometry_msgs.msg import Twist
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from rclpy.serialization import serialize_message
from ros_util import pick_test_domain
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Range

from formation_keeper.bag.qos import QosProfile
from formation_keeper.bag.writer import BagWriter
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.nodes.player import play
from formation_keeper.nodes.qos import qos_from_rclpy, qos_to_rclpy

pytestmark = pytest.mark.ros
DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_PLAY')
PREFIX = f'/fk_play_{os.getpid()}'
T0 = 1_700_000_000_000_000_000
SPACING = 0.05  # seconds between recorded Twist messages
COUNT = 20


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    path = tmp_path / 'recorded'
    with BagWriter(path) as writer:
        writer.add_topic(f'{PREFIX}/cmd_vel', 'geometry_msgs/msg/Twist',
                         offered_qos_profiles=[QosProfile(depth=10)])
        writer.add_topic(f'{PREFIX}/range', 'sensor_msgs/msg/Range',
                         offered_qos_profiles=[QosProfile(depth=5, reliability='best_effort')])
        for i in range(COUNT):
            t = T0 + round(i * SPACING * 1e9)
            twist = Twist()
            twist.linear.x = float(i)
            writer.write(f'{PREFIX}/cmd_vel', serialize_message(twist), t)
            if i % 2:
                writer.write(f'{PREFIX}/range', serialize_message(Range(range=float(i))), t + 1)
    return path


def _context(monkeypatch: pytest.MonkeyPatch) -> Context:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    return context


class Listener:
    """A subscriber node spinning in a thread, recording arrival times."""

    def __init__(self, context: Context) -> None:
        self.node = Node(f'fk_listener_{os.getpid()}', context=context)
        self.twists: list[tuple[float, float]] = []
        self.ranges: list[float] = []
        self.clock: list[int] = []
        self.node.create_subscription(
            Twist, f'{PREFIX}/cmd_vel',
            lambda m: self.twists.append((time.monotonic(), m.linear.x)), QoSProfile(depth=100))
        self.node.create_subscription(
            Range, f'{PREFIX}/range', lambda m: self.ranges.append(m.range),
            qos_profile_sensor_data)
        self.node.create_subscription(
            Clock, '/clock', lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec),
            10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.node.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context was shut down under us
                return

    def wait_for(self, count: int, timeout: float = 5.0) -> None:
        """Wait until `count` Twist messages arrived or `timeout` seconds passed."""
        deadline = time.monotonic() + timeout
        while len(self.twists) < count and time.monotonic() < deadline:
            time.sleep(0.02)


@pytest.fixture
def contexts(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[Listener, Context]]:
    listener_context = _context(monkeypatch)
    player_context = _context(monkeypatch)
    listener = Listener(listener_context)
    yield listener, player_context
    rclpy.shutdown(context=listener_context)
    listener.thread.join(2.0)
    listener.node.destroy_node()
    rclpy.shutdown(context=player_context)


def test_play_republishes_in_order_with_recorded_spacing(
        bag: Path, contexts: tuple[Listener, Context]) -> None:
    listener, player_context = contexts
    report = play(bag, context=player_context, node_name=f'fk_player_{os.getpid()}',
                  wait_for_subscribers=10.0, delay=0.3)
    listener.wait_for(COUNT)
    assert report.per_topic == {f'{PREFIX}/cmd_vel': COUNT, f'{PREFIX}/range': COUNT // 2}
    assert not report.interrupted
    values = [value for _, value in listener.twists]
    assert values == [float(i) for i in range(COUNT)]
    times = [t for t, _ in listener.twists]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert sum(gaps) / len(gaps) == pytest.approx(SPACING, abs=0.015)
    assert times[-1] - times[0] == pytest.approx((COUNT - 1) * SPACING, abs=0.25)
    assert len(listener.ranges) >= COUNT // 2 - 1


def test_play_rate_topics_and_clock(bag: Path, contexts: tuple[Listener, Context]) -> None:
    listener, player_context = contexts
    report = play(bag, rate=2.0, clock=True, topics=[f'{PREFIX}/cmd_vel'],
                  context=player_context, node_name=f'fk_player_{os.getpid()}',
                  wait_for_subscribers=10.0, delay=0.3)
    listener.wait_for(COUNT)
    assert report.per_topic == {f'{PREFIX}/cmd_vel': COUNT}
    assert listener.ranges == []
    times = [t for t, _ in listener.twists]
    assert len(times) == COUNT
    assert times[-1] - times[0] == pytest.approx((COUNT - 1) * SPACING / 2, abs=0.2)
    bag_end = T0 + round((COUNT - 1) * SPACING * 1e9)
    assert listener.clock, 'no /clock received'
    assert all(T0 <= t <= bag_end for t in listener.clock)
    assert listener.clock == sorted(listener.clock)


def test_play_rejects_bad_arguments(bag: Path, tmp_path: Path) -> None:
    with pytest.raises(FormationKeeperError, match='rate'):
        play(bag, rate=0.0)
    with pytest.raises(FormationKeeperError, match='no topic /nope'):
        play(bag, topics=['/nope'])
    with pytest.raises(FormationKeeperError, match='does not exist'):
        play(tmp_path / 'missing')


def test_qos_conversions_round_trip() -> None:
    profile = QosProfile(depth=7, reliability='best_effort', durability='transient_local')
    assert qos_from_rclpy(qos_to_rclpy(profile)) == profile
    assert qos_from_rclpy(qos_profile_sensor_data).reliability == 'best_effort'
