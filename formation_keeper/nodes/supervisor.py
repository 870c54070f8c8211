"""
The ``supervisor`` node: the range-only formation keeper on agent 0, thin over the core.

Topics (relative names, so ``-r __ns:=/agent0`` and remaps integrate it with another stack):

* subscribes ``range/<neighbor>`` (``sensor_msgs/Range``, sensor-data QoS), one per name in
  ``neighbor_names``, and ``odom`` (``nav_msgs/Odometry``, sensor-data QoS, which also matches
  reliable publishers) when the base needs it (``velocity_source: odom``, or a unicycle with
  ``heading_source: odom``): its pose's yaw and its twist in the child frame (REP 105);
* publishes ``cmd_vel`` (``geometry_msgs/Twist``, or ``TwistStamped`` with
  ``use_stamped_cmd_vel``; reliable) every control tick: ``linear.x`` and ``linear.y`` for a
  holonomic base, ``linear.x`` and ``angular.z`` for a unicycle, every other field 0;
  ``~/state`` (labelled ``std_msgs/Float64MultiArray``, see
  :mod:`formation_keeper.nodes.conversions`) at ``state_rate`` and at every change of status,
  ``~/inputs`` (the input log, in batches of ``inputs_period``) and
  ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``) every ``diagnostics_period``.

Time: the node's clock (``use_sim_time`` works). A range's sample time is the clock at receipt,
not its header stamp: the stamps of another machine's clock cannot be trusted to agree with
ours, and the hold semantics of the core only needs the order of arrival. Stamps more than
:data:`FUTURE_STAMP_TOLERANCE` ahead of the clock are counted per link (a clock problem worth
seeing in ``/diagnostics``) and the sample is still used. The control loop ticks on a timer of
the node's clock at ``control_rate`` and, with ``tick_on_range``, at each range's arrival
(:mod:`formation_keeper.nodes.ticks`; the loop's messages are serialized by
:mod:`formation_keeper.nodes.wire`); the watchdog (stale links -> zero command, integrators
frozen) and the reset on time going backwards are the core's.

Run-time control (docs/algorithm.md Sec. 9.10): the services ``~/enable``
(``std_srvs/SetBool``: false stops the robot at once, integrators frozen, status ``disabled``;
true resumes as after a stale spell) and ``~/reset`` (``std_srvs/Trigger``: start from scratch),
and a new shape while running (``desired_distances``, ``nominal_neighbor_positions`` set as
parameters). A new shape is validated in the parameter callback as at start-up (the values and
the geometry: microseconds), so a refused change gets the start-up error as its reason; its P
is built on a worker thread, never in the executor, and the shape is applied at the first tick
after it is ready (the next one: P takes 0.3-2 ms). Should P itself refuse the shape (a cover
that would touch singular matrices), the parameters are set back and the error logged. Each
change goes into the input log at its place among the samples, so ``replay`` reproduces it.
:class:`SupervisorBehaviour` is all of it, shared with the lifecycle node
(:mod:`formation_keeper.nodes.supervisor_lifecycle`).
"""

from __future__ import annotations

from array import array
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
import functools
import math
import multiprocessing
from multiprocessing.connection import Connection
import os
import sys
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    qos_profile_sensor_data,
    QoSProfile,
    ReliabilityPolicy,
)
from sensor_msgs.msg import Range
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String
from std_srvs.srv import SetBool, Trigger
import yaml

from formation_keeper.core.config import (
    BOOL,
    DOUBLE,
    ParameterSpec,
    STRING,
    SUPERVISOR_PARAMETERS,
    SupervisorConfig,
)
from formation_keeper.core.design import parameter_set_for, shape_geometry
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.inputbatch import BATCH_LABEL, join_records
from formation_keeper.core.inputlog import ENABLE, encode_inputs, Event, RESET, RESHAPE
from formation_keeper.core.links import LinkStats
from formation_keeper.core.parameter_set import ParameterSet
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Status
from formation_keeper.nodes import conversions as conv
from formation_keeper.nodes.params import (
    declare_node_parameters,
    EXECUTOR_SPEC,
    EXECUTORS,
    run_node,
    spec_values,
)
from formation_keeper.nodes.ticks import RangeTicks, RateDecimator
from formation_keeper.nodes.timers import create_periodic_timer, PeriodicCallback
from formation_keeper.nodes.wire import Float64ArrayWire, RangeWire, TwistWire

NODE_NAME = 'supervisor'
DIAGNOSTIC_NAME = 'supervisor: formation keeping'
# A header stamp this far ahead of our clock (s) counts as "from the future".
FUTURE_STAMP_TOLERANCE = 0.1
# A link whose fraction of gated samples over one diagnostics period exceeds this is reported.
GATED_WARN_FRACTION = 0.2
# How long the final zero command may wait to be acknowledged by subscribers (s).
FINAL_COMMAND_TIMEOUT = 0.5
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# The input log must reach the recorder whole (replay reproduces commands from it).
# Transient local with a deep history, so that a recorder joining a minute late still gets the
# log from tick 0 (3000 messages: five minutes of batches of inputs_period = 0.1 s).
INPUTS_QOS = QoSProfile(depth=3000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The parameters, latched for late subscribers such as a recorder started later.
CONFIG_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Parameters of the node only (the core's are SUPERVISOR_PARAMETERS).
SUPERVISOR_NODE_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec('use_stamped_cmd_vel', BOOL, False, '',
                  'Publish geometry_msgs/TwistStamped on cmd_vel instead of Twist (Nav2 on '
                  'Jazzy takes Twist, on Kilted TwistStamped).'),
    ParameterSpec('frame_id', STRING, 'base_link', '',
                  "frame_id of TwistStamped commands: agent 0's own (command) frame."),
    ParameterSpec('diagnostics_period', DOUBLE, 1.0, 's',
                  'Period of the /diagnostics status.', 0.1, 60.0),
    ParameterSpec('dwell_time_check', BOOL, True, '',
                  'Compute the dwell-time bound of the parameter set at start-up (in a '
                  'low-priority background process, so a large cover does not delay the '
                  'control loop) and warn if dwell_time is below it.'),
    EXECUTOR_SPEC,
    ParameterSpec('tick_on_range', BOOL, True, '',
                  'Also tick as soon as a range arrives (not only on the control timer, which '
                  'then runs only after a control period without a tick): with error_hold '
                  'latest the command reflects a sample within about a callback instead of up '
                  'to a control period later (docs/algorithm.md Sec. 9.1).'),
    ParameterSpec('range_tick_delay', DOUBLE, 0.0005, 's',
                  'tick_on_range: the tick a range asks for runs this long after its arrival, '
                  'so that the ranges of a burst (a driver that sends every link at once) '
                  'share one tick and one command; 0 = at once.', 0.0, 1.0),
    ParameterSpec('min_tick_interval', DOUBLE, 0.002, 's',
                  "tick_on_range: a range's tick runs at least this long after the previous "
                  'tick (a bound on the tick rate); the ranges arriving meanwhile share it.',
                  0.0, 1.0),
    ParameterSpec('clock_quantum', DOUBLE, 2.0 ** -10, 's',
                  'The node reads its clock (tick and sample times) rounded down to a multiple '
                  'of this power of two, so that the steps between ticks are exact and repeat: '
                  'the core then finds their transitions in its cache (docs/algorithm.md '
                  'Sec. 9.3) instead of computing one at each range-triggered tick. 0 = exact '
                  'readings.', 0.0, 1.0),
    ParameterSpec('state_rate', DOUBLE, 50.0, 'Hz',
                  'Rate of ~/state (at most one per tick); a tick that changes the status '
                  'always publishes it. 0 = no ~/state. The input log ~/inputs keeps every '
                  'tick.', 0.0, 1000.0),
    ParameterSpec('inputs_period', DOUBLE, 0.1, 's',
                  'The input log ~/inputs gathers the records of the ticks of this long into one '
                  'message (replay reads each tick as before); 0 = one message per tick. The '
                  'last batch goes out on SIGINT/SIGTERM; a killed node loses at most this '
                  'much of the end of the log.', 0.0, 10.0),
)
ALL_PARAMETERS = SUPERVISOR_PARAMETERS + SUPERVISOR_NODE_PARAMETERS
# The parameters that may change while running: the shape (docs/algorithm.md Sec. 9.10).
SHAPE_PARAMETERS = tuple(spec.name for spec in SUPERVISOR_PARAMETERS if not spec.read_only)


def _dwell_bound_worker(config: SupervisorConfig, conn: Connection) -> None:
    """Child process: compute the dwell-time bound at the lowest priority and send it."""
    try:
        os.nice(19)
    except OSError:
        pass
    try:
        sup = Supervisor(config)
        conn.send(('ok', (sup.dwell_time_bound(), sup.dwell_time_bound(fine=True))))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, never fatal
        conn.send(('error', str(exc)))
    conn.close()


class SupervisorBehaviour:
    """
    What the supervisor node does, on a plain and on a lifecycle node alike (a mixin of Node).

    :meth:`_setup` builds the core from the parameter values and creates every topic, timer and
    service; :meth:`_teardown` destroys them again (a lifecycle node's cleanup).
    :attr:`_active` is the lifecycle's activation (always True for the plain node): the core
    runs enabled only while active and enabled by ``~/enable``.
    """

    # ---------------------------------------------------------------------------- set-up
    def _init_behaviour(self) -> None:
        """State that lives as long as the node (before any :meth:`_setup`)."""
        self.supervisor: Supervisor | None = None
        self._active = True
        self._requested_enabled = True
        self._entities: list[tuple[Any, Any]] = []
        # Shapes accepted, in order, each with the future of its P (built on a worker).
        self._shapes: deque[tuple[SupervisorConfig, Future[tuple[ParameterSet, float]]]] = \
            deque()
        self._shape_builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix='shape')
        self._shape_candidate: tuple[Any, SupervisorConfig] | None = None
        self._bound_conn: Connection | None = None
        self._bound_process: multiprocessing.process.BaseProcess | None = None
        self.add_on_set_parameters_callback(self._check_shape)
        self.add_post_set_parameters_callback(self._commit_shape)

    def _setup(self, values: dict[str, Any]) -> None:
        """Build the core from ``values`` (ConfigError names a bad one) and the interfaces."""
        self._core_values = spec_values(values, SUPERVISOR_PARAMETERS)
        self.config = SupervisorConfig.from_params(self._core_values)
        self.supervisor = Supervisor(self.config)
        self._shapes.clear()        # requests for an earlier configuration
        self.names = self.config.neighbor_names
        self.stamped = bool(values['use_stamped_cmd_vel'])
        self.frame_id = str(values['frame_id'])
        self._setup_fast_path(values)
        n = self.config.n
        self._future_stamps = [0] * n
        self._invalid_kinds: list[Counter[str]] = [Counter() for _ in range(n)]
        self._status = Status.WAITING
        self._status_since = self._now()
        self._command_faults = 0
        self._fault_in_period = False
        self._reset_in_period = False
        self._stale_in_period = False
        self._links_before = [LinkStats() for _ in range(n)]
        self._dwell_bound: float | None = None
        self._last_build_ms = math.nan
        self._entities = []

        def keep(kind: str, entity: Any) -> Any:
            self._entities.append((kind, entity))
            return entity

        self._cmd_pub = keep(*self._create_command_publisher(
            TwistStamped if self.stamped else Twist, 'cmd_vel', COMMAND_QOS))
        self._state_pub = keep('publisher', self.create_publisher(Float64MultiArray, '~/state',
                                                                  10))
        self._diag_pub = keep('publisher', self.create_publisher(DiagnosticArray, '/diagnostics',
                                                                 10))
        # What the core saw and did, tick by tick, for `formation-keeper replay`.
        self._inputs_pub = keep('publisher', self.create_publisher(
            Float64MultiArray, '~/inputs', INPUTS_QOS))
        self._samples: list[tuple[int, float, float, float]] = []
        self._variances: list[float] = []
        self._odometry: list[tuple[float, float, float, float, float]] = []
        self._events: list[Event] = []
        self._tick = 0
        self._config_pub = keep('publisher', self.create_publisher(String, '~/config',
                                                                   CONFIG_QOS))
        self._config_pub.publish(String(data=yaml.safe_dump(
            {k: list(v) if isinstance(v, (list, tuple)) else v
             for k, v in self._core_values.items()}, sort_keys=True)))
        for i, name in enumerate(self.names):
            keep('subscription', self.create_subscription(
                Range, f'range/{name}', functools.partial(self._on_range, i),
                qos_profile_sensor_data, raw=self._range_wire is not None))
        self._odom_sub = (keep('subscription', self.create_subscription(
            Odometry, 'odom', self._on_odom, qos_profile_sensor_data))
            if self.supervisor.drive.needs_odom else None)
        keep('service', self.create_service(SetBool, '~/enable', self._on_enable))
        keep('service', self.create_service(Trigger, '~/reset', self._on_reset))
        # Periodic timers drop a surplus call of the executor (nodes/timers.py); the counts
        # go to /diagnostics.
        self._timer_guards: list[PeriodicCallback] = []

        def periodic(period: float, callback: Callable[[], None],
                     clock: Clock | None = None) -> Any:
            timer, guard = create_periodic_timer(self, period, callback, clock)
            self._timer_guards.append(guard)
            return keep('timer', timer)

        self._control_timer = periodic(1.0 / self.config.control_rate, self._on_tick)
        # tick_on_range: the tick of a range that arrives within min_tick_interval of the last
        # one (a one-shot timer, armed when needed).
        self._deferred_timer = keep('timer', self.create_timer(
            1.0, self._on_deferred_tick, clock=Clock(clock_type=ClockType.STEADY_TIME)))
        self._deferred_timer.cancel()
        # The control timer runs on the node clock, which stops when /clock stops (sim time).
        # A steady-clock watchdog then commands zero and reports, as for a stale link.
        self._last_tick_wall = time.monotonic()
        self._clock_stalled = False
        self._stall_reported = 0.0
        periodic(self._watchdog_period(), self._on_watchdog,
                 Clock(clock_type=ClockType.STEADY_TIME))
        periodic(float(values['diagnostics_period']), self._on_diagnostics)
        self._dwell_time_check = bool(values['dwell_time_check'])
        self._sync_enabled()
        self._log_summary()
        if self._dwell_time_check:
            self._start_dwell_bound()

    def _create_command_publisher(self, msg_type: Any, topic: str,
                                  qos: QoSProfile) -> tuple[str, Any]:
        """The ``cmd_vel`` publisher as ``(kind, publisher)`` (a lifecycle node's is managed)."""
        return 'publisher', self.create_publisher(msg_type, topic, qos)

    def _teardown(self) -> None:
        """Destroy what :meth:`_setup` created; the core goes with it."""
        self._stop_dwell_bound()
        self._flush_inputs()        # the input log's last batch, before its publisher goes
        destroy = {'publisher': self.destroy_publisher,
                   'lifecycle_publisher': self.destroy_lifecycle_publisher
                   if hasattr(self, 'destroy_lifecycle_publisher') else None,
                   'subscription': self.destroy_subscription,
                   'service': self.destroy_service, 'timer': self.destroy_timer}
        for kind, entity in reversed(self._entities):
            destroy[kind](entity)
        self._entities = []
        self.supervisor = None

    # -------------------------------------------------------------------------- helpers
    def _now(self) -> float:
        t = self.get_clock().now().nanoseconds * 1e-9
        quantum = self._clock_quantum
        return math.floor(t / quantum) * quantum if quantum else t

    def _setup_fast_path(self, values: dict[str, Any]) -> None:
        """
        The tick triggers (:mod:`~formation_keeper.nodes.ticks`) and the serialized messages
        of the loop (:mod:`~formation_keeper.nodes.wire`), each used only if it checks out.
        """
        if values['executor'] not in EXECUTORS:
            raise ConfigError('executor', f'{values["executor"]!r} is not one of '
                              + ', '.join(EXECUTORS))
        self._tick_on_range = bool(values['tick_on_range'])
        self._clock_quantum = float(values['clock_quantum'])
        self._range_ticks = RangeTicks(float(values['min_tick_interval']),
                                       float(values['range_tick_delay']))
        self._state_ticks = RateDecimator(float(values['state_rate']))
        self._inputs_period = float(values['inputs_period'])
        self._inputs_batch: list[list[float]] = []
        self._batch_start = 0.0
        self._last_tick_t = -math.inf
        range_wire = RangeWire()
        self._range_wire = range_wire if range_wire.verified() else None
        cmd_wire = TwistWire(self.stamped, self.frame_id)
        self._cmd_wire = cmd_wire if cmd_wire.verified() else None
        self._state_layout = conv.state_layout(self.names, self.supervisor.n_e)
        wires = (Float64ArrayWire(self._state_layout), Float64ArrayWire())
        self._state_wire, self._inputs_wire = (w if w.verified() else None for w in wires)

    def _watchdog_period(self) -> float:
        """
        Period of the steady-clock watchdog: the control period on sim time, whose clock can
        stop; on the system clock (which cannot) a quarter of stale_timeout, so that it costs
        next to nothing and still notices within 1.25 stale_timeout.
        """
        period = 1.0 / self.config.control_rate
        if self.get_parameter('use_sim_time').value:
            return period
        return max(period, 0.25 * self.config.stale_timeout)

    def _log_summary(self) -> None:
        cfg = self.config
        pset = self.supervisor.pset
        balls = 'unconstrained' if pset.unconstrained else f'{len(pset.balls)} balls'
        topic = self._cmd_pub.topic_name
        kind = 'TwistStamped' if self.stamped else 'Twist'
        base = f'{cfg.base_type} base'
        if cfg.base_type == 'unicycle':
            base += f' (heading from {cfg.heading_source})'
        base += f', estimator driven by the {cfg.velocity_source}'
        if self._odom_sub is not None:
            base += f' ({self._odom_sub.topic_name})'
        self.get_logger().info(
            f'{cfg.n} neighbours ({", ".join(self.names)}), parameter set P: {balls} '
            f'({cfg.parameter_set}), control {cfg.control_rate:g} Hz, dwell_time '
            f'{cfg.dwell_time:g} s, max_speed {cfg.max_speed:g} m/s, stale_timeout '
            f'{cfg.stale_timeout:g} s; {base}; {kind} on {topic}')

    def _start_dwell_bound(self) -> None:
        """Compute the dwell-time bound in a spawned, niced process (it takes seconds)."""
        try:
            ctx = multiprocessing.get_context('spawn')
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_dwell_bound_worker, args=(self.config, child),
                               name='dwell_time_bound', daemon=True)
            proc.start()
            child.close()
        except Exception as exc:  # noqa: BLE001 - diagnostics only
            self.get_logger().warning(f'dwell-time bound not computed: {exc}')
            return
        self._bound_conn, self._bound_process = parent, proc
        self.get_logger().info('dwell-time bound: computing in the background')

    def _poll_dwell_bound(self) -> None:
        conn = self._bound_conn
        if conn is None or not conn.poll():
            return
        try:
            kind, value = conn.recv()
        except (EOFError, OSError):
            kind, value = 'error', 'the background process died'
        self._stop_dwell_bound()
        if kind != 'ok':
            self.get_logger().warning(f'dwell-time bound not computed: {value}')
            return
        bound, fine = (float(v) for v in value)
        self._dwell_bound = bound
        tau = self.config.dwell_time
        if not math.isnan(fine):
            self.get_logger().info(f'fine mode: dwell-time bound {fine:.3g} s for its constants '
                                   f'(dwell_time {tau:g} s; the bound is conservative)')
        if not math.isfinite(bound):
            self.get_logger().warning(
                f'no finite dwell-time bound for this parameter set (dwell_time {tau:g} s): '
                'the guarantee of the paper does not apply')
        elif tau < bound:
            self.get_logger().warning(
                f'dwell_time {tau:g} s is below the dwell-time bound {bound:.3g} s of this '
                'parameter set; the bound is conservative, so this is allowed, but the '
                'guarantee of the paper needs dwell_time >= the bound')
        else:
            self.get_logger().info(f'dwell_time {tau:g} s meets the dwell-time bound '
                                   f'{bound:.3g} s')

    def _stop_dwell_bound(self) -> None:
        if self._bound_conn is not None:
            self._bound_conn.close()
            self._bound_conn = None
        proc = self._bound_process
        if proc is not None:
            if proc.is_alive():
                proc.terminate()
            proc.join(timeout=1.0)
            self._bound_process = None

    # ------------------------------------------------------------------------ callbacks
    def _on_range(self, link: int, msg: Range | bytes) -> None:
        # The events executor may still deliver what a destroyed subscription or timer had
        # queued when a lifecycle clean-up tore the set-up down: such a call does nothing.
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        t = self._now()
        sample = (self._range_wire.sample(msg) if isinstance(msg, bytes) and self._range_wire
                  else conv.range_sample(msg))
        if sample.stamp > t + FUTURE_STAMP_TOLERANCE:
            self._future_stamps[link] += 1
        if not sample.valid:
            self._invalid_kinds[link][sample.flag] += 1
        # Flagged samples go in as NaN: the core counts them as invalid. The header stamp lets
        # the core refuse duplicates and late resends (receipt time cannot tell them apart).
        # The variance goes in as received; the core counts a bad one and ignores it.
        self.supervisor.add_range(link, t, sample.value, sample.stamp, sample.variance)
        self._samples.append((link, t, sample.value, sample.stamp))
        self._variances.append(sample.variance)
        if self._tick_on_range:
            wait = self._range_ticks.on_range(time.monotonic())
            if wait == 0.0:
                self._control_tick(t, from_range=True)
            elif wait is not None:
                self._deferred_timer.timer_period_ns = max(int(wait * 1e9), 1)
                self._deferred_timer.reset()

    def _on_odom(self, msg: Odometry) -> None:
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        t = self._now()
        yaw, vx, vy, wz = conv.odometry_sample(msg)
        # Non-finite values are refused and counted by the core (the drive's counters).
        self.supervisor.add_odometry(t, yaw, vx, vy, wz)
        self._odometry.append((t, yaw, vx, vy, wz))

    def _on_watchdog(self) -> None:
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        silent = time.monotonic() - self._last_tick_wall
        if silent <= self.config.stale_timeout:
            return
        # On sim time the node clock stops with /clock; on the system clock the timers cannot
        # stop, so a silence that long means the process did not get the CPU (or was blocked).
        sim_time = bool(self.get_parameter('use_sim_time').value)
        if not self._clock_stalled:
            self._clock_stalled = True
            self.get_logger().warning(
                f'no control tick for {silent:.2f} s: '
                + ('the node clock has stopped (is /clock still published?)' if sim_time else
                   'the process was starved of CPU or blocked (is the machine overloaded?)')
                + '; commanding zero')
        self._publish_command((0.0, 0.0, 0.0), self._now())
        now = time.monotonic()
        if now - self._stall_reported >= 1.0:
            self._stall_reported = now
            status = conv.diagnostic_status(
                DIAGNOSTIC_NAME, self.get_fully_qualified_name(), DiagnosticStatus.STALE,
                (f'node clock stopped for {silent:.1f} s' if sim_time else
                 f'no control tick for {silent:.1f} s (CPU starved?)') + ': commanding zero',
                [])
            msg = DiagnosticArray(status=[status])
            msg.header.stamp = conv.seconds_to_time(self._now())
            self._diag_pub.publish(msg)

    def _on_tick(self) -> None:
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        self._control_tick(self._now())

    def _on_deferred_tick(self) -> None:
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        self._deferred_timer.cancel()
        if not self._control_tick(self._now(), from_range=True):
            self._range_ticks.pending = False

    def _control_tick(self, t: float, from_range: bool = False) -> bool:
        """
        One control tick at ``t`` (node clock); False if it did not run: a range's tick when
        the node clock has not moved since the last tick (sim time stopped, or coarser than
        the ranges), whose samples the next tick takes in.
        """
        if from_range and t == self._last_tick_t:
            return False
        self._last_tick_t = t
        self._last_tick_wall = now = time.monotonic()
        self._range_ticks.ticked(now)
        if from_range:
            self._control_timer.reset()     # the timer runs after a period without ticks
        if self._clock_stalled:
            self._clock_stalled = False
            self.get_logger().info('node clock running again: control resumes')
        self._apply_shapes()
        cmd = self.supervisor.update(t)
        twist = cmd.base_twist()
        if not all(math.isfinite(v) for v in twist):
            twist = (0.0, 0.0, 0.0)
            self._command_faults += 1
            self._fault_in_period = True
            self.get_logger().error('non-finite command replaced by zero',
                                    throttle_duration_sec=1.0)
        self._publish_command(twist, t)
        self._log_inputs(t, encode_inputs(t, self._tick, cmd.velocity, cmd.status,
                                          self._samples, self._odometry, self._variances,
                                          self._events))
        self._samples.clear()
        self._variances.clear()
        self._odometry.clear()
        self._events.clear()
        self._tick += 1
        changed = cmd.status != self._status
        self._log_transition(cmd.status, t)
        if cmd.switched:
            self.get_logger().debug(
                f'switch {self.supervisor.logic.switches}: G_hat = '
                f'{np.array2string(self.supervisor.g_hat, precision=4)}')
        if self._state_ticks.due(t) or (changed and self._state_ticks.enabled):
            self._publish_array(self._state_pub, self._state_wire, self._state_layout,
                                conv.state_vector(self.supervisor.snapshot(t)))
        return True

    def _log_inputs(self, t: float, record: list[float]) -> None:
        """One tick's input-log record: into the batch, sent once inputs_period is over."""
        if self._inputs_period <= 0.0:
            self._publish_array(self._inputs_pub, self._inputs_wire, None, record)
            return
        batch = self._inputs_batch
        if not batch:
            self._batch_start = t
        batch.append(record)
        if not self._batch_start <= t < self._batch_start + self._inputs_period:
            self._flush_inputs()

    def _flush_inputs(self) -> None:
        """Publish the batch of input-log records (:mod:`formation_keeper.core.inputbatch`)."""
        batch = getattr(self, '_inputs_batch', None)      # None before a first set-up
        if not batch:
            return
        data = array('d', join_records(batch))
        self._inputs_pub.publish(Float64MultiArray(layout=MultiArrayLayout(dim=[
            MultiArrayDimension(label=BATCH_LABEL, size=len(batch), stride=len(data))]),
            data=data))
        batch.clear()

    def _publish_array(self, pub: Any, wire: Float64ArrayWire | None,
                       layout: MultiArrayLayout | None, data: Any) -> None:
        """Publish a ``Float64MultiArray`` of ``data``: serialized if the wire checks out."""
        if wire is not None:
            pub.publish(wire.encode(data))
        else:
            pub.publish(Float64MultiArray(layout=layout or MultiArrayLayout(),
                                          data=[float(v) for v in data]))

    def _publish_command(self, twist: tuple[float, float, float], t: float) -> None:
        if self._cmd_wire is not None:
            self._cmd_pub.publish(self._cmd_wire.encode(twist, t))
        elif self.stamped:
            self._cmd_pub.publish(conv.base_twist_to_twist_stamped(twist, t, self.frame_id))
        else:
            self._cmd_pub.publish(conv.base_twist_to_twist(twist))

    def _log_transition(self, status: str, t: float) -> None:
        previous = self._status
        if status == previous:
            return
        log = self.get_logger()
        if status == Status.TIME_RESET:
            self._reset_in_period = True
            log.warning(f'time went backwards (now {t:.3f} s): supervisor state reset '
                        f'(reset {self.supervisor.time_resets})')
        elif status == Status.STALE:
            self._stale_in_period = True
            snap = self.supervisor.snapshot(t)
            timeout = self.config.stale_timeout
            stale = [f'{n} ({age:.2f} s)' for n, age in zip(self.names, snap.link_ages)
                     if not age <= timeout]
            if stale:
                log.warning(f'no range for more than {timeout:g} s from '
                            f'{", ".join(stale)}: commanding zero, integrators frozen')
            if not snap.odom_age <= timeout and not math.isnan(snap.odom_age):
                log.warning(f'no odom for more than {timeout:g} s '
                            f'({snap.odom_age:.2f} s): commanding zero, integrators frozen')
        elif status == Status.DISABLED:
            log.info(f'disabled by {self._disabled_by()}: commanding zero, integrators frozen')
        elif status == Status.OK and previous in (Status.STALE, Status.DISABLED):
            what = 'all links delivering again' if previous == Status.STALE else 'enabled'
            log.info(f'{what} after {t - self._status_since:.2f} s: resuming')
        elif status == Status.OK:
            log.info('all links delivering: control running')
        elif status == Status.WAITING and previous == Status.TIME_RESET:
            log.info('waiting for every link to deliver after the reset')
        self._status = status
        self._status_since = t

    def _disabled_by(self) -> str:
        return 'request (~/enable)' if self._active else 'the lifecycle (inactive)'

    def _node_diagnostics(self) -> dict[str, str]:
        """Key/values the kind of node adds to /diagnostics (a lifecycle node: its state)."""
        return {}

    def _on_diagnostics(self) -> None:
        if self.supervisor is None:     # an entity of a cleaned-up set-up, called late
            return
        self._poll_dwell_bound()
        t = self._now()
        state = self.supervisor.snapshot(t)
        gated = conv.gated_fractions(state.links, self._links_before)
        self._links_before = list(state.links)
        level, message = conv.supervisor_level(
            state, self.names, self.config.stale_timeout, gated, GATED_WARN_FRACTION,
            self._reset_in_period, self._fault_in_period,
            self._stale_in_period and state.status != Status.STALE, self._disabled_by())
        self._stale_in_period = False
        self._reset_in_period = False
        self._fault_in_period = False
        extra = {'time resets': str(self.supervisor.time_resets),
                 'surplus timer calls dropped': str(sum(g.surplus for g in self._timer_guards)),
                 'non-finite commands': str(self._command_faults),
                 'dwell time [s]': f'{self.config.dwell_time:g}',
                 'dwell-time bound [s]': ('not computed' if self._dwell_bound is None
                                          else f'{self._dwell_bound:.4g}'),
                 'desired distances [m]': ', '.join(f'{d:g}'
                                                    for d in self.config.desired_distances),
                 'last P build [ms]': f'{self._last_build_ms:.3g}',
                 **self._node_diagnostics()}
        drive = self.supervisor.drive
        if drive.needs_odom:
            extra['odom received'] = str(drive.received)
            extra['odom invalid'] = str(drive.invalid)
            extra['odom out of order'] = str(drive.out_of_order)
        for name, future, kinds in zip(self.names, self._future_stamps, self._invalid_kinds):
            extra[f'{name} future stamps'] = str(future)
            extra[f'{name} invalid kinds'] = ', '.join(
                f'{k}: {v}' for k, v in sorted(kinds.items())) or 'none'
        values = conv.diagnostic_values(state, self.names, extra)
        status = conv.diagnostic_status(DIAGNOSTIC_NAME, self.get_fully_qualified_name(),
                                        level, message, values)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = conv.seconds_to_time(t)
        self._diag_pub.publish(msg)

    # ----------------------------------------------------------------- run-time control
    def _event(self, kind: str, args: tuple[float, ...] = ()) -> None:
        """Log a run-time change at its place among this tick's samples (for replay)."""
        self._events.append(Event(kind, len(self._samples), len(self._odometry), args))

    def _sync_enabled(self) -> None:
        """Enable the core while active and enabled by ``~/enable``; log a change."""
        enabled = self._active and self._requested_enabled
        if self.supervisor is not None and enabled != self.supervisor.enabled:
            self.supervisor.set_enabled(enabled)
            self._event(ENABLE, (1.0 if enabled else 0.0,))
            if not enabled:
                self._publish_command((0.0, 0.0, 0.0), self._now())    # at once

    def _on_enable(self, request: SetBool.Request,
                   response: SetBool.Response) -> SetBool.Response:
        """``~/enable``: false stops the robot (zero, integrators frozen); true resumes."""
        self._requested_enabled = bool(request.data)
        self._sync_enabled()
        response.success = True
        if not request.data:
            response.message = 'disabled: commanding zero, integrators frozen'
        elif self._active:
            response.message = 'enabled: control runs (resumed as after a stale spell)'
        else:
            response.message = 'enabled, but the node is inactive: control starts on activate'
        return response

    def _on_reset(self, request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        """``~/reset``: start from scratch (every state to its initial value, counters kept)."""
        if self.supervisor is None:
            response.success = False
            response.message = 'not configured: nothing to reset'
            return response
        self.supervisor.restart()
        self._event(RESET)
        self._publish_command((0.0, 0.0, 0.0), self._now())
        self.get_logger().info(f'reset by request ({self.supervisor.restarts}): waiting for '
                               'every link to deliver')
        response.success = True
        response.message = ('state reset: waiting for every link to deliver'
                            + ('' if self.supervisor.enabled else ' (still disabled)'))
        return response

    def _shapes_live(self) -> bool:
        """Whether a change of the shape is a reshaping (not a value for a later configure)."""
        return self.supervisor is not None

    def _check_shape(self, parameters: list[Parameter]) -> SetParametersResult:
        """
        On-set callback: validate a new shape as at start-up (the values and the geometry).

        A refused change gets the start-up error as its reason. The checks take microseconds;
        the P of an accepted shape is built on the worker (:meth:`_commit_shape`).
        """
        changed = {p.name: list(p.value) for p in parameters if p.name in SHAPE_PARAMETERS}
        if not changed or not self._shapes_live():
            return SetParametersResult(successful=True)
        try:
            config = SupervisorConfig.from_params({**self._core_values, **changed})
            shape_geometry(config)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._shape_candidate = (_shape_key(parameters), config)
        return SetParametersResult(successful=True)

    def _commit_shape(self, parameters: list[Parameter]) -> None:
        """Post-set callback: the shape is accepted; build its P on the worker."""
        candidate = self._shape_candidate
        self._shape_candidate = None
        if candidate is None or candidate[0] != _shape_key(parameters):
            return
        config = candidate[1]
        self._core_values = {**self._core_values,
                             **{p.name: list(p.value) for p in parameters
                                if p.name in SHAPE_PARAMETERS}}
        in_use = self._shapes[-1][0] if self._shapes else self.config
        if config != in_use:        # not the shape in use set back after a failure
            self._shapes.append((config, self._shape_builder.submit(_build_shape, config)))

    def _apply_shapes(self) -> None:
        """At a tick: take the shapes whose P is ready, in order (Sec. 9.10)."""
        while self._shapes and self._shapes[0][1].done():
            config, future = self._shapes.popleft()
            try:
                pset, build_ms = future.result()
            except Exception as exc:  # noqa: BLE001 - a ConfigError of the cover, or a bug
                self.get_logger().error(f'new shape refused while building its P: {exc}')
                if not self._shapes:
                    self._set_shape_back()
                continue
            self.supervisor.reshape(config, pset)
            self.config = config
            self._last_build_ms = build_ms
            flat = [v for xy in config.nominal_neighbor_positions for v in xy]
            self._event(RESHAPE, (*config.desired_distances, *flat))
            self.get_logger().info(
                f'new shape {self.supervisor.reshapes}: desired_distances '
                f'[{", ".join(f"{d:g}" for d in config.desired_distances)}] m; P rebuilt in '
                f'{build_ms:.2f} ms ({len(pset.balls)} balls); moving to the new place')
            if self._dwell_time_check:
                self._stop_dwell_bound()
                self._dwell_bound = None
                self._start_dwell_bound()

    def _set_shape_back(self) -> None:
        """Set the shape parameters back to the shape in use (its P refused the new one)."""
        cfg = self.config
        flat = [v for xy in cfg.nominal_neighbor_positions for v in xy]
        self.set_parameters_atomically([
            Parameter('desired_distances', value=list(cfg.desired_distances)),
            Parameter('nominal_neighbor_positions', value=flat)])
        self.get_logger().warning('desired_distances and nominal_neighbor_positions set back '
                                  'to the shape in use')

    # ------------------------------------------------------------------------- shutdown
    def stop(self) -> None:
        """Publish a final zero command (the robot must not keep the last one)."""
        if self.supervisor is None:
            return
        self._publish_command((0.0, 0.0, 0.0), self._now())
        self._flush_inputs()
        timeout = Duration(nanoseconds=int(FINAL_COMMAND_TIMEOUT * 1e9))
        self._cmd_pub.wait_for_all_acked(timeout)
        self._inputs_pub.wait_for_all_acked(timeout)

    def destroy_node(self) -> None:
        """Stop the background work (dwell-time bound, shapes), then destroy the node."""
        self._stop_dwell_bound()
        self._shape_builder.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()


def _build_shape(config: SupervisorConfig) -> tuple[ParameterSet, float]:
    """On the worker: P of ``config`` and how long it took (ms)."""
    start = time.perf_counter()
    pset = parameter_set_for(config)
    return pset, 1e3 * (time.perf_counter() - start)


def _shape_key(parameters: list[Parameter]) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """The shape values a set-parameters request carries, as a comparable key."""
    return tuple(sorted((p.name, tuple(p.value)) for p in parameters
                        if p.name in SHAPE_PARAMETERS))


class SupervisorNode(SupervisorBehaviour, Node):
    """ROS adapter of :class:`formation_keeper.core.supervisor.Supervisor`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_node_parameters(self, ALL_PARAMETERS)
        self._init_behaviour()
        self._setup(values)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run formation_keeper supervisor``."""
    return run_node(SupervisorNode, NODE_NAME, args, before_destroy=SupervisorNode.stop)


if __name__ == '__main__':
    sys.exit(main())
