"""Helpers shared by the tests that start ROS processes or spin rclpy nodes."""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Iterator

REPO = Path(__file__).resolve().parents[1]


# Test modules draw their ROS domains from this range, apart from the launcher's 60-100 (its
# runs in the tests pick there): one drawn at random, never one this process handed out before
# or one in which a participant is seen on this machine. Two test runs at once (a fresh-clone
# CI run beside a developer's) thus meet on a domain with a chance of a few percent per module
# instead of always, as when every run took each module's first free fixed candidate at import.
TEST_DOMAINS = range(101, 201)
_handed_out: set[int] = set()


def pick_test_domain(env_var: str, candidates: tuple[int, ...] = ()) -> int:
    """
    The test module's ROS domain: ``$env_var`` if set, else a random free one.

    ``candidates`` (optional) are tried first, in random order, before the rest of
    :data:`TEST_DOMAINS`.
    """
    if os.environ.get(env_var):
        return int(os.environ[env_var])
    import random
    try:
        from formation_keeper.launcher import domain_in_use
    except ImportError:   # pragma: no cover - the package is importable wherever tests run
        def domain_in_use(domain: int) -> bool:
            return False
    rng = random.Random()
    first = [d for d in candidates if d not in _handed_out]
    rest = [d for d in TEST_DOMAINS if d not in _handed_out and d not in candidates]
    rng.shuffle(first)
    rng.shuffle(rest)
    for domain in first + rest:
        if not domain_in_use(domain):
            _handed_out.add(domain)
            return domain
    raise RuntimeError(f'no free ROS domain for the tests in {TEST_DOMAINS}; set {env_var}')


def node_environment(domain: int) -> dict[str, str]:
    """Environment of a child node: its domain, localhost discovery, this repository first."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    return env


class NodeProcess:
    """A node started as a child process (``argv``), its output in the file ``log``."""

    def __init__(self, argv: list[str], log: Path, env: dict[str, str]) -> None:
        self.log = log
        self._output = open(log, 'w')  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(argv, env=env, stdout=self._output,
                                        stderr=subprocess.STDOUT, cwd=REPO)

    def output(self) -> str:
        """Return what the process printed so far."""
        return self.log.read_text()

    def alive(self) -> bool:
        """Whether the process still runs."""
        return self.process.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Send `sig` (if still running), wait for the exit and return the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            return self.process.wait(timeout)
        finally:
            if self.process.poll() is None:
                self.process.kill()
                self.process.wait()
            self._output.close()


class Spinner:
    """Mixin for test observers that own ``self.executor``: spin until a condition holds."""

    executor: Any
    spin_step = 0.02

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` holds or ``timeout`` s passed; return ``predicate()``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=self.spin_step)
            if predicate():
                return True
        return predicate()

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds``."""
        self.spin_until(lambda: False, seconds)

    def call_service(self, node: Any, srv_type: Any, name: str, request: Any,
                     timeout: float, resend: float | None = None) -> Any:
        """
        Call service ``name`` from ``node`` once it is there and return its response.

        Fails after ``timeout`` s, for the service to appear and again for the answer. With
        ``resend`` (only for a request that may be repeated, such as a query), the request is
        sent again every ``resend`` s until an answer comes: a client can see the service
        ready while the server has not yet matched the client's response reader, and the one
        answer is then lost (a fresh-clone CI run waited 45 s for ``get_state``).
        """
        client = node.create_client(srv_type, name)
        try:
            assert self.spin_until(client.service_is_ready, timeout), f'no service {name}'
            end = time.monotonic() + timeout
            futures = [client.call_async(request)]
            while time.monotonic() < end:
                step = end - time.monotonic() if resend is None else min(
                    resend, end - time.monotonic())
                if self.spin_until(lambda: any(f.done() for f in futures), step):
                    break
                if resend is not None:
                    futures.append(client.call_async(request))
            done = [f for f in futures if f.done()]
            assert done, f'{name} did not answer'
            return done[0].result()
        finally:
            node.destroy_client(client)


def private_context(domain: int) -> Iterator[Any]:
    """Yield a private rclpy Context on ``domain`` with localhost discovery; shut it down."""
    import rclpy
    from rclpy.context import Context
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


class SimClockFeeder:
    """
    Drives a node on sim time from the test: ``/clock`` and one range topic per neighbour.

    Creates a feeder node (``name``, in ``namespace``) and one executor spinning both it and
    ``node``; the test adds its own subscriptions to :attr:`node`. :meth:`run` publishes
    ``/clock`` at 100 Hz (optional) and every range at 50 Hz, spinning between steps.
    """

    def __init__(self, context: Any, node: Any, name: str, names: Any, ranges: Any,
                 namespace: str | None = None) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Range
        self.target = node
        self.node = Node(name, namespace=namespace, context=context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.node)
        self.clock = self.node.create_publisher(Clock, '/clock', 10)
        self.pubs = [self.node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data)
                     for n in names]
        self.ranges = [float(r) for r in ranges]

    def run(self, t0: float, seconds: float, with_clock: bool = True) -> None:
        """Publish from sim time ``t0`` for ``seconds`` (of wall time, 10 ms steps)."""
        from formation_keeper.nodes import conversions as conv
        for k in range(int(seconds * 100)):
            t = t0 + 0.01 * k
            if with_clock:
                self.clock.publish(conv.clock_message(t))
            if k % 2 == 0:
                for pub, y in zip(self.pubs, self.ranges):
                    pub.publish(conv.range_message(y, t, 'base_link', 0.05, 200.0, 0.0))
            # Always the same timeout: rclpy restarts its ready-list when it changes, and
            # then the first ready subscription starves the others.
            for _ in range(4):
                self.executor.spin_once(timeout_sec=0.002)

    def close(self) -> None:
        """Shut the executor down and destroy both nodes."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.target.destroy_node()
