"""Helpers shared by the tests that start ROS processes or spin rclpy nodes."""

from __future__ import annotations

import os
from pathlib import Path
import sys
import time
from typing import Any, Callable, Iterator

REPO = Path(__file__).resolve().parents[1]


def pick_test_domain(env_var: str, candidates: tuple[int, ...]) -> int:
    """The test module's ROS domain: ``$env_var``, else the first unused of ``candidates``."""
    if os.environ.get(env_var):
        return int(os.environ[env_var])
    try:
        from formation_keeper.launcher import pick_domain_from
    except ImportError:
        return candidates[0]
    return pick_domain_from(candidates)


def node_environment(domain: int) -> dict[str, str]:
    """Environment of a child node: its domain, localhost discovery, this repository first."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    return env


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
