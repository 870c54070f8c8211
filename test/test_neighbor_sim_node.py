"""
Tests of the ``neighbor_sim`` node: a real process, observed and driven from this test.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain of
these tests' own (``FK_TEST_DOMAIN_ID_NEIGHBOR_SIM``, else the first unused of 32, 35, 38, 41),
on a private ``Context``.
"""

from __future__ import annotations

from collections.abc import Iterator
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from ros_util import node_environment, pick_test_domain, Spinner  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from formation_keeper.core.config import load_params_file  # noqa: E402
from formation_keeper.core.geometry import rotation  # noqa: E402
from formation_keeper.nodes import conversions as conv  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
# The module's own domain: $DOMAIN_ENV, else the first of these that no participant on this
# machine uses (another run of the suite may be going on).
DOMAIN_ENV = 'FK_TEST_DOMAIN_ID_NEIGHBOR_SIM'
DOMAIN_ID = pick_test_domain(DOMAIN_ENV)
SCENARIO = load_params_file(CONFIG)['neighbor_sim']
DESIRED = load_params_file(CONFIG)['supervisor']['desired_distances']
NAMES = tuple(SCENARIO['neighbor_names'])
RANGE_RATE = float(SCENARIO['range_rate'])
HEADING = float(SCENARIO['agent0_heading'])
VELOCITY = np.array(SCENARIO['formation_velocity'])
NOISE_STD = float(SCENARIO['noise_std'])
DISCOVERY_TIMEOUT = 15.0


def _environment() -> dict[str, str]:
    return node_environment(DOMAIN_ID)


def _xy(msg: PoseStamped) -> np.ndarray:
    return np.array([msg.pose.position.x, msg.pose.position.y])


class Observer(Spinner):
    """This test's node: records everything the simulator publishes, sends commands."""

    def __init__(self, context: Context) -> None:
        self.node = Node('neighbor_sim_test_observer', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.ranges: dict[str, list[tuple[float, Range]]] = {n: [] for n in NAMES}
        self.poses: dict[str, list[tuple[float, PoseStamped]]] = {
            n: [] for n in ('agent0',) + NAMES}
        self.errors: list[float] = []
        self.markers: list[MarkerArray] = []
        for n in NAMES:
            self.node.create_subscription(
                Range, f'range/{n}', lambda m, n=n: self.ranges[n].append((time.monotonic(), m)),
                qos_profile_sensor_data)
        for n in self.poses:
            self.node.create_subscription(
                PoseStamped, f'truth/{n}',
                lambda m, n=n: self.poses[n].append((time.monotonic(), m)), 10)
        self.node.create_subscription(Float64, 'truth/range_error',
                                      lambda m: self.errors.append(m.data), 10)
        self.node.create_subscription(MarkerArray, 'truth/markers', self.markers.append, 10)
        self.cmd = self.node.create_publisher(Twist, 'cmd_vel', 10)
        self.cmd_stamped = self.node.create_publisher(TwistStamped, 'cmd_vel_stamped', 10)


    def agent0(self) -> PoseStamped:
        """The latest pose of agent 0."""
        return self.poses['agent0'][-1][1]

    def close(self) -> None:
        """Destroy the observer node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Observer]:
    """A real neighbor_sim process and this test's observer on a private context."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = Context()
    rclpy.init(args=[], context=context, domain_id=DOMAIN_ID)
    log = tmp_path_factory.mktemp('neighbor_sim') / 'neighbor_sim.log'
    distances = '[' + ', '.join(repr(float(d)) for d in DESIRED) + ']'
    argv = [sys.executable, '-m', 'formation_keeper.nodes.neighbor_sim', '--ros-args',
            '--params-file', str(CONFIG), '-p', f'desired_distances:={distances}']
    with open(log, 'w') as out:
        proc = subprocess.Popen(argv, env=_environment(), stdout=out, stderr=subprocess.STDOUT)
        observer = Observer(context)
        try:
            assert observer.spin_until(
                lambda: all(observer.ranges[n] for n in NAMES) and all(observer.poses.values())
                and observer.errors, DISCOVERY_TIMEOUT), log.read_text()
            yield observer
        finally:
            observer.close()
            rclpy.try_shutdown(context=context)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=10)
    assert code == 0, log.read_text()


def test_ranges_on_every_link_at_range_rate(sim: Observer) -> None:
    """About range_rate samples per second per link, REP 117 fields, near the true range."""
    start = time.monotonic()
    window = 2.0
    sim.spin_for(window + 0.1)
    for name in NAMES:
        got = [m for t, m in sim.ranges[name] if start <= t < start + window]
        assert abs(len(got) / window - RANGE_RATE) <= 0.15 * RANGE_RATE, (name, len(got))
        m = got[-1]
        assert m.radiation_type == conv.UWB_RADIATION_TYPE
        assert m.field_of_view == 0.0
        assert (m.min_range, m.max_range) == pytest.approx((0.05, 200.0))
        assert m.variance == pytest.approx(NOISE_STD ** 2)
        stamps = [conv.time_to_seconds(g.header.stamp) for g in got]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))     # in order, distinct
    # Values agree with the truth poses (noise 5 cm), each compared with the truth at its own
    # stamp: the formation moves, so ranges drift by centimetres within half a second.
    a0 = _xy(sim.agent0())

    def track(poses: list) -> tuple[np.ndarray, np.ndarray]:
        stamps = np.array([conv.time_to_seconds(p.header.stamp) for _, p in poses])
        return stamps, np.array([_xy(p) for _, p in poses])

    t0, xy0 = track(sim.poses['agent0'])
    for name in NAMES:
        ti, xyi = track(sim.poses[name])
        samples = sim.ranges[name][-25:]
        ts = np.array([conv.time_to_seconds(m.header.stamp) for _, m in samples])
        inside = (ts >= max(t0[0], ti[0])) & (ts <= min(t0[-1], ti[-1]))
        assert np.count_nonzero(inside) >= 10, name
        rel = np.column_stack([np.interp(ts, ti, xyi[:, k]) - np.interp(ts, t0, xy0[:, k])
                               for k in range(2)])
        residual = np.array([m.range for _, m in samples]) - np.linalg.norm(rel, axis=1)
        assert abs(float(np.median(residual[inside]))) < 0.05, (name, residual)
    # The range error matches its definition.
    err = math.sqrt(sum((float(np.linalg.norm(_xy(sim.poses[n][-1][1]) - a0)) - d) ** 2
                        for n, d in zip(NAMES, DESIRED)))
    assert sim.errors[-1] == pytest.approx(err, abs=0.05)


def test_truth_poses_and_markers(sim: Observer) -> None:
    """Poses at about 20 Hz in the world frame; the formation moves at its velocity."""
    start = time.monotonic()
    sim.spin_for(1.0)
    recent = [m for t, m in sim.poses['n1'] if t >= start]
    assert 14 <= len(recent) <= 26
    assert recent[-1].header.frame_id == 'world'
    dt = conv.time_to_seconds(recent[-1].header.stamp) - conv.time_to_seconds(
        recent[0].header.stamp)
    moved = _xy(recent[-1]) - _xy(recent[0])
    assert moved == pytest.approx(VELOCITY * dt, abs=1e-6)
    yaw = 2.0 * math.atan2(sim.agent0().pose.orientation.z, sim.agent0().pose.orientation.w)
    assert yaw == pytest.approx(HEADING)
    assert sim.markers, 'no truth/markers'
    assert len(sim.markers[-1].markers) == len(NAMES) + 2     # spheres + one line list


def test_integrates_cmd_vel_in_agent0_frame(sim: Observer) -> None:
    """Twist and TwistStamped move agent 0 along R(heading) u; the watchdog stops it."""
    def drive(velocity: tuple[float, float], stamped: bool, seconds: float) -> np.ndarray:
        assert sim.spin_until(lambda: sim.poses['agent0'], 1.0)
        sim.spin_for(0.7)                       # previous command expired, agent at rest
        before = _xy(sim.agent0())
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            twist = Twist()
            twist.linear.x, twist.linear.y = velocity
            if stamped:
                sim.cmd_stamped.publish(TwistStamped(twist=twist))
            else:
                sim.cmd.publish(twist)
            sim.spin_for(0.05)
        # The watchdog stops the agent 0.5 s after the last command the simulator took in: on
        # a loaded machine it may take the last ones late. Wait (up to 10 s) for two poses
        # 0.3 s apart at the same place, the agent at rest again.
        sim.spin_for(0.5 + 0.3)
        rest: list[np.ndarray] = []

        def at_rest() -> bool:
            rest.append(_xy(sim.agent0()))
            sim.spin_for(0.3)
            return bool(np.allclose(_xy(sim.agent0()), rest[-1], rtol=0.0, atol=1e-9))
        assert sim.spin_until(at_rest, 10.0), f'agent 0 still moving: {rest[-3:]}'
        return rest[-1] - before

    for velocity, stamped in (((1.0, 0.0), False), ((0.0, 0.5), True)):
        moved = drive(velocity, stamped, 1.0)
        expected_dir = rotation(HEADING) @ np.array(velocity)
        expected = expected_dir * 1.5           # 1 s of commands + 0.5 s watchdog hold
        cos = float(moved @ expected_dir) / (np.linalg.norm(moved) * np.linalg.norm(
            expected_dir))
        assert cos > math.cos(math.radians(2.0)), (moved, expected)
        assert np.linalg.norm(moved) == pytest.approx(np.linalg.norm(expected), rel=0.15)


def test_follows_a_rotating_path(tmp_path: Path) -> None:
    """
    path_segments, path_repeat and formation_rotates reach the node: its truth poses are the
    core's ``Truth`` on that path (the same as ``simulate``), oriented along the path heading.
    """
    from formation_keeper.core.config import ScenarioConfig
    from formation_keeper.core.scenario import Truth

    turn_rate = 0.1         # rad/s: the heading tells the simulated time (for 62.8 s)
    path = [100.0, 0.4, turn_rate]
    truth = Truth(ScenarioConfig.from_params({**SCENARIO, 'path_segments': path,
                                              'path_repeat': True,
                                              'formation_rotates': True}))
    heading0 = truth.motion.heading0
    namespace = 'path_test'
    argv = [sys.executable, '-m', 'formation_keeper.nodes.neighbor_sim', '--ros-args',
            '-r', f'__ns:=/{namespace}', '--params-file', str(CONFIG),
            '-p', f'path_segments:={path}', '-p', 'path_repeat:=true',
            '-p', 'formation_rotates:=true']
    context = Context()
    rclpy.init(args=[], context=context, domain_id=DOMAIN_ID)
    log = tmp_path / 'neighbor_sim_path.log'
    poses: dict[str, list[PoseStamped]] = {n: [] for n in NAMES}
    with open(log, 'w') as out:
        proc = subprocess.Popen(argv, env=_environment(), stdout=out, stderr=subprocess.STDOUT)
        node = Node('neighbor_sim_path_observer', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        for n in NAMES:
            node.create_subscription(PoseStamped, f'/{namespace}/truth/{n}',
                                     lambda m, n=n: poses[n].append(m), 10)
        try:
            end = time.monotonic() + DISCOVERY_TIMEOUT
            while time.monotonic() < end and min(len(p) for p in poses.values()) < 20:
                executor.spin_once(timeout_sec=0.02)
        finally:
            executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=10)
    assert code == 0, log.read_text()
    assert min(len(p) for p in poses.values()) >= 20, log.read_text()
    stamps = [conv.time_to_seconds(m.header.stamp) for m in poses['n1']]
    assert stamps[-1] - stamps[0] > 0.5
    # The poses of one publication share a stamp.
    by_stamp = [{conv.time_to_seconds(m.header.stamp): m for m in poses[n]} for n in NAMES]
    common = sorted(set(by_stamp[0]).intersection(*by_stamp[1:]))
    assert len(common) >= 15
    for stamp in common:
        msgs = [b[stamp] for b in by_stamp]
        yaw = 2.0 * math.atan2(msgs[0].pose.orientation.z, msgs[0].pose.orientation.w)
        assert all(2.0 * math.atan2(m.pose.orientation.z, m.pose.orientation.w)
                   == pytest.approx(yaw) for m in msgs)
        t = ((yaw - heading0) % (2.0 * math.pi)) / turn_rate     # simulated time of the poses
        assert np.array([_xy(m) for m in msgs]) == pytest.approx(truth.neighbors(t), abs=1e-6)
