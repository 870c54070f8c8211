"""
Process launcher: ``neighbor_sim``, ``supervisor`` and ``recorder`` as separate processes; for a
formation file, ``formation_sim`` and one ``supervisor`` per follower in its namespace.

What ``ros2 launch`` would do, without the launch package (not on PyPI). Each node runs as its
own process, from the very executable ``ros2 run formation_keeper <exe>`` would start:
``<prefix>/lib/formation_keeper/<exe>`` where ``<prefix>`` is found by
``ament_index_python.get_package_prefix`` (a colcon install), else ``python -m
formation_keeper.nodes.<exe>`` from the package this module was imported from. Every node gets
``--ros-args --params-file CONFIG``; the simulator also gets the supervisor's
``desired_distances`` (for ``truth/range_error``) and, when ``time_scale != 1``,
``publish_clock:=true`` with the scale while the others get ``use_sim_time:=true``.

A formation file (its ``neighbor_sim`` section has ``follower_names``; README, "Formations of
many robots") is validated as the headless ``simulate`` validates it, and runs as
:func:`formation_plan`: ``formation_sim -p formation_file:=CONFIG`` (it reads the file itself),
and for each follower ``f``, in placement order, ``supervisor --params-file CONFIG -r
__ns:=/f``, which gives the node ``/f/supervisor`` its own section; the summary has a line per
follower (its final ``/f/truth/range_error`` and when it stayed under 10 and 5 cm).
At the end of a run the launcher prints each child's CPU share over the run (``/proc``).

Children run on this launcher's own ``ROS_DOMAIN_ID`` (a random unused-looking one in
:data:`DOMAIN_RANGE` unless given) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, in their
own process group (a terminal's Ctrl-C reaches the launcher only, which then stops them in
order), and their output lines are prefixed with ``[name]``. The launcher itself joins the
domain with rclpy to follow ``truth/range_error`` and prints a summary at the end.

Stopping: the supervisors first (their final zero commands are still recorded), then the simulator,
then the recorder (which closes the bag on SIGINT); each gets SIGINT, then SIGTERM after
:data:`SIGINT_TIMEOUT`, then SIGKILL after :data:`SIGTERM_TIMEOUT`. The exit code is 0 for a
clean run (also after Ctrl-C), 1 if a node exited early or had to be killed, 2 for a bad
configuration.

Run it as ``python -m formation_keeper.launcher [CONFIG] --duration 60`` or
``formation-keeper launch``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import threading
import time
from types import FrameType
from typing import Any, IO, Mapping, Sequence

from formation_keeper import entry
from formation_keeper.core.config import ScenarioFile
from formation_keeper.core.design import parameter_set_for
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.core.formation import Formation, formation_from_sections, formation_sections
from formation_keeper.core.metrics import convergence_time, DEFAULT_THRESHOLD

PACKAGE = 'formation_keeper'
# Domains the launcher picks from when none is given (clear of the usual 0 and of tests' 20-50).
DOMAIN_RANGE = (60, 100)
# Fast DDS well-known ports: 7400 + 250 * domain + offsets below 250 (RTPS spec defaults).
DDS_PORT_BASE = 7400
DDS_DOMAIN_GAIN = 250
# Escalation when stopping a child (s).
SIGINT_TIMEOUT = 5.0
SIGTERM_TIMEOUT = 3.0
# Wall seconds between progress lines, and the longest wait for the first truth message.
PROGRESS_PERIOD = 5.0
STARTUP_TIMEOUT = 30.0
# The thresholds (m) of each follower's line in a formation's summary.
FOLLOWER_THRESHOLDS = (0.1, DEFAULT_THRESHOLD)
# Spin timeout of the launcher's own loop (s): how fast it notices a signal or a dead child.
LOOP_PERIOD = 0.1
EXIT_OK = entry.EXIT_OK
EXIT_NODE_FAILED = entry.EXIT_FAILURE
EXIT_BAD_CONFIG = entry.EXIT_USER_ERROR
# Exit statuses that count as a clean stop after SIGINT (0, or killed by SIGINT itself).
CLEAN_STOP_CODES = frozenset({0, -signal.SIGINT, 128 + signal.SIGINT})

_print_lock = threading.Lock()


def _say(text: str, out: IO[str] | None = None) -> None:
    """Print one launcher line (prefixed ``[launcher]``)."""
    _emit(f'[launcher] {text}', out)


def _emit(line: str, out: IO[str] | None = None) -> None:
    stream = out if out is not None else sys.stdout
    with _print_lock:
        stream.write(line + '\n')
        stream.flush()


# ------------------------------------------------------------------------------ executables
def package_root() -> Path:
    """Directory holding the ``formation_keeper`` package this module belongs to."""
    return Path(__file__).resolve().parents[1]


def node_command(executable: str) -> list[str]:
    """
    The command ``ros2 run formation_keeper <executable>`` would run.

    ``<prefix>/lib/formation_keeper/<executable>`` when the package is in the ament index and
    the file is executable, else ``sys.executable -m formation_keeper.nodes.<executable>``.
    """
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError

    try:
        path = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / executable
        if path.is_file() and os.access(path, os.X_OK):
            return [str(path)]
    except (PackageNotFoundError, OSError, ValueError):
        pass   # not in the ament index (or AMENT_PREFIX_PATH unset): run the module
    return [sys.executable, '-m', f'{PACKAGE}.nodes.{executable}']


def default_config_path() -> Path:
    """``share/formation_keeper/config/default.yaml`` if installed, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory(PACKAGE)) / 'config' / 'default.yaml'
        if path.is_file():
            return path
    except Exception:  # noqa: BLE001 - not installed: use the source tree
        pass
    return package_root() / 'config' / 'default.yaml'


# ---------------------------------------------------------------------------------- domain
def _bound_udp_ports() -> set[int]:
    ports: set[int] = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            with open(table) as f:
                next(f, None)
                for line in f:
                    fields = line.split()
                    if len(fields) > 1 and ':' in fields[1]:
                        ports.add(int(fields[1].rsplit(':', 1)[1], 16))
        except OSError:
            continue
    return ports


def domain_in_use(domain: int, ports: set[int] | None = None) -> bool:
    """Whether a DDS participant on this machine seems to use ``domain`` (its UDP ports)."""
    ports = _bound_udp_ports() if ports is None else ports
    low = DDS_PORT_BASE + DDS_DOMAIN_GAIN * domain
    return any(low <= p < low + DDS_DOMAIN_GAIN for p in ports)


def pick_domain_from(candidates: Sequence[int]) -> int:
    """The first of ``candidates`` with no participant seen on this machine (else the first)."""
    ports = _bound_udp_ports()
    for domain in candidates:
        if not domain_in_use(domain, ports):
            return domain
    return candidates[0]


def pick_domain(rng: random.Random | None = None) -> int:
    """A random domain in :data:`DOMAIN_RANGE` with no participant seen on this machine."""
    candidates = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
    (rng or random.Random()).shuffle(candidates)
    return pick_domain_from(candidates)


# ------------------------------------------------------------------------------- processes
@dataclass
class LaunchedProcess:
    """One child process whose output lines are echoed with a ``[name]`` prefix."""

    name: str
    argv: list[str]
    popen: subprocess.Popen[bytes]
    escalation: str | None = None      # 'SIGTERM' or 'SIGKILL' if SIGINT was not enough
    stop_requested: bool = False
    _reader: threading.Thread | None = field(default=None, repr=False)

    @classmethod
    def start(cls, name: str, argv: Sequence[str], env: Mapping[str, str],
              cwd: str | os.PathLike[str] | None = None,
              out: IO[str] | None = None) -> 'LaunchedProcess':
        """Start ``argv`` in its own process group with stdout and stderr merged."""
        popen = subprocess.Popen(list(argv), env=dict(env), cwd=cwd, stdin=subprocess.DEVNULL,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 process_group=0)
        proc = cls(name, list(argv), popen)
        proc._reader = threading.Thread(target=proc._pump, args=(out,), name=f'out-{name}',
                                        daemon=True)
        proc._reader.start()
        return proc

    def _pump(self, out: IO[str] | None) -> None:
        assert self.popen.stdout is not None
        for raw in iter(self.popen.stdout.readline, b''):
            _emit(f'[{self.name}] {raw.decode(errors="replace").rstrip()}', out)
        self.popen.stdout.close()

    @property
    def pid(self) -> int:
        """Process id."""
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit status (negative = killed by that signal), None while running."""
        return self.popen.poll()

    def running(self) -> bool:
        """Whether the process is still alive."""
        return self.popen.poll() is None

    def stop(self, sigint_timeout: float = SIGINT_TIMEOUT,
             sigterm_timeout: float = SIGTERM_TIMEOUT) -> int:
        """SIGINT, then SIGTERM after ``sigint_timeout``, SIGKILL after ``sigterm_timeout``."""
        self.stop_requested = True
        for sig, timeout, label in ((signal.SIGINT, sigint_timeout, None),
                                    (signal.SIGTERM, sigterm_timeout, 'SIGTERM'),
                                    (signal.SIGKILL, None, 'SIGKILL')):
            if self.popen.poll() is not None:
                break
            if label is not None:
                self.escalation = label
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        code = self.popen.wait()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        return code


# ------------------------------------------------------------------------------ arguments
def _yaml_float(value: float) -> str:
    return repr(float(value))


def _time_arguments(time_scale: float) -> tuple[list[str], list[str]]:
    """
    ``(for the nodes that follow /clock, for the simulator that publishes it)``: nothing at
    ``time_scale`` 1 (every node on the wall clock).
    """
    if time_scale == 1.0:
        return [], []
    return (['-p', 'use_sim_time:=true'],
            ['-p', 'publish_clock:=true', '-p', f'time_scale:={_yaml_float(time_scale)}'])


def _recorder_arguments(config_path: Path, bag_path: Path, time_scale: float) -> list[str]:
    """The recorder's ``--ros-args``: the file, the bag, and sim time when it is scaled."""
    return (['--ros-args', '--params-file', str(config_path), '-p', f'bag_path:={bag_path}']
            + _time_arguments(time_scale)[0])


def node_arguments(config_path: Path, desired: Sequence[float], time_scale: float,
                   bag_path: Path | None) -> dict[str, list[str]]:
    """``--ros-args`` of each node, by executable name (recorder only if ``bag_path``)."""
    base = ['--ros-args', '--params-file', str(config_path)]
    use_sim_time, publish_clock = _time_arguments(time_scale)
    distances = '[' + ', '.join(_yaml_float(d) for d in desired) + ']'
    out = {'neighbor_sim': base + ['-p', f'desired_distances:={distances}'] + publish_clock,
           'supervisor': base + use_sim_time}
    if bag_path is not None:
        out['recorder'] = _recorder_arguments(config_path, bag_path, time_scale)
    return out


@dataclass(frozen=True)
class ChildSpec:
    """One node of a launch: its label (``[label]`` in the output), executable and arguments."""

    label: str
    executable: str
    arguments: tuple[str, ...]
    role: str                            # 'recorder', 'simulator' or 'supervisor'


@dataclass(frozen=True)
class LaunchPlan:
    """
    The nodes of a run, in start order (recorder, simulator, supervisors), and what the
    launcher waits for: the topics the recorder must take before any supervisor starts, and
    the supervisors' namespaces (``''`` for the single agent).
    """

    children: tuple[ChildSpec, ...]
    recorded_before_control: tuple[str, ...]
    namespaces: tuple[str, ...]

    def of_role(self, role: str) -> list[ChildSpec]:
        """The children of one role, in start order."""
        return [c for c in self.children if c.role == role]


def single_agent_plan(config_path: Path, scenario: ScenarioFile, time_scale: float,
                      bag_path: Path | None) -> LaunchPlan:
    """``neighbor_sim``, ``supervisor`` and (``bag_path``) ``recorder`` of a single-agent file."""
    arguments = node_arguments(config_path, scenario.supervisor.desired_distances, time_scale,
                               bag_path)
    roles = {'recorder': 'recorder', 'neighbor_sim': 'simulator', 'supervisor': 'supervisor'}
    children = tuple(ChildSpec(name, name, tuple(arguments[name]), roles[name])
                     for name in ('recorder', 'neighbor_sim', 'supervisor') if name in arguments)
    topics = ('/truth/agent0',) + tuple(f'/range/{n}' for n in scenario.supervisor.neighbor_names)
    return LaunchPlan(children, topics, ('',))


def formation_plan(config_path: Path, formation: Formation, time_scale: float,
                   bag_path: Path | None) -> LaunchPlan:
    """
    A formation file's nodes: ``formation_sim`` (``-p formation_file:=CONFIG``), one
    ``supervisor`` per follower in its namespace (``--params-file CONFIG -r __ns:=/<f>``: the
    node ``/<f>/supervisor`` takes exactly its own section) and (``bag_path``) the recorder.
    """
    base = ['--ros-args', '--params-file', str(config_path)]
    use_sim_time, publish_clock = _time_arguments(time_scale)
    sim = ['--ros-args', '-p', f'formation_file:={config_path}'] + publish_clock
    children = []
    if bag_path is not None:
        children.append(ChildSpec('recorder', 'recorder', tuple(
            _recorder_arguments(config_path, bag_path, time_scale)), 'recorder'))
    children.append(ChildSpec('formation_sim', 'formation_sim', tuple(sim), 'simulator'))
    names = formation.follower_names
    for k in formation.order:      # placement order: a follower's neighbours start first
        f = formation.followers[k]
        children.append(ChildSpec(f'{f.name}/supervisor', 'supervisor', tuple(
            base + ['-r', f'__ns:=/{f.name}'] + use_sim_time), 'supervisor'))
    topics = tuple(f'/truth/{n}' for n in names) + tuple(
        f'/{f.name}/range/{n}' for f in formation.followers for n in f.supervisor.neighbor_names)
    return LaunchPlan(tuple(children), topics, tuple(formation.follower_names))


def load_plan(config: Path, time_scale: float, bag_path: Path | None) -> LaunchPlan:
    """
    The plan of ``config``: a formation file (its truth section has ``follower_names``) or a
    single-agent file; raises :class:`FormationKeeperError` (a :class:`ConfigError` names the
    parameter) before anything starts.
    """
    sections = formation_sections(config)
    if sections is not None:
        try:
            formation = formation_from_sections(sections)
        except ConfigError:
            raise
        except FormationKeeperError as exc:
            raise FormationKeeperError(f'{config}: {exc}') from None
        return formation_plan(config, formation, time_scale, bag_path)
    scenario = ScenarioFile.load(config)
    # The geometry and the parameter set too, so that a co-linear shape is refused here,
    # not by a supervisor that dies after the simulator started.
    parameter_set_for(scenario.supervisor)
    return single_agent_plan(config, scenario, time_scale, bag_path)


def child_environment(domain: int, extra_env: Mapping[str, str] | None = None
                      ) -> dict[str, str]:
    """The children's environment: ours, ``extra_env``, the domain, localhost discovery."""
    env = dict(os.environ)
    env.update(extra_env or {})
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '1')
    root = str(package_root())
    paths = [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    if root not in paths:
        env['PYTHONPATH'] = os.pathsep.join([root] + paths)
    return env


# ---------------------------------------------------------------------------- truth watch
class _RangeErrorWatch:
    """The launcher's own rclpy participant: follows ``truth/range_error``."""

    def __init__(self, domain: int, namespaces: Sequence[str] = ('',)) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(args=[], context=self.context, domain_id=domain)
        self.node = rclpy.create_node('formation_keeper_launcher', context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.times: list[float] = []
        self.errors: list[float] = []
        self.node.create_subscription(Float64, 'truth/range_error', self._on_error, 10)
        #: A formation's followers' own errors (``/<f>/truth/range_error``), by namespace.
        self.followers: dict[str, tuple[list[float], list[float]]] = {}
        for ns in namespaces:
            if ns:
                self.followers[ns] = ([], [])
                self.node.create_subscription(
                    Float64, f'/{ns}/truth/range_error',
                    lambda msg, ns=ns: self._on_follower_error(ns, msg), 10)

    def _on_error(self, msg: Any) -> None:
        self.times.append(time.monotonic())
        self.errors.append(float(msg.data))

    def _on_follower_error(self, ns: str, msg: Any) -> None:
        times, errors = self.followers[ns]
        times.append(time.monotonic())
        errors.append(float(msg.data))

    def spin_once(self, timeout: float) -> None:
        """Process callbacks for up to ``timeout`` s."""
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        """Leave the domain."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


# ------------------------------------------------------------------------------------ run
def run_launch(config_path: str | os.PathLike[str] | None, duration: float | None,
               bag_dir: str | os.PathLike[str] | None, record: bool, time_scale: float = 1.0,
               domain_id: int | None = None, extra_env: Mapping[str, str] | None = None,
               out: IO[str] | None = None) -> int:
    """
    Run simulator, supervisor and (if ``record``) recorder for ``duration`` simulated seconds.

    ``config_path`` None means :func:`default_config_path`. ``duration`` counts from the first
    ``truth/range_error`` message (the simulation's start), i.e. ``duration / time_scale`` wall
    seconds; None runs until SIGINT/SIGTERM. ``bag_dir`` is the new bag directory (default
    ``bags/<date-time>``). ``extra_env`` is added to the children's environment. Returns
    :data:`EXIT_OK`, :data:`EXIT_NODE_FAILED` or :data:`EXIT_BAD_CONFIG`; SIGINT/SIGTERM stop
    the run cleanly (exit code 0). Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` in this
    process for its own participant.
    """
    config = Path(config_path if config_path is not None else default_config_path()).resolve()
    if duration is not None and not (duration > 0.0 and math.isfinite(duration)):
        _say(f'error: duration must be positive, got {duration}', out)
        return EXIT_BAD_CONFIG
    if not (time_scale > 0.0 and math.isfinite(time_scale)):
        _say(f'error: time_scale must be positive, got {time_scale}', out)
        return EXIT_BAD_CONFIG
    bag_path: Path | None = None
    if record:
        bag_path = Path(bag_dir if bag_dir is not None
                        else Path('bags') / time.strftime('%Y%m%d-%H%M%S')).resolve()
    try:
        plan = load_plan(config, time_scale, bag_path)
    except FormationKeeperError as exc:
        _say(f'error: {exc}', out)
        return EXIT_BAD_CONFIG
    if bag_path is not None and bag_path.exists():
        _say(f'error: bag {bag_path} already exists: choose a new path', out)
        return EXIT_BAD_CONFIG
    domain = pick_domain() if domain_id is None else int(domain_id)
    env = child_environment(domain, extra_env)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

    stop = {'signal': 0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop['signal'] = signum

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    length = f'{duration:g} s' if duration is not None else 'until Ctrl-C'
    _say(f'config {config}, ROS_DOMAIN_ID {domain}, {length} at {time_scale:g}x, '
         + (f'bag {bag_path}' if bag_path else 'not recording'), out)
    children: dict[str, LaunchedProcess] = {}
    watch: _RangeErrorWatch | None = None
    failures: list[str] = []
    try:
        watch = _RangeErrorWatch(domain, plan.namespaces)
        # The recorder first, and the supervisors only once the recorder takes the truth and
        # the ranges, so that the bag holds the whole controlled run (analyze and replay need
        # it).
        waited = False
        for child in plan.children:
            if child.role == 'supervisor' and 'recorder' in children and not waited:
                waited = True
                topics = list(plan.recorded_before_control)
                if not _wait_for_subscribers(watch, topics, children, stop):
                    failures.append('the recorder did not subscribe to '
                                    f'{", ".join(topics)} within {STARTUP_TIMEOUT:g} s')
                    break
            argv = node_command(child.executable) + list(child.arguments)
            children[child.label] = LaunchedProcess.start(child.label, argv, env, out=out)
            _say(f'started {child.label} (pid {children[child.label].pid}): {" ".join(argv)}',
                 out)
        wall = duration / time_scale if duration is not None else None
        if not failures:
            failures = _supervise(children, watch, wall, time_scale, stop, out)
    finally:
        order = [c.label for role in ('supervisor', 'simulator', 'recorder')
                 for c in plan.of_role(role)]
        failures += _stop_all(children, order, out)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if watch is not None:
            _summary(watch, time_scale, bag_path, out)
            watch.close()
    if stop['signal']:
        _say(f'stopped by {signal.Signals(stop["signal"]).name}', out)
    for line in failures:
        _say(f'FAILED: {line}', out)
    return EXIT_NODE_FAILED if failures else EXIT_OK


def _wait_for_subscribers(watch: _RangeErrorWatch, topics: Sequence[str],
                          children: Mapping[str, LaunchedProcess],
                          stop: Mapping[str, int]) -> bool:
    """Spin until every topic has a subscriber (the recorder's); False on timeout or a death."""
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while time.monotonic() < deadline and not stop['signal']:
        if all(watch.node.count_subscribers(t) > 0 for t in topics):
            return True
        if any(proc.returncode is not None for proc in children.values()):
            return False
        watch.spin_once(LOOP_PERIOD)
    return bool(stop['signal'])


def _supervise(children: Mapping[str, LaunchedProcess], watch: _RangeErrorWatch,
               wall_duration: float | None, time_scale: float, stop: Mapping[str, int],
               out: IO[str] | None) -> list[str]:
    """Wait for the end of the run, a signal or a dead child; return failure lines."""
    started = time.monotonic()
    deadline: float | None = None
    next_progress = started + PROGRESS_PERIOD
    cpu0: dict[str, float] = {}
    while not stop['signal']:
        watch.spin_once(LOOP_PERIOD)
        now = time.monotonic()
        for name, proc in children.items():
            code = proc.returncode
            if code is not None:
                return [f'{name} exited with code {code} before the end of the run']
        if deadline is None and watch.times:
            deadline = watch.times[0] + (wall_duration if wall_duration is not None
                                         else math.inf)
            next_progress = watch.times[0] + PROGRESS_PERIOD
            cpu0 = {'': now, **_cpu_seconds(children)}
            _say('simulation running', out)
        if deadline is None and now - started > STARTUP_TIMEOUT:
            return [f'no truth/range_error within {STARTUP_TIMEOUT:g} s of the start']
        if deadline is not None and now >= deadline:
            break
        if deadline is not None and now >= next_progress:
            next_progress += PROGRESS_PERIOD
            t = (watch.times[-1] - watch.times[0]) * time_scale
            _say(f't = {t:.1f} s: range error {watch.errors[-1]:.4f} m', out)
    if cpu0:
        _report_cpu(cpu0, _cpu_seconds(children), time.monotonic() - cpu0[''], out)
    return []


def proc_cpu_seconds(pid: int) -> float:
    """``utime + stime`` of process ``pid`` in seconds (fields 14 and 15 of /proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _cpu_seconds(children: Mapping[str, LaunchedProcess]) -> dict[str, float]:
    """CPU seconds used so far by each running child (Linux /proc; none elsewhere)."""
    out = {}
    for name, proc in children.items():
        try:
            out[name] = proc_cpu_seconds(proc.pid)
        except (OSError, ValueError, IndexError):
            continue
    return out


def _report_cpu(start: Mapping[str, float], end: Mapping[str, float], wall: float,
                out: IO[str] | None) -> None:
    """One line: each child's CPU over the run in % of one core, and the load average."""
    if wall <= 0.0:
        return
    shares = [f'{name} {100.0 * (end[name] - start[name]) / wall:.1f}'
              for name in end if name in start]
    try:
        load = ', load average ' + ' '.join(f'{v:.2f}' for v in os.getloadavg())
    except OSError:
        load = ''
    _say(f'CPU over {wall:.1f} s (% of one core): {", ".join(shares)}{load}', out)


def _stop_all(children: Mapping[str, LaunchedProcess], order: Sequence[str],
              out: IO[str] | None) -> list[str]:
    """Stop the children in ``order`` (supervisors, simulator, recorder); return failures."""
    failures = []
    for name in order:
        proc = children.get(name)
        if proc is None:
            continue
        was_running = proc.running()
        code = proc.stop()
        if not was_running:
            continue   # reported by _supervise
        if proc.escalation is not None:
            failures.append(f'{name} did not stop on SIGINT and needed {proc.escalation}')
        elif code not in CLEAN_STOP_CODES:
            failures.append(f'{name} exited with code {code} when stopped')
        else:
            _say(f'{name} stopped (exit code {code})', out)
    return failures


def _summary(watch: _RangeErrorWatch, time_scale: float, bag_path: Path | None,
             out: IO[str] | None) -> None:
    if not watch.errors:
        _say('no truth/range_error received', out)
    else:
        import numpy as np
        t = (np.array(watch.times) - watch.times[0]) * time_scale
        err = np.array(watch.errors)
        conv = convergence_time(t, err, DEFAULT_THRESHOLD)
        conv_text = (f'below {DEFAULT_THRESHOLD:g} m from t = {conv:.1f} s' if conv is not None
                     else f'not settled below {DEFAULT_THRESHOLD:g} m')
        _say(f'final range error {err[-1]:.4f} m (truth) after {t[-1]:.1f} s; initial '
             f'{err[0]:.3f} m, min {err.min():.4f} m; {conv_text}', out)
        for ns, (times, errors) in watch.followers.items():
            if not errors:
                _say(f'{ns}: no {ns}/truth/range_error received', out)
                continue
            tf = (np.array(times) - watch.times[0]) * time_scale
            ef = np.array(errors)
            below = []
            for threshold in FOLLOWER_THRESHOLDS:
                c = convergence_time(tf, ef, threshold)
                below.append(f'below {threshold:g} m from t = {c:.1f} s' if c is not None
                             else f'not settled below {threshold:g} m')
            _say(f'{ns}: final range error {ef[-1]:.4f} m, initial {ef[0]:.3f} m; '
                 + ', '.join(below), out)
    if bag_path is not None:
        state = 'closed' if (bag_path / 'metadata.yaml').exists() else 'NOT closed'
        _say(f'bag {bag_path} ({state})', out)


# ------------------------------------------------------------------------------------ CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The launcher's options (shared by ``python -m`` and ``formation-keeper launch``)."""
    parser.add_argument('config', nargs='?', default=None,
                        help='ROS 2 parameters file with neighbor_sim and supervisor sections '
                        "(default: the package's config/default.yaml)")
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds to run (default: until Ctrl-C)')
    parser.add_argument('--bag', default=None,
                        help='new bag directory to record to (default bags/<date-time>)')
    parser.add_argument('--no-record', action='store_true', help='do not start the recorder')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='simulated seconds per wall second; != 1 publishes /clock and '
                        'sets use_sim_time on the other nodes (default 1)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help=f'ROS_DOMAIN_ID of the run (default: a free one in '
                        f'{DOMAIN_RANGE[0]}-{DOMAIN_RANGE[1]})')


def run_from_args(args: argparse.Namespace) -> int:
    """Run the launcher from parsed :func:`add_arguments` options."""
    return run_launch(args.config, args.duration, args.bag, not args.no_record, args.time_scale,
                      args.domain_id)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_keeper.launcher [CONFIG] --duration S ...``."""
    parser = argparse.ArgumentParser(prog='python -m formation_keeper.launcher',
                                     description=__doc__.split('\n\n')[0].strip())
    add_arguments(parser)
    args = parser.parse_args(argv)
    return entry.run_entry('launcher', lambda: run_from_args(args))


if __name__ == '__main__':
    sys.exit(main())
