"""
Node parameters from the core's tables, and the one way a node starts, fails and stops.

The core lists every user-facing parameter once as a :class:`ParameterSpec` (type, default,
unit, bounds, read-only flag). :func:`declare_parameters` turns each into a ROS 2 parameter
with a :class:`ParameterDescriptor` (description with the unit, ``FloatingPointRange`` or
``IntegerRange`` from the bounds, ``read_only``, static typing) and reads the values back into a
plain ``{name: value}`` dict for ``SupervisorConfig.from_params`` and friends. rclpy rejects an
out-of-range or wrongly typed ``-p``/``--params-file`` value inside ``declare_parameter``; both
are turned into the core's :class:`ConfigError` naming the parameter.

:func:`run_node` is every executable's ``main``: it builds the node, turns a
:class:`FormationKeeperError` into one error line and exit code 2 (no traceback), spins, and on
SIGINT/SIGTERM stops cleanly. It installs its own signal handlers instead of rclpy's, because
rclpy's shut the context down before the node could publish a last message (the supervisor's
final zero command). A node that declares the parameter ``executor`` (:data:`EXECUTOR_SPEC`)
spins in the executor it names (:func:`make_executor`), any other in a
``SingleThreadedExecutor``.
"""

from __future__ import annotations

import signal
import sys
from types import FrameType
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
import rclpy
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from formation_keeper.core.config import (
    BOOL,
    DOUBLE,
    DOUBLE_ARRAY,
    INTEGER,
    ParameterSpec,
    STRING,
    STRING_ARRAY,
)
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.entry import EXIT_USER_ERROR, run_entry

# Exit code of a node started with invalid parameters (as argparse uses for usage errors).
EXIT_BAD_PARAMETERS = EXIT_USER_ERROR
# Longest time the spin loop blocks before it looks at the stop flag (s): bounds how long a
# SIGINT/SIGTERM takes to be noticed when no timer or message wakes the executor.
SPIN_TIMEOUT = 0.1
# Parameters every rclpy node has or that rclpy itself interprets.
BUILTIN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})

ROS_TYPES: dict[str, Parameter.Type] = {
    DOUBLE: Parameter.Type.DOUBLE,
    INTEGER: Parameter.Type.INTEGER,
    BOOL: Parameter.Type.BOOL,
    STRING: Parameter.Type.STRING,
    DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
    STRING_ARRAY: Parameter.Type.STRING_ARRAY,
}
# How a type is named in an error message (with what to write instead of a common mistake).
TYPE_HINTS: dict[str, str] = {
    DOUBLE: 'a floating-point number (write 2.0, not 2)',
    INTEGER: 'an integer',
    BOOL: 'true or false',
    STRING: 'a string',
    DOUBLE_ARRAY: 'a flat list of floating-point numbers (write [1.0, 2.0], not [1, 2])',
    STRING_ARRAY: 'a list of strings',
}

NodeT = TypeVar('NodeT', bound=Node)

# The executors a node can spin in. rclpy's EventsExecutor (rclpy.experimental, in C++) takes a
# callback from an event queue instead of rebuilding a wait set in Python for each one: the
# supervisor at 50 Hz with three links at 47 Hz used 35-55 % less CPU in it than in the
# SingleThreadedExecutor (benchmarks/bench_latency.py, docs/benchmarks.md Sec. 3), hence the
# default of the nodes that offer the choice.
EVENTS = 'events'
SINGLE_THREADED = 'single_threaded'
EXECUTORS = (EVENTS, SINGLE_THREADED)
EXECUTOR_SPEC = ParameterSpec(
    'executor', STRING, EVENTS, '',
    "The executor the node spins in: events (rclpy's EventsExecutor from rclpy.experimental, "
    "in C++: less CPU per callback) or single_threaded (rclpy's SingleThreadedExecutor).")

# Threads the BLAS libraries of numpy and scipy may use in a node process. The nodes are
# single-threaded by design, and scipy's OpenBLAS thread pool costs ~12 ms per call of the
# supervisor's 6x6 matrix exponential on a 2-core machine, against ~0.01 ms on one thread
# (measured: benchmarks/bench_latency.py); with a new exponential each tick (the step length
# jitters) that alone filled the 20 ms control period.
# Names of OpenBLAS's thread setter in the builds numpy and scipy wheels bundle.


def describe(spec: ParameterSpec) -> ParameterDescriptor:
    """Return the ROS descriptor of ``spec``: description with unit, range, read-only, type."""
    text = spec.description
    if spec.unit:
        text = f'{text} Unit: {spec.unit}.'
    descriptor = ParameterDescriptor(description=text, read_only=spec.read_only,
                                     dynamic_typing=False, type=ROS_TYPES[spec.type].value)
    lo = spec.minimum
    hi = spec.maximum
    if spec.type == DOUBLE and (lo is not None or hi is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(lo) if lo is not None else -sys.float_info.max,
            to_value=float(hi) if hi is not None else sys.float_info.max, step=0.0)]
    elif spec.type == INTEGER and (lo is not None or hi is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=int(lo) if lo is not None else -2**63,
            to_value=int(hi) if hi is not None else 2**63 - 1, step=1)]
    return descriptor


def _typed_default(spec: ParameterSpec) -> Any:
    """The spec's default in the exact Python type rclpy infers the ROS type from."""
    if spec.type == DOUBLE:
        return float(spec.default)
    if spec.type == INTEGER:
        return int(spec.default)
    if spec.type == DOUBLE_ARRAY:
        return [float(v) for v in spec.default]
    if spec.type == STRING_ARRAY:
        return [str(v) for v in spec.default]
    return spec.default


def _bounds_text(spec: ParameterSpec) -> str:
    lo = '-inf' if spec.minimum is None else f'{spec.minimum:g}'
    hi = 'inf' if spec.maximum is None else f'{spec.maximum:g}'
    unit = f' {spec.unit}' if spec.unit else ''
    return f'[{lo}, {hi}]{unit}'


def _override_value(node: Node, name: str) -> Any:
    """The value a user gave for ``name`` (-p or --params-file), or None if unknown."""
    # rclpy keeps the overrides privately; only used to make an error message say the value.
    overrides = getattr(node, '_parameter_overrides', {})
    param = overrides.get(name)
    return None if param is None else param.value


def declare_parameters(node: Node, specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """
    Declare one ROS parameter per spec and return ``{name: value}``.

    Values come from ``-p`` and ``--params-file`` overrides, else the spec's default. An empty
    list (which rcl's YAML parser leaves untyped) reads as ``[]``. Raises :class:`ConfigError`
    naming the parameter when rclpy rejects a value (out of range or of the wrong type).
    """
    values: dict[str, Any] = {}
    for spec in specs:
        ros_type = ROS_TYPES[spec.type]
        is_array = spec.type in (DOUBLE_ARRAY, STRING_ARRAY)
        # An empty default cannot carry a type: declare the type alone (statically typed).
        default: Any = ros_type if is_array and not spec.default else _typed_default(spec)
        try:
            param = node.declare_parameter(spec.name, default, describe(spec))
        except InvalidParameterValueException:
            given = _override_value(node, spec.name)
            raise ConfigError(spec.name, f'{given!r} is outside the allowed range '
                              f'{_bounds_text(spec)}') from None
        except InvalidParameterTypeException:
            given = _override_value(node, spec.name)
            raise ConfigError(spec.name, f'expected {TYPE_HINTS[spec.type]}, got '
                              f'{given!r}') from None
        values[spec.name] = _value_of(spec, param)
    return values


def _value_of(spec: ParameterSpec, param: Parameter) -> Any:
    """The plain value of a declared parameter (an untyped empty list reads as ``[]``)."""
    is_array = spec.type in (DOUBLE_ARRAY, STRING_ARRAY)
    if param.type_ == Parameter.Type.NOT_SET:
        return [] if is_array else spec.default
    return list(param.value) if is_array else param.value


def parameter_values(node: Node, specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """``{name: value}`` of parameters already declared (a lifecycle node's configure)."""
    return {spec.name: _value_of(spec, node.get_parameter_or(spec.name, Parameter(spec.name)))
            for spec in specs}


def unknown_overrides(node: Node, specs: Iterable[ParameterSpec]) -> list[str]:
    """Names given to ``node`` by -p/--params-file that it does not declare (likely typos)."""
    known = {s.name for s in specs} | BUILTIN_PARAMETERS
    overrides = getattr(node, '_parameter_overrides', {})
    return sorted(name for name in overrides
                  if name not in known and not name.startswith('qos_overrides.'))


READ_ONLY_REASON = ('is read-only: the node is built from it at start-up; restart the node '
                    'with the new value')


def refuse_read_only(specs: Sequence[ParameterSpec], locked: Callable[[], bool] = lambda: True,
                     reason: str = READ_ONLY_REASON
                     ) -> Callable[[list[Parameter]], SetParametersResult]:
    """
    Return an on-set-parameters callback that refuses changes to read-only parameters.

    A plain node declares them ``read_only``, and rclpy's descriptor check refuses them before
    any callback (its reason: 'Trying to set a read-only parameter: NAME.'); this callback says
    why, for the rare path where a descriptor is bypassed. A lifecycle node declares them
    writable and passes ``locked`` (whether they are in use: while configured) and its
    ``reason``. The parameters that may change while running (``read_only`` False) are
    validated by the node's own callback.
    """
    read_only = {s.name for s in specs if s.read_only}

    def callback(parameters: list[Parameter]) -> SetParametersResult:
        for param in parameters:
            if param.name in read_only and locked():
                return SetParametersResult(successful=False,
                                           reason=f'parameter {param.name!r} {reason}')
        return SetParametersResult(successful=True)

    return callback


def declare_node_parameters(node: Node, specs: Sequence[ParameterSpec]) -> dict[str, Any]:
    """
    What every node does with its spec table: declare it (:func:`declare_parameters`), warn
    about each override it does not know (:func:`unknown_overrides`), refuse changes to the
    read-only ones (:func:`refuse_read_only`). Returns ``{name: value}``.
    """
    values = declare_parameters(node, specs)
    for name in unknown_overrides(node, specs):
        node.get_logger().warning(f'ignoring unknown parameter {name!r}')
    node.add_on_set_parameters_callback(refuse_read_only(specs))
    return values


def spec_values(values: Mapping[str, Any], specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """The entries of ``values`` that ``specs`` name (e.g. the core's part of a node's dict)."""
    return {s.name: values[s.name] for s in specs if s.name in values}


def make_executor(kind: str, context: Context | None = None) -> Executor:
    """A new executor of ``kind`` (one of :data:`EXECUTORS`) on ``context``."""
    if kind == EVENTS:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == SINGLE_THREADED:
        return SingleThreadedExecutor(context=context)
    raise ConfigError(EXECUTOR_SPEC.name, f'{kind!r} is not one of ' + ', '.join(EXECUTORS))


def node_executor(node: Node) -> Executor:
    """The executor ``node`` asks for with its ``executor`` parameter (else single-threaded)."""
    if not node.has_parameter(EXECUTOR_SPEC.name):
        return SingleThreadedExecutor(context=node.context)
    return make_executor(str(node.get_parameter(EXECUTOR_SPEC.name).value), node.context)


def run_node(factory: Callable[[], NodeT], name: str, args: list[str] | None = None,
             before_destroy: Callable[[NodeT], None] | None = None) -> int:
    """
    Run one node until SIGINT/SIGTERM and return the process exit code.

    ``factory`` builds the node (after ``rclpy.init``); a :class:`FormationKeeperError` it
    raises is logged as one error line under ``name`` and gives :data:`EXIT_BAD_PARAMETERS`.
    ``before_destroy(node)`` runs while the context is still valid, so it may publish.
    The Jazzy pattern: ``KeyboardInterrupt`` and ``ExternalShutdownException`` end the spin,
    ``destroy_node`` and ``rclpy.try_shutdown`` run in ``finally``.
    """
    return run_entry(name, lambda: _run_node(factory, name, args, before_destroy))


def _run_node(factory: Callable[[], NodeT], name: str, args: list[str] | None,
              before_destroy: Callable[[NodeT], None] | None) -> int:
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl reports bad --ros-args this way
        print(f'[ERROR] [{name}]: cannot initialise ROS: {exc}', file=sys.stderr)
        return EXIT_BAD_PARAMETERS
    stop = {'signal': 0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop['signal'] = signum

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node: NodeT | None = None
    code = 0
    try:
        node = factory()
        executor = node_executor(node)
        executor.add_node(node)
        while not stop['signal'] and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    except FormationKeeperError as exc:
        rclpy.logging.get_logger(name).error(str(exc))
        code = EXIT_BAD_PARAMETERS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if before_destroy is not None and rclpy.ok():
                before_destroy(node)
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
