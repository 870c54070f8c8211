"""
The ``supervisor_lifecycle`` node: the supervisor as a managed node (``rclpy.lifecycle``).

Same topics, services, parameters and behaviour as :mod:`formation_keeper.nodes.supervisor`
(it is the same :class:`~formation_keeper.nodes.supervisor.SupervisorBehaviour`), driven by a
lifecycle manager through ``~/change_state`` and ``~/get_state``:

* **unconfigured** (start): parameters declared, nothing else. They may all be set now; a
  value rclpy rejects (type, range) still stops the process at start, as for the plain node.
* **configure**: the parameters are validated and P is built (the plain node's start-up). A
  bad parameter fails the transition, the error naming it in the log, and the node stays
  unconfigured: set it right and configure again.
* **inactive**: topics, timers and services exist; the core takes in ranges and ticks, but
  disabled (status ``disabled``, by the lifecycle): ``cmd_vel`` (a lifecycle publisher) is
  silent, ``~/state``, ``~/inputs`` and ``/diagnostics`` go on.
* **activate**: control runs (if ``~/enable`` has not disabled it), resumed as after a stale
  spell when it was active before.
* **deactivate**: one zero command, then silence; the estimator is kept (frozen).
* **cleanup**: everything is destroyed, the core with it (back to unconfigured).
* **shutdown**: a zero command if active, then the same (finalized).

While configured, the parameters the core is built from are refused (set them after a
cleanup); the shape (``desired_distances``, ``nominal_neighbor_positions``) may change at any
time, as for the plain node.

Why a separate executable and not a ``lifecycle: true`` parameter: a node's kind is fixed when
it is created (a ``LifecycleNode`` has the lifecycle services and publishers from its
constructor on), while its parameters are only known once it exists; and a lifecycle manager
(``nav2_lifecycle_manager``) expects a managed node to always be one. ROS 2 stacks therefore
ship managed nodes as their own node classes and executables, as Nav2 does for its servers.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile

from formation_keeper.core.errors import ConfigError
from formation_keeper.nodes.params import (
    declare_parameters,
    parameter_values,
    refuse_read_only,
    run_node,
    unknown_overrides,
)
from formation_keeper.nodes.supervisor import ALL_PARAMETERS, NODE_NAME, SupervisorBehaviour

# What a refused change of a start-up parameter says while configured.
CONFIGURED_REASON = ('cannot change while the supervisor is configured (inactive or active): '
                     'it is built from it at configure; deactivate, clean up, set it and '
                     'configure again')


class SupervisorLifecycleNode(SupervisorBehaviour, LifecycleNode):
    """The supervisor as a managed node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # Writable while unconfigured: the read-only flags are enforced while configured.
        declare_parameters(self, [dataclasses.replace(spec, read_only=False)
                                  for spec in ALL_PARAMETERS])
        for name in unknown_overrides(self, ALL_PARAMETERS):
            self.get_logger().warning(f'ignoring unknown parameter {name!r}')
        self._init_behaviour()
        self._active = False
        self.add_on_set_parameters_callback(refuse_read_only(
            ALL_PARAMETERS, lambda: self.supervisor is not None, CONFIGURED_REASON))

    def _create_command_publisher(self, msg_type: Any, topic: str,
                                  qos: QoSProfile) -> tuple[str, Any]:
        """``cmd_vel`` as a lifecycle publisher: silent unless active."""
        return 'lifecycle_publisher', self.create_lifecycle_publisher(msg_type, topic, qos)

    def _node_diagnostics(self) -> dict[str, str]:
        return {'lifecycle state': 'active' if self._active else 'inactive'}

    # ------------------------------------------------------------------------ transitions
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate the parameters and build the core and its interfaces (inactive)."""
        try:
            self._setup(parameter_values(self, ALL_PARAMETERS))
        except ConfigError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            if self._entities:
                self._teardown()
            self.supervisor = None
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info('configured: inactive (cmd_vel silent) until activated')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Control runs: the command publisher and the core are enabled."""
        result = super().on_activate(state)
        self._active = True
        self._sync_enabled()
        self.get_logger().info('activated: control runs')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A zero command (sent while the publisher is still active); estimator kept."""
        self._active = False
        self._sync_enabled()
        self._publish_command((0.0, 0.0, 0.0), self._now())
        self.get_logger().info('deactivated: zero command, estimator kept')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy the core and its interfaces (unconfigured)."""
        self._teardown()
        self.get_logger().info('cleaned up: unconfigured')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A zero command if active, then as cleanup (finalized)."""
        if self.supervisor is not None:
            if self._active:
                self.on_deactivate(state)
            self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """After a failed transition: drop everything (back to unconfigured)."""
        self._active = False
        if self.supervisor is not None:
            self._teardown()
        return TransitionCallbackReturn.SUCCESS


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run formation_keeper supervisor_lifecycle``."""
    return run_node(SupervisorLifecycleNode, NODE_NAME, args,
                    before_destroy=SupervisorLifecycleNode.stop)


if __name__ == '__main__':
    sys.exit(main())
