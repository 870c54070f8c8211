"""
Reliability tests: the real nodes under injected faults (ranges, links, processes, time, load).

Every test starts its own processes (``python -m formation_keeper.nodes.<exe> --ros-args
--params-file config/default.yaml``, each in its own process group, killed in ``finally``) on
this module's ROS domain (``FK_TEST_DOMAIN_ID_RELIABILITY``, else a free one drawn by
``ros_util.pick_test_domain``) with localhost discovery; the test process joins on a private
rclpy ``Context`` and hosts the fault proxy (:mod:`faults.proxy`) between ``neighbor_sim``
(ranges remapped to ``raw/range/<name>``) and the supervisor. The two-host test uses network
namespaces joined by a veth pair of its own. Long variants are marked ``soak`` (``--run-soak``).
The figures each test measures are printed (``pytest -s``) and quoted in docs/reliability.md.
"""

from __future__ import annotations

from collections.abc import Iterator
import dataclasses
import math
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from faults.proxy import FaultProxy, parse_schedule  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from ros_util import (  # noqa: E402
    node_environment,
    pick_test_domain,
    private_context,
    SimClockFeeder,
    Spinner,
)
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402

from formation_keeper.core.config import load_params_file, ScenarioFile  # noqa: E402
from formation_keeper.core.simulate import simulate  # noqa: E402
from formation_keeper.core.types import Status  # noqa: E402
from formation_keeper.nodes import conversions as conv  # noqa: E402
from formation_keeper.nodes.supervisor import DIAGNOSTIC_NAME  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
DOMAIN_ENV = 'FK_TEST_DOMAIN_ID_RELIABILITY'
DOMAIN_ID = pick_test_domain(DOMAIN_ENV)
NAMES = ('n1', 'n2', 'n3')
STALE_TIMEOUT = 0.5          # default.yaml keeps the default
CONTROL_PERIOD = 1.0 / 50.0
DIAGNOSTICS_PERIOD = 1.0
# Delivery and scheduling slack of DDS and of three Python executors on a loaded 2-core
# machine (s); the measured figure is printed and quoted in docs/reliability.md.
SLACK = 0.3
CONVERGED = 0.1              # m, truth range error
PRE_FAULT_WINDOW = 15.0      # s of station keeping that set a fault's pre-fault level,
PRE_FAULT_SETTLE = 5.0       # from this long after convergence
STARTUP_TIMEOUT = 30.0
CONVERGE_TIMEOUT = 60.0
STALE_CODE = Status.STALE.code
OK_CODE = Status.OK.code
SUPERVISOR_FLAGS = ('dwell_time_check:=false',)


# ------------------------------------------------------------------------------- processes
def _environment(domain: int = DOMAIN_ID, **extra: str) -> dict[str, str]:
    # node_environment, plus unbuffered logs and one BLAS thread per child (many run at once).
    env = node_environment(domain)
    env.update(RCUTILS_LOGGING_BUFFERED_STREAM='0', OMP_NUM_THREADS='1',
               OPENBLAS_NUM_THREADS='1')
    env.update(extra)
    return env


def _node_argv(exe: str, *args: str, params: tuple[str, ...] = ()) -> list[str]:
    argv = [sys.executable, '-m', f'formation_keeper.nodes.{exe}', '--ros-args',
            '--params-file', str(CONFIG), *args]
    for p in params:
        argv += ['-p', p]
    return argv


def _sim_args(names: tuple[str, ...] = NAMES, proxied: bool = True) -> list[str]:
    desired = load_params_file(CONFIG)['supervisor']['desired_distances']
    args = ['-p', f'desired_distances:={list(desired)}']
    if proxied:
        for n in names:
            args += ['-r', f'range/{n}:=raw/range/{n}']
    return args


@dataclasses.dataclass
class Child:
    """One process of a test, in its own process group, output to a log file."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    def output(self) -> str:
        """Everything the process wrote so far."""
        return self.log.read_text(errors='replace') if self.log.exists() else ''

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the process group (ignored if it is gone)."""
        try:
            os.killpg(self.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout: float = 8.0) -> int:
        """SIGINT to the group, SIGKILL after ``timeout``; return the exit code."""
        if self.popen.poll() is None:
            self.signal_group(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                pass
        self.kill()
        return self.popen.returncode

    def kill(self) -> None:
        """SIGKILL the group and reap the process."""
        self.signal_group(signal.SIGKILL)
        try:
            self.popen.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


class Processes:
    """The children of one test; :meth:`close` kills every process group that is left."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None,
              prefix: list[str] | None = None) -> Child:
        """Start ``argv`` (after ``prefix``, e.g. ``ip netns exec NS``) logging to a file."""
        log = self.directory / f'{name}-{len(self.children)}.log'
        with open(log, 'wb') as out:
            popen = subprocess.Popen((prefix or []) + argv, env=env or _environment(),
                                     stdin=subprocess.DEVNULL, stdout=out,
                                     stderr=subprocess.STDOUT, process_group=0)
        child = Child(name, popen, log)
        self.children.append(child)
        return child

    def close(self) -> None:
        """Stop every child still running (SIGINT, then SIGKILL of its group)."""
        for child in reversed(self.children):
            child.stop(timeout=5.0)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    """This test's children, all stopped at the end whatever happens."""
    p = Processes(tmp_path)
    try:
        yield p
    finally:
        p.close()


# --------------------------------------------------------------------------------- monitor
def _status(msg: DiagnosticArray) -> DiagnosticStatus | None:
    for s in msg.status:
        if s.name == DIAGNOSTIC_NAME:
            return s
    return None


class Monitor(Spinner):
    """The test's participant: hosts the fault proxy and records what the stack does."""

    spin_step = 0.01

    def __init__(self, context: Context, proxy: bool = True, schedule: Any = None,
                 namespace: str = '') -> None:
        self.node = Node('reliability_monitor', namespace=namespace or None, context=context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.proxy: FaultProxy | None = None
        if proxy:
            self.proxy = FaultProxy(NAMES, parse_schedule(schedule), context=context,
                                    namespace=namespace or None,
                                    start_parameter_services=False)
            self.executor.add_node(self.proxy)
        self.commands: list[tuple[float, float, float]] = []
        self.states: list[tuple[float, dict[str, float]]] = []
        self.diagnostics: list[tuple[float, DiagnosticStatus]] = []
        # The header stamp (the supervisor's clock at publishing, system time) of each.
        self.diagnostic_stamps: list[float] = []
        self.errors: list[tuple[float, float]] = []
        self.poses: list[tuple[float, float, float]] = []
        n = self.node
        n.create_subscription(Twist, 'cmd_vel', self._on_cmd, 50)
        n.create_subscription(Float64MultiArray, 'supervisor/state', self._on_state, 50)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        n.create_subscription(Float64, 'truth/range_error', self._on_error, 10)
        n.create_subscription(PoseStamped, 'truth/agent0', self._on_pose, 200)

    def _on_cmd(self, msg: Twist) -> None:
        self.commands.append((time.monotonic(), float(msg.linear.x), float(msg.linear.y)))

    def _on_state(self, msg: Float64MultiArray) -> None:
        self.states.append((time.monotonic(), conv.multiarray_to_dict(msg)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        status = _status(msg)
        if status is not None:
            self.diagnostics.append((time.monotonic(), status))
            self.diagnostic_stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def _on_error(self, msg: Float64) -> None:
        self.errors.append((time.monotonic(), float(msg.data)))

    def _on_pose(self, msg: PoseStamped) -> None:
        # By header stamp (the simulator's clock, system time): receipt may lag in a busy
        # executor.
        self.poses.append((conv.time_to_seconds(msg.header.stamp), msg.pose.position.x,
                           msg.pose.position.y))

    # ------------------------------------------------------------------------------ spin

    # ------------------------------------------------------------------------- queries
    def error_since(self, t: float) -> list[float]:
        """Truth range errors received after monotonic ``t``."""
        return [e for s, e in self.errors if s >= t]

    def converged(self, threshold: float = CONVERGED, hold: float = 1.0) -> bool:
        """Whether every truth error of the last ``hold`` s is below ``threshold``."""
        if not self.errors or self.errors[-1][0] - self.errors[0][0] < hold:
            return False
        recent = self.error_since(time.monotonic() - hold)
        return bool(recent) and max(recent) < threshold

    def wait_converged(self, timeout: float = CONVERGE_TIMEOUT, threshold: float = CONVERGED,
                       hold: float = 1.0) -> float:
        """Spin until converged; return the time it took (fails after ``timeout``)."""
        start = time.monotonic()
        ok = self.spin_until(lambda: self.converged(threshold, hold), timeout)
        last = self.errors[-1][1] if self.errors else math.nan
        assert ok, f'not converged below {threshold} m within {timeout} s (last {last:.3f} m)'
        return time.monotonic() - start

    def state_series(self, key: str, since: float = -math.inf) -> list[float]:
        """Values of one ~/state field received after ``since``."""
        return [s[key] for t, s in self.states if t >= since]

    def last_state(self) -> dict[str, float]:
        """The latest ~/state."""
        assert self.states, 'no ~/state received'
        return self.states[-1][1]

    def statuses_since(self, t: float) -> list[DiagnosticStatus]:
        """Supervisor diagnostics received after ``t``."""
        return [s for r, s in self.diagnostics if r >= t]

    def close(self) -> None:
        """Leave the domain."""
        self.executor.shutdown(timeout_sec=1.0)
        if self.proxy is not None:
            self.proxy.destroy_node()
        self.node.destroy_node()


@pytest.fixture(scope='module')
def context() -> Iterator[Context]:
    """A private rclpy context on this module's domain, localhost only."""
    yield from private_context(DOMAIN_ID)


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _report(text: str) -> None:
    print(f'[reliability] {text}', flush=True)


def _start_stack(procs: Processes, supervisor_params: tuple[str, ...] = (),
                 proxied: bool = True) -> tuple[Child, Child]:
    sim = procs.start('neighbor_sim', _node_argv('neighbor_sim', *_sim_args(proxied=proxied)))
    sup = procs.start('supervisor', _node_argv('supervisor',
                                               params=SUPERVISOR_FLAGS + supervisor_params))
    return sim, sup


# ------------------------------------------------------------ shared stack: range faults
@pytest.fixture(scope='class')
def stack(context: Context, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[tuple[Monitor, Child]]:
    """neighbor_sim -> fault proxy (in this process) -> supervisor, default parameters."""
    procs = Processes(tmp_path_factory.mktemp('stack'))
    monitor = Monitor(context)
    try:
        _, sup = _start_stack(procs)
        assert monitor.spin_until(lambda: len(monitor.errors) > 5 and len(monitor.states) > 5,
                                  STARTUP_TIMEOUT), sup.output()[-2000:]
        monitor.wait_converged()
        yield monitor, sup
    finally:
        monitor.close()
        procs.close()


def _max_step(commands: list[tuple[float, float, float]]) -> float:
    v = np.array([[c[1], c[2]] for c in commands])
    if len(v) < 2:
        return 0.0
    return float(np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)))


NLOS_SECONDS = 10.0


def _nlos(mon: Monitor, seconds: float) -> None:
    assert mon.proxy is not None
    before = mon.last_state()
    start = time.monotonic()
    mon.proxy.fault_now('nlos', seconds, rate=0.1, min=0.5, max=3.0)
    mon.spin_for(seconds)
    after = mon.last_state()
    errors = mon.error_since(start)
    injected = sum(mon.proxy.counts[('nlos', n)] for n in NAMES)
    gated = sum(after[f'gated_{n}'] - before[f'gated_{n}'] for n in NAMES)
    _report(f'NLOS 10 % +0.5-3 m for {seconds:g} s: truth range error max {max(errors):.4f} m, '
            f'mean {np.mean(errors):.4f} m; {injected} outliers injected, {gated:.0f} gated')
    assert max(errors) < 0.2
    assert injected > 0.05 * 3 * 50 * seconds
    assert gated >= 0.8 * injected


class TestRangeFaults:
    """Faults on the range links of one shared stack (its processes end with the class)."""

    def test_range_garbage(self, stack: tuple[Monitor, Child]) -> None:
        """
        NaN/+-Inf/negative/zero/500 m on 30 % of n1's samples, future stamps on n2, duplicates
        and out-of-order resends on n3 for 4 s: every command finite, no jump in the command
        (the largest tick-to-tick change stays within twice the fault-free one), counts reported.
        """
        mon, _ = stack
        assert mon.proxy is not None
        mark = time.monotonic()
        mon.spin_for(3.0)
        baseline = _max_step([c for c in mon.commands if c[0] >= mark])
        before = mon.last_state()
        start = time.monotonic()
        mon.proxy.fault_now('garbage', 4.0, links='n1', rate=0.3)
        mon.proxy.fault_now('future_stamp', 4.0, links='n2', rate=0.2, offset=5.0)
        mon.proxy.fault_now('duplicate', 4.0, links='n3', rate=0.2)
        mon.proxy.fault_now('reorder', 4.0, links='n3', rate=0.2, lag=3)
        mon.spin_for(4.5)
        during = [c for c in mon.commands if c[0] >= start]
        assert len(during) > 100
        assert all(math.isfinite(c[1]) and math.isfinite(c[2]) for c in during)
        step = _max_step(during)
        _report(f'garbage: max command change per tick {step:.4f} m/s (fault-free {baseline:.4f})')
        assert step <= 2.0 * baseline + 0.01, (step, baseline)
        assert set(mon.state_series('status', start)) == {OK_CODE}
        after = mon.last_state()
        injected = mon.proxy.counts[('garbage', 'n1')]
        counted = after['invalid_n1'] - before['invalid_n1']
        _report(f'garbage: {injected} injected on n1, {counted:.0f} counted invalid in ~/state')
        assert injected > 30
        # Best effort on loopback may lose a sample or two; nothing else may count as invalid.
        assert 0.95 * injected <= counted <= injected
        mark = time.monotonic()
        assert mon.spin_until(lambda: bool(mon.statuses_since(mark)), 3.0)
        values = _values(mon.statuses_since(mark)[-1])
        assert int(values['n1 invalid']) >= counted
        for kind in (conv.NOT_A_NUMBER, conv.NO_RETURN, conv.TOO_CLOSE, conv.BELOW_MIN,
                     conv.ABOVE_MAX):
            assert kind in values['n1 invalid kinds'], values['n1 invalid kinds']
        assert int(values['n2 future stamps']) >= 0.9 * mon.proxy.counts[('future_stamp', 'n2')]
        assert max(mon.error_since(start)) < 2 * CONVERGED


    def test_out_of_order_resends_are_refused(self, stack: tuple[Monitor, Child]) -> None:
        """Out-of-order resends on n3 (the sample of 3 samples ago, again) are counted/refused."""
        mon, _ = stack
        assert mon.proxy is not None
        fault = mon.proxy.fault_now('reorder', 2.0, links='n3', rate=0.5, lag=3)
        mon.spin_for(2.2)
        assert mon.proxy.counts[('reorder', 'n3')] > 10
        mark = time.monotonic()
        assert mon.spin_until(lambda: bool(mon.statuses_since(mark)), 3.0)
        values = _values(mon.statuses_since(mark)[-1])
        assert fault.kind == 'reorder'
        assert int(values['n3 out of order']) > 0, values['n3 out of order']


    def test_nlos_bursts(self, stack: tuple[Monitor, Child]) -> None:
        """10 % of samples +0.5-3 m for 10 s (reduced from 20 s): error bounded, gated grows."""
        _nlos(stack[0], NLOS_SECONDS)


    @pytest.mark.soak
    def test_nlos_bursts_soak(self, stack: tuple[Monitor, Child]) -> None:
        """The full 20 s NLOS burst."""
        stack[0].wait_converged()
        _nlos(stack[0], 20.0)


    def test_lost_link(self, stack: tuple[Monitor, Child]) -> None:
        """
        n2 silent for 5 s: zero command and STALE in ~/state within stale_timeout + one period
        + slack, STALE in /diagnostics within a diagnostics period more; then recovery to the
        pre-fault error without a restart.
        """
        mon, sup = stack
        assert mon.proxy is not None
        # The pre-fault level over PRE_FAULT_WINDOW s of station keeping, from PRE_FAULT_SETTLE
        # s after the stack is back under CONVERGED (between two tests the proxy does not
        # forward, and the stack resumes from a short stale spell): the steady error wanders on
        # a time scale of tens of seconds (0.1-3 cm), and a 3 s window drew a level the error
        # comes back to only when it wanders as low again (docs/reliability.md).
        mon.wait_converged()
        mon.spin_for(PRE_FAULT_SETTLE + PRE_FAULT_WINDOW)
        pre = mon.error_since(time.monotonic() - PRE_FAULT_WINDOW)
        pre_level = max(float(np.mean(pre)) * 1.5, float(max(pre)))
        assert any(c[1] or c[2] for c in mon.commands[-20:])
        fault = mon.proxy.fault_now('drop', 5.0, links='n2')
        mon.spin_for(0.1)
        stopped = mon.proxy.last_forward['n2']
        assert stopped >= time.monotonic() - 0.2
        mon.spin_until(lambda: any(c[0] > stopped and not (c[1] or c[2]) for c in mon.commands),
                       3.0)
        zeros = [c[0] for c in mon.commands if c[0] > stopped and not (c[1] or c[2])]
        assert zeros, 'no zero command after the link went silent'
        latency = zeros[0] - stopped
        stopped_wall = mon.proxy.last_forward_wall['n2']
        early = [c for c in mon.commands if stopped < c[0] < stopped + STALE_TIMEOUT - SLACK]
        assert early and all(c[1] or c[2] for c in early)
        mon.spin_until(lambda: any(s.level == DiagnosticStatus.STALE
                                   for s in mon.statuses_since(stopped)), 3.0)
        diag = [t for t, s in mon.diagnostics if t > stopped and s.level == DiagnosticStatus.STALE]
        assert diag, [s.message for s in mon.statuses_since(stopped)]
        # ~/state may lag in this process's executor: use the tick time it carries (node clock).
        mon.spin_for(1.0)
        stale = [s['t'] - stopped_wall for _, s in mon.states
                 if s['t'] > stopped_wall and s['status'] == STALE_CODE]
        assert stale, 'no STALE status in ~/state'
        _report(f'lost link: first zero command {latency:.3f} s after the last n2 sample '
                f'(stale_timeout {STALE_TIMEOUT} s + period {CONTROL_PERIOD} s + '
                f'{latency - STALE_TIMEOUT - CONTROL_PERIOD:+.3f} s delivery), STALE in ~/state '
                f'after {stale[0]:.3f} s, in /diagnostics after {diag[0] - stopped:.3f} s')
        assert latency <= STALE_TIMEOUT + CONTROL_PERIOD + SLACK
        assert stale[0] <= STALE_TIMEOUT + CONTROL_PERIOD + SLACK
        # STALE at the next status after the node went stale (its first zero command). The
        # receipts and publishing stamps are reported: before the supervisor's periodic timers
        # dropped the executor's surplus calls, 5 runs of 12 published a status twice within
        # 3 ms and then none for two seconds (docs/reliability.md, finding 8).
        received = [(round(t - stopped, 3), round(stamp - stopped_wall, 3),
                     int.from_bytes(s.level, 'big'))
                    for (t, s), stamp in zip(mon.diagnostics, mon.diagnostic_stamps)
                    if t > stopped - 1.5]
        surplus = {v.key: v.value for v in mon.diagnostics[-1][1].values}.get(
            'surplus timer calls dropped')
        _report(f'lost link: /diagnostics (s after the last n2 sample: received, published; '
                f'level): {received}; surplus timer calls dropped so far: {surplus}')
        assert diag[0] - zeros[0] <= DIAGNOSTICS_PERIOD + SLACK, (
            diag[0] - stopped, latency, received)
        assert 'n2' in mon.statuses_since(stopped)[-1].message
        # Zero for the whole outage (after the first zero), integrators frozen.
        end = mon.proxy.elapsed()
        mon.spin_until(lambda: mon.proxy is not None and mon.proxy.elapsed() >= fault.end, 6.0)
        assert end < fault.end
        back = time.monotonic()
        outage = [c for c in mon.commands if zeros[0] < c[0] < back - 0.05]
        assert outage and all(not (c[1] or c[2]) for c in outage)
        # Recovery without a restart.
        assert mon.spin_until(lambda: any(t > back and s['status'] == OK_CODE
                                          for t, s in mon.states), 3.0)
        peak = max(mon.error_since(stopped))
        ok = mon.spin_until(lambda: bool(mon.errors) and mon.errors[-1][0] > back + 1.0
                            and max(mon.error_since(time.monotonic() - 1.0)) <= pre_level,
                            CONVERGE_TIMEOUT)
        recovery = time.monotonic() - 1.0 - back
        _report(f'lost link: peak truth error {peak:.3f} m; back to the pre-fault level '
                f'{pre_level:.3f} m (error over the {PRE_FAULT_WINDOW:g} s before: mean '
                f'{np.mean(pre):.3f} m, max {max(pre):.3f} m) {recovery:.1f} s after n2 returned')
        assert ok, f'not back to {pre_level:.3f} m'
        assert sup.popen.poll() is None, 'the supervisor restarted or died'
        assert 'resuming' in sup.output()


    def test_slow_link_default_timeout(self, stack: tuple[Monitor, Child]) -> None:
        """n3 at 1 Hz, stale_timeout 0.5 s: STALE again and again, each with a WARN saying why."""
        mon, sup = stack
        assert mon.proxy is not None
        mon.wait_converged(threshold=2 * CONVERGED)
        warns_before = sup.output().count('no range for more than 0.5 s from n3')
        start = time.monotonic()
        mon.proxy.fault_now('rate_limit', 4.0, links='n3', hz=1.0)
        mon.spin_for(4.2)
        status = mon.state_series('status', start)
        entries = sum(1 for a, b in zip(status, status[1:]) if a != STALE_CODE and b == STALE_CODE)
        warns = sup.output().count('no range for more than 0.5 s from n3') - warns_before
        stale_diag = [s for s in mon.statuses_since(start) if s.level == DiagnosticStatus.STALE]
        _report(f'slow link (1 Hz, stale_timeout 0.5 s): {entries} STALE episodes in 4 s, '
                f'{warns} WARN lines, {len(stale_diag)} STALE diagnostics, '
                f'{100 * status.count(STALE_CODE) / len(status):.0f} % of ticks stale')
        assert entries >= 2
        assert warns >= 2       # the clear message: one WARN per episode, naming n3 and why
        # /diagnostics samples the status once a second and does not latch short episodes:
        # 0 to 4 of the 4 statuses were STALE in the runs of docs/reliability.md. Those that
        # are must say why.
        assert all('n3' in s.message and 'no range for more than 0.5 s' in s.message
                   for s in stale_diag)


def _slow_link_converges(context: Context, procs: Processes, seconds: float,
                         bound: float | None) -> float:
    from formation_keeper.core.inputbatch import message_records
    from formation_keeper.core.inputlog import decode_inputs
    from formation_keeper.nodes.supervisor import INPUTS_QOS

    mon = Monitor(context, schedule={'faults': [{'kind': 'rate_limit', 'links': ['n3'],
                                                 'hz': 1.0}]})
    logs: list[Float64MultiArray] = []
    mon.node.create_subscription(Float64MultiArray, 'supervisor/inputs', logs.append,
                                 INPUTS_QOS)
    try:
        _start_stack(procs, ('stale_timeout:=1.5',))
        assert mon.spin_until(lambda: len(mon.errors) > 5, STARTUP_TIMEOUT)
        start = time.monotonic()
        mon.spin_for(seconds)
        errors = mon.error_since(start)
        final = mon.error_since(time.monotonic() - 5.0)
        status = mon.state_series('status', start + 2.0)
        # When the supervisor took n3's samples in (its input log, node clock): a stale tick
        # is right only after a gap over stale_timeout there, which a starved test process or
        # node can make (a loaded CI run saw 18 stale ticks); the proxy's own gaps say which.
        ticks = [decode_inputs(list(r)) for m in logs for r in message_records(m)]
        received = [t for tk in ticks for link, t, _, _ in tk.samples if link == 2]
        gaps = np.diff(received[1:]) if len(received) > 2 else np.zeros(1)
        sent = np.diff(mon.proxy.forward_times['n3'][1:]) if mon.proxy else np.zeros(1)
        stale = status.count(STALE_CODE)
        _report(f'slow link (1 Hz, stale_timeout 1.5 s): truth range error {errors[0]:.2f} m '
                f'-> mean {np.mean(final):.3f} m, max {max(final):.3f} m over the last 5 s of '
                f'{seconds:g} s; {stale} stale ticks; n3 gaps at most {max(gaps):.2f} s as '
                f'received, {max(sent):.2f} s as sent')
        assert len(received) >= 0.8 * seconds, len(received)      # n3 reached it at ~1 Hz
        assert stale == 0 or max(gaps) > 1.5, (stale, max(gaps))
        # One link held for 1 s while the formation moves 0.36 m/s: slow, to a wider band.
        assert np.mean(final) < 0.5 * errors[0]
        if bound is not None:
            assert max(final) < bound
        return float(np.mean(final))
    finally:
        mon.close()


def test_slow_link_longer_timeout_converges(context: Context, procs: Processes) -> None:
    """
    n3 at 1 Hz from the start, others 50 Hz, stale_timeout 1.5 s: never stale, and the error
    falls (reduced: 30 s, well before it settles; the soak variant checks the band at 90 s).
    """
    _slow_link_converges(context, procs, 30.0, None)


@pytest.mark.soak
def test_slow_link_longer_timeout_soak(context: Context, procs: Processes) -> None:
    """The same for 90 s: within 0.5 m (the headless run gives 0.13 m mean, 0.24 m max)."""
    _slow_link_converges(context, procs, 90.0, 0.5)


# ------------------------------------------------------------------- neighbour manoeuvre
def _manoeuvre(changes: list[tuple[float, float, float]], duration: float) -> None:
    scenario = ScenarioFile.load(CONFIG)
    result = simulate(scenario.scenario, scenario.supervisor, duration,
                      velocity_changes=changes)
    t, err = result.t, result.range_error
    assert np.all(np.isfinite(result.velocity))
    for k, (tc, vx, vy) in enumerate(changes):
        t_end = changes[k + 1][0] if k + 1 < len(changes) else duration
        window = (t >= tc) & (t < t_end)
        pre = err[(t >= tc - 5.0) & (t < tc)]
        peak = float(err[window].max())
        above = np.nonzero(window & (err > CONVERGED))[0]
        settled = float(t[above[-1]] - tc) if above.size else 0.0
        _report(f'manoeuvre at t = {tc:g} s to v = ({vx:g}, {vy:g}) m/s: error before '
                f'{pre.max():.3f} m, peak {peak:.3f} m, below {CONVERGED} m again after '
                f'{settled:.1f} s, final {err[window][-1]:.3f} m')
        assert pre.max() < CONVERGED
        assert err[window][-1] < CONVERGED
        assert settled < t_end - tc - 5.0


def test_neighbour_manoeuvre() -> None:
    """Headless: the formation turns and speeds up at t = 30 s; agent 0 re-converges."""
    _manoeuvre([(30.0, -0.3, 0.4)], 70.0)


@pytest.mark.soak
def test_neighbour_manoeuvre_soak() -> None:
    """Four velocity changes, including a stop and a reversal."""
    _manoeuvre([(30.0, -0.3, 0.4), (70.0, 0.0, 0.0), (110.0, -0.5, -0.2), (150.0, 0.3, 0.2)],
               190.0)


# ------------------------------------------------------------------------- process faults
def _bag_messages(bag: Path, topics: list[str]) -> dict[str, list[Any]]:
    from formation_keeper.bag.reader import BagReader
    out: dict[str, list[Any]] = {t: [] for t in topics}
    with BagReader(bag) as reader:
        for m in reader.messages(topics):
            out[m.topic].append(m)
    return out


def test_process_faults(context: Context, procs: Processes, tmp_path: Path) -> None:
    """
    In a launcher-like run (recorder, simulator, supervisor as processes): the supervisor
    SIGKILLed and restarted (robot stopped by the base watchdog while it is down, re-converges
    after), the simulator restarted (STALE, then resumes), the recorder SIGKILLed (salvage
    loses at most 1 s).
    """
    from formation_keeper.bag.salvage import salvage

    bag = tmp_path / 'bag'
    mon = Monitor(context, proxy=False)
    try:
        recorder = procs.start('recorder', _node_argv('recorder', params=(
            f'bag_path:={bag}', 'flush_period:=0.2', 'chunk_size:=16384',
            r'exclude_regex:=^/(rosout|parameter_events)$')))
        sim, sup = _start_stack(procs, proxied=False)
        assert mon.spin_until(lambda: len(mon.errors) > 5 and len(mon.states) > 5,
                              STARTUP_TIMEOUT), sup.output()[-2000:]
        mon.wait_converged()

        # 1. The supervisor dies: no command, the base watchdog (0.5 s) stops the robot.
        sup.kill()
        killed, killed_wall = time.monotonic(), time.time()
        mon.spin_for(2.5)

        def after_watchdog() -> list[tuple[float, float, float]]:
            # Poses stamped from 1.0 s after the kill (the base watchdog is 0.5 s) and in the
            # last second of poses. A loaded machine may starve the simulator for a while, and
            # it then takes the commands queued before the kill late, each one good for another
            # 0.5 s of motion: wait (up to 20 s) until a second of poses shows agent 0 still.
            if not mon.poses:
                return []
            latest = mon.poses[-1][0]
            return [(t, x, y) for t, x, y in mon.poses
                    if t > max(killed_wall + 1.0, latest - 1.0)]

        def still() -> bool:
            moving = after_watchdog()
            return (len(moving) >= 5 and moving[-1][0] - moving[0][0] >= 0.9
                    and math.hypot(moving[-1][1] - moving[0][1],
                                   moving[-1][2] - moving[0][2]) < 0.01)
        assert mon.spin_until(lambda: still() and mon.poses[-1][0] > killed_wall + 2.4, 20.0), \
            f'{len(mon.poses)} poses, {len(after_watchdog())} in the last second'
        last_cmd = max(c[0] for c in mon.commands)
        moving = after_watchdog()
        drift = math.hypot(moving[-1][1] - moving[0][1], moving[-1][2] - moving[0][2])
        after = [p for p in mon.poses if p[0] > killed_wall - 0.1]
        moves = [(b[0] - killed_wall, math.hypot(b[1] - a[1], b[2] - a[2]))
                 for a, b in zip(after, after[1:])]
        moves = [(round(t, 2), round(d, 6)) for t, d in moves if d > 1e-6]
        halted = moves[-1][0] if moves else math.nan
        assert last_cmd < killed + 0.05
        assert drift < 0.01, drift
        # Stopped, if late on a loaded machine. A second publisher of the poses or commands
        # (a process of another test run on this domain) would make this fail: say so.
        assert halted < 10.0, (
            f'last moved {halted:.2f} s after the kill; publishers of truth/agent0: '
            f'{mon.node.count_publishers("truth/agent0")}, of cmd_vel: '
            f'{mon.node.count_publishers("cmd_vel")}; the last moves (s, m): {moves[-8:]}')
        sup = procs.start('supervisor', _node_argv('supervisor', params=SUPERVISOR_FLAGS))
        restarted = time.monotonic()
        took = mon.wait_converged()
        _report(f'supervisor SIGKILL: agent 0 last moved {halted:.2f} s after the kill, then '
                f'{drift * 1000:.1f} mm over the last second of poses to '
                f'{moving[-1][0] - killed_wall:.1f} s; re-converged {took:.1f} s after the '
                f'restart (peak error {max(mon.error_since(killed)):.2f} m)')

        # 2. The simulator restarts (the truth starts over): STALE, then control resumes.
        assert sim.stop() in (0, -signal.SIGINT)
        gone = time.monotonic()
        assert mon.spin_until(lambda: any(t > gone and s['status'] == STALE_CODE
                                          for t, s in mon.states), 3.0)
        stale_at = min(t for t, s in mon.states if t > gone and s['status'] == STALE_CODE)
        sim = procs.start('neighbor_sim', _node_argv('neighbor_sim',
                                                     *_sim_args(proxied=False)))
        back = time.monotonic()
        assert mon.spin_until(lambda: any(t > back and s['status'] == OK_CODE
                                          for t, s in mon.states), STARTUP_TIMEOUT)
        resumed = min(t for t, s in mon.states if t > back and s['status'] == OK_CODE)
        # The new simulator's truth topic may be discovered after its ranges (a loaded host).
        assert mon.spin_until(lambda: bool(mon.error_since(back)), STARTUP_TIMEOUT)
        first = mon.error_since(back)[0]
        _report(f'neighbor_sim restart: STALE {stale_at - gone:.2f} s after it stopped, OK '
                f'{resumed - back:.1f} s after its restart; truth error restarts at '
                f'{first:.2f} m (initial position)')
        assert first > 1.0     # the truth reset: agent 0 is back at its start
        assert restarted < back and sup.popen.poll() is None

        # 3. The recorder dies; salvage recovers everything but the last second.
        recorder.signal_group(signal.SIGKILL)
        recorder.popen.wait(timeout=10)
        rec_killed = time.time()
        assert not (bag / 'metadata.yaml').exists()
        report = salvage(bag)
        assert report.metadata_path is not None, report.summary()
        msgs = _bag_messages(bag, ['/supervisor/state', '/cmd_vel'])
        last = max(m.log_time_ns for m in msgs['/cmd_vel']) * 1e-9
        lost = rec_killed - last
        _report(f'recorder SIGKILL: salvage recovered {report.messages_recovered} messages, '
                f'the last /cmd_vel {lost:.2f} s before the kill')
        assert lost <= 1.0
        # The salvaged bag holds the ticks of both supervisor runs, readable.
        ticks = [conv.multiarray_to_dict(_deserialize(m.data, m.type))['t']
                 for m in msgs['/supervisor/state']]
        assert len(ticks) > 100
    finally:
        mon.close()


def _deserialize(data: bytes, msg_type: str) -> Any:
    from formation_keeper.ros_messages import deserialize
    return deserialize(data, msg_type)


# Launcher Ctrl-C (every child stops, bag closed): test_system.py::
# test_launcher_stops_cleanly_on_sigint covers it.


# ----------------------------------------------------------------------------------- time
def _sim_time_supervisor(context: Context) -> Any:
    from rclpy.parameter import Parameter

    from formation_keeper.nodes.supervisor import SupervisorNode
    values = dict(load_params_file(CONFIG)['supervisor'])
    values.update(dwell_time_check=False, use_sim_time=True)
    return SupervisorNode(context=context, namespace='/simtime',
                          parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def test_sim_time_jumps_back_and_stops(context: Context) -> None:
    """
    /clock from the test: a backwards jump resets the supervisor with a WARN and no NaN;
    then /clock stops while ranges keep coming: the control timer (on sim time) stops, and the
    steady-clock watchdog commands zero after stale_timeout and reports STALE.
    """
    node = _sim_time_supervisor(context)
    ranges = np.linalg.norm(np.array([[10.0, 5.0], [13.5103, 6.9177], [10.0944, 8.9989]])
                            - np.array([5.0713, 1.8395]), axis=1)
    rig = SimClockFeeder(context, node, 'reliability_clock', NAMES, ranges,
                         namespace='/simtime')
    feeder, run = rig.node, rig.run
    commands: list[tuple[float, np.ndarray]] = []
    statuses: list[DiagnosticStatus] = []
    feeder.create_subscription(Twist, 'cmd_vel', lambda m: commands.append(
        (time.monotonic(), conv.twist_to_velocity(m))), 50)
    feeder.create_subscription(DiagnosticArray, '/diagnostics', lambda m: statuses.extend(
        s for s in m.status if s.name == DIAGNOSTIC_NAME), 10)

    try:
        run(100.0, 3.0)
        assert node.supervisor.time_resets == 0
        assert any(np.any(v) for _, v in commands[-10:])
        run(10.0, 2.5)       # 93 s back
        assert node.supervisor.time_resets == 1
        assert all(np.all(np.isfinite(v)) for _, v in commands)
        warned = [s for s in statuses if s.level == DiagnosticStatus.WARN
                  and 'time went backwards' in s.message]
        assert warned, [(s.level, s.message) for s in statuses]
        assert any(np.any(v) for _, v in commands[-10:]), 'control did not resume'
        # /clock stops; ranges keep arriving (stamped on frozen time).
        stop = time.monotonic()
        count = len(commands)
        run(12.5, 3.0, with_clock=False)
        after = [c for c in commands if c[0] > stop + 0.1]
        late = [v for t, v in after if t > stop + 0.5 + 0.3]
        _report(f'/clock stopped: {len(commands) - count} commands in the 3 s after, '
                f'{len(late)} after stale_timeout + 0.3 s, all zero: '
                f'{all(not np.any(v) for v in late)}')
        assert len(late) >= 10, len(late)     # the executor is shared with the feeder
        assert all(not np.any(v) for v in late)
        stalled = [s for s in statuses if s.level == DiagnosticStatus.STALE
                   and 'clock stopped' in s.message]
        assert stalled, [(s.level, s.message) for s in statuses[-5:]]
    finally:
        rig.close()


# ----------------------------------------------------------------------------------- load
RECORDER_DONE = re.compile(r'(/\S+): received (\d+), written (\d+), dropped (\d+)')


def _load(procs: Processes, stacks: int, seconds: float, tmp_path: Path,
          max_mean_tick: float | None) -> None:
    domain = pick_test_domain('FK_TEST_DOMAIN_ID_RELIABILITY_LOAD')
    env = _environment(domain)
    config = str(CONFIG)     # its /**/ keys match the nodes in every namespace
    bag = tmp_path / 'load_bag'
    recorder = procs.start('recorder', _node_argv('recorder', params=(
        f'bag_path:={bag}', r'exclude_regex:=^/(rosout|parameter_events)$')), env)
    for k in range(stacks):
        ns = f'/a{k}'
        procs.start(f'sim{k}', _node_argv('neighbor_sim', '-r', f'__ns:={ns}', '--params-file',
                                          config, *_sim_args(proxied=False)), env)
        procs.start(f'sup{k}', _node_argv('supervisor', '-r', f'__ns:={ns}', '--params-file',
                                          config, params=SUPERVISOR_FLAGS), env)
    sups = [c for c in procs.children if c.name.startswith('sup')]
    end = time.monotonic() + STARTUP_TIMEOUT + 5 * stacks
    while time.monotonic() < end and not all('control running' in c.output() for c in sups):
        time.sleep(0.5)
    assert all('control running' in c.output() for c in sups), [c.output()[-500:]
                                                                 for c in sups]
    time.sleep(seconds)
    for c in sorted(procs.children[1:], key=lambda c: not c.name.startswith('sup')):
        c.stop()
    time.sleep(1.5)
    assert recorder.stop(timeout=20.0) == 0, recorder.output()[-2000:]
    out = recorder.output()
    counts = {m.group(1): tuple(int(g) for g in m.groups()[1:]) for m in
              RECORDER_DONE.finditer(out)}
    assert counts, out[-2000:]
    dropped = {t: c[2] for t, c in counts.items() if c[2] or c[0] != c[1]}
    total = sum(c[1] for c in counts.values())
    topics = [f'/a{k}/supervisor/state' for k in range(stacks)]
    msgs = _bag_messages(bag, topics + [f'/a{k}/range/n1' for k in range(stacks)])
    delays, means = [], []
    for topic in topics:
        t = np.array([conv.multiarray_to_dict(_deserialize(m.data, m.type))['t']
                      for m in msgs[topic]])
        assert len(t) > 20 * seconds, (topic, len(t))
        delays.append(float(np.max(np.diff(t))) - CONTROL_PERIOD)
        means.append(float(np.mean(np.diff(t))))
    wall = (max(m.log_time_ns for m in msgs[topics[0]])
            - min(m.log_time_ns for m in msgs[topics[0]])) * 1e-9
    rate = total / max(wall, 1e-9)
    _report(f'load: {stacks} stacks + recorder: {total} messages written ({rate:.0f}/s over '
            f'{len(counts)} topics), dropped {sum(c[2] for c in counts.values())}; worst '
            f'control-loop delay per supervisor '
            + ', '.join(f'{d * 1000:.0f} ms' for d in delays)
            + '; mean tick interval ' + ', '.join(f'{m * 1000:.1f} ms' for m in means))
    # The recorder writes every message it receives, and loses nothing on the reliable
    # topics. The ranges are best effort (sensor-data QoS, as a UWB driver publishes them):
    # the transport may lose a sample, and the recorder counts what it reports (14 of 17,574
    # messages in one CI run with ticks on arrival, 2-3 per range topic); at most 1 % per topic.
    assert all(c[0] == c[1] for c in counts.values()), counts
    lossy = {t: d for t, d in dropped.items() if '/range/' in t}
    assert not {t: d for t, d in dropped.items() if t not in lossy}, dropped
    assert all(d <= 0.01 * counts[t][0] for t, d in lossy.items()), (lossy, counts)
    assert max(delays) < 1.0
    if max_mean_tick is not None:
        assert max(means) < max_mean_tick


def test_load_reduced(procs: Processes, tmp_path: Path) -> None:
    """
    Three agent-0 stacks (/a0../a2) at 50 Hz + one recorder of every topic for 10 s.

    No recorder drop is the assertion (at most 1 % lost by the transport on the best-effort
    range topics); the tick interval is reported, and bounded only coarsely (2 periods) as a
    liveness check, since the machine is shared.
    """
    _load(procs, 3, 10.0, tmp_path, 2.0 * CONTROL_PERIOD)


@pytest.mark.soak
def test_load_ten_stacks(procs: Processes, tmp_path: Path) -> None:
    """
    Ten stacks for 60 s: no recorder drop (as in test_load_reduced), no tick later than 1 s.
    The tick rate is reported, not asserted: on 2 cores the ten supervisors got about 28 Hz of
    their 50 (mean tick interval 33-37 ms, docs/reliability.md).
    """
    _load(procs, 10, 60.0, tmp_path, None)


# ------------------------------------------------------------------------------ two hosts
# Names of this test process's own (two test runs at once must not delete each other's).
_TAG = str(os.getpid())
NS_SIM, NS_SUP = f'fkrel_sim_{_TAG}', f'fkrel_sup_{_TAG}'
VETH_SIM, VETH_SUP = f'fk0_{_TAG}'[:15], f'fk1_{_TAG}'[:15]     # at most 15 characters
ADDR_SIM, ADDR_SUP = '10.200.0.1', '10.200.0.2'
PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="veth_only" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10,
                          check=check)


def _netns_available() -> str | None:
    if os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return 'iproute2 (ip) is not installed'
    probe = f'fkrel_probe_{_TAG}'
    try:
        made = _ip('netns', 'add', probe, check=False)
        if made.returncode != 0:
            return f'cannot create a network namespace: {made.stderr.strip()}'
    finally:
        _ip('netns', 'del', probe, check=False)
    return None


@pytest.fixture
def two_hosts() -> Iterator[None]:
    """Two namespaces joined by a veth pair (10.200.0.1/24, 10.200.0.2/24), removed after."""
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    try:
        for ns in (NS_SIM, NS_SUP):
            _ip('netns', 'del', ns, check=False)
            _ip('netns', 'add', ns)
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
        _ip('link', 'add', VETH_SIM, 'netns', NS_SIM, 'type', 'veth', 'peer', 'name', VETH_SUP,
            'netns', NS_SUP)
        for ns, dev, addr in ((NS_SIM, VETH_SIM, ADDR_SIM), (NS_SUP, VETH_SUP, ADDR_SUP)):
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up')
        yield
    finally:
        for ns in (NS_SIM, NS_SUP):
            _ip('netns', 'del', ns, check=False)


def test_two_hosts_link_down(two_hosts: None, procs: Processes, tmp_path: Path) -> None:
    """
    neighbor_sim in one namespace, supervisor + recorder in the other (UDP only, discovery
    range SUBNET with ROS_STATIC_PEERS = the other end's veth address): commands flow; the
    veth down for 3 s gives STALE and zero commands; when it is up again control resumes.
    """
    envs = {}
    for ns, peer in ((NS_SIM, ADDR_SUP), (NS_SUP, ADDR_SIM)):
        profile = tmp_path / f'{ns}.xml'
        profile.write_text(PROFILE)
        # The profile alone (initial peers in XML) was not enough: rmw_fastrtps applies its
        # own discovery settings. ROS_STATIC_PEERS is the rmw's way; the profile keeps UDP
        # only (no shared memory between the namespaces, which share /dev/shm).
        envs[ns] = _environment(DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                                ROS_STATIC_PEERS=peer,
                                FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
    bag = tmp_path / 'bag'
    procs.start('neighbor_sim', _node_argv('neighbor_sim', *_sim_args(proxied=False)),
                envs[NS_SIM], ['ip', 'netns', 'exec', NS_SIM])
    procs.start('recorder', _node_argv('recorder', params=(
        f'bag_path:={bag}', 'topics:=[/cmd_vel, /supervisor/state]')),
        envs[NS_SUP], ['ip', 'netns', 'exec', NS_SUP])
    time.sleep(2.0)     # participants of one namespace started together raced for their ids
    sup = procs.start('supervisor', _node_argv('supervisor', params=SUPERVISOR_FLAGS),
                      envs[NS_SUP], ['ip', 'netns', 'exec', NS_SUP])
    end = time.monotonic() + STARTUP_TIMEOUT
    while time.monotonic() < end and 'control running' not in sup.output():
        time.sleep(0.2)
    assert 'control running' in sup.output(), sup.output()[-2000:]
    time.sleep(4.0)
    down = time.time()
    _ip('-n', NS_SUP, 'link', 'set', VETH_SUP, 'down')
    time.sleep(3.0)
    _ip('-n', NS_SUP, 'link', 'set', VETH_SUP, 'up')
    up = time.time()
    end = time.monotonic() + 15.0
    while time.monotonic() < end and 'resuming' not in sup.output():
        time.sleep(0.2)
    time.sleep(2.0)
    for c in procs.children:
        if c.name != 'recorder':
            c.stop()
    recorder = next(c for c in procs.children if c.name == 'recorder')
    assert recorder.stop(timeout=20.0) == 0, recorder.output()[-2000:]
    msgs = _bag_messages(bag, ['/cmd_vel', '/supervisor/state'])
    cmds = [(m.log_time_ns * 1e-9, conv.twist_to_velocity(_deserialize(m.data, m.type)))
            for m in msgs['/cmd_vel']]
    states = [(m.log_time_ns * 1e-9, conv.multiarray_to_dict(_deserialize(m.data, m.type)))
              for m in msgs['/supervisor/state']]
    # Ranges that crossed the veth: ticks (tick time t) at which n1's accepted count grew.
    ranges = [b['t'] for a, b in zip((s for _, s in states), (s for _, s in states[1:]))
              if b['accepted_n1'] > a['accepted_n1']]
    assert sum(r < down for r in ranges) > 10, 'no ranges crossed the veth before the cut'
    assert any(np.any(v) for t, v in cmds if t < down), 'no non-zero command before the cut'
    last_range = max(r for r in ranges if r < up)
    zero = min(t for t, v in cmds if t > last_range and not np.any(v))
    stale = min(t for t, s in states if t > down and s['status'] == STALE_CODE)
    during = [v for t, v in cmds if zero <= t < up]
    ok_again = min(t for t, s in states if t > up and s['status'] == OK_CODE)
    first_range_back = min(r for r in ranges if r > up)
    _report(f'two hosts: last range {last_range - down:+.3f} s after the veth went down, zero '
            f'command {zero - last_range:.3f} s after it, STALE at {stale - last_range:.3f} s; '
            f'veth up -> first range {first_range_back - up:.2f} s, OK {ok_again - up:.2f} s')
    assert zero - last_range <= STALE_TIMEOUT + CONTROL_PERIOD + SLACK
    assert during and all(not np.any(v) for v in during)
    assert ok_again - up < 10.0
    assert any(np.any(v) for t, v in cmds if t > ok_again)
    assert 'no range for more than 0.5 s' in sup.output()


# ------------------------------------------------------------------------------- security
SECURITY_PLUGINS = ('dds.sec.auth', 'builtin.PKI-DH', 'builtin.Access-Permissions',
                    'builtin.AES-GCM-GMAC', 'dds.sec.access')


def _library(name: str) -> Path:
    found = sorted((Path(sys.prefix) / 'lib').glob(f'{name}.so*'))
    if not found:
        pytest.skip(f'{name} not found under {sys.prefix}/lib')
    return found[-1]


SECURE_PROBE = """
import rclpy
from rclpy.context import Context
c = Context()
rclpy.init(args=['--ros-args', '--enclave', '/formation_keeper'], context=c)
node = rclpy.create_node('secured_supervisor_probe', context=c)
print('NODE CREATED', flush=True)
"""


def test_security_not_in_the_wheels(tmp_path: Path) -> None:
    """
    The PyPI Fast DDS is built without DDS Security: no plugin in libfastrtps, and with
    ROS_SECURITY_ENABLE=true a node with an enclave refuses to start (Enforce and Permissive),
    i.e. it fails closed rather than running unsecured.
    """
    fastrtps = _library('libfastrtps').read_bytes()
    for plugin in SECURITY_PLUGINS:
        assert plugin.encode() not in fastrtps, f'{plugin} present: write a real security test'
    assert b'security is disabled' in fastrtps
    rmw = _library('librmw_fastrtps_shared_cpp').read_bytes()
    assert b"This Fast DDS version doesn't have the security libraries" in rmw
    assert b'ROS_SECURITY_ENABLE' in _library('librcl').read_bytes()
    enclave = tmp_path / 'keystore' / 'enclaves' / 'formation_keeper'
    enclave.mkdir(parents=True)
    for f in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
              'governance.p7s', 'permissions.p7s'):
        (enclave / f).write_text('placeholder\n')
    for strategy in ('Enforce', 'Permissive'):
        env = _environment(ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY=strategy,
                           ROS_SECURITY_KEYSTORE=str(tmp_path / 'keystore'))
        proc = subprocess.run([sys.executable, '-c', SECURE_PROBE], env=env,
                              capture_output=True, text=True, timeout=30)
        out = proc.stdout + proc.stderr
        assert 'NODE CREATED' not in out, (strategy, out)
        assert "doesn't have the security libraries" in out, (strategy, out)
