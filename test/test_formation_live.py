"""
Formations over DDS (issue 14, part 3): the launcher's plan, bad files, ``analyze`` of a
formation's bag, and a reduced live formation (formation_sim + two supervisors + recorder as
real processes on this test module's own domain, ``FK_TEST_DOMAIN_ID_FORMATION``).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
from ros_util import node_environment, pick_test_domain, Spinner
import yaml

REPO = Path(__file__).resolve().parents[1]
SIX = REPO / 'config' / 'six_robots.yaml'
DOMAIN_ENV = 'FK_TEST_DOMAIN_ID_FORMATION'


def _sections(path: Path = SIX) -> dict[str, Any]:
    return yaml.safe_load(path.read_text())


def _write(doc: dict[str, Any], path: Path) -> Path:
    dumper = type('NoAliases', (yaml.SafeDumper,), {'ignore_aliases': lambda *_: True})
    path.write_text(yaml.dump(doc, Dumper=dumper, sort_keys=False))
    return path


# ------------------------------------------------------------------------------ the plan
def test_launch_plan_of_a_formation_file(tmp_path: Path) -> None:
    """One supervisor per follower in its namespace, after the recorder and the simulator."""
    from formation_keeper.launcher import load_plan
    bag = tmp_path / 'bag'
    plan = load_plan(SIX, 1.0, bag)
    assert [c.label for c in plan.children] == [
        'recorder', 'formation_sim', 'f1/supervisor', 'f2/supervisor', 'f3/supervisor']
    assert plan.namespaces == ('f1', 'f2', 'f3')
    for child in plan.of_role('supervisor'):
        ns = child.label.split('/')[0]
        assert child.executable == 'supervisor'
        assert child.arguments == ('--ros-args', '--params-file', str(SIX), '-r',
                                   f'__ns:=/{ns}')
    sim = plan.of_role('simulator')[0]
    assert sim.arguments == ('--ros-args', '-p', f'formation_file:={SIX}')
    assert f'bag_path:={bag}' in plan.of_role('recorder')[0].arguments
    # The recorder must take the truth and every follower's ranges before control starts.
    assert {'/truth/f1', '/truth/f3', '/f2/range/f1', '/f3/range/l1'} <= set(
        plan.recorded_before_control)
    scaled = load_plan(SIX, 4.0, None)
    assert [c.role for c in scaled.children] == ['simulator'] + ['supervisor'] * 3
    assert 'publish_clock:=true' in scaled.children[0].arguments
    assert all('use_sim_time:=true' in c.arguments for c in scaled.of_role('supervisor'))


@pytest.mark.parametrize('edit, parameter', [
    (lambda d: d['/f2/supervisor']['ros__parameters'].update(neighbor_names=['l1', 'l2', 'f9']),
     '/f2/supervisor.neighbor_names'),
    (lambda d: d['/**/neighbor_sim']['ros__parameters'].update(follower_positions=[1.0, 2.0]),
     'follower_positions'),
    (lambda d: d['/f3/supervisor']['ros__parameters'].update(control_rate=20.0),
     '/f3/supervisor.control_rate'),
])
def test_a_bad_formation_file_is_one_message_and_exit_code_2(tmp_path: Path, edit: Any,
                                                              parameter: str) -> None:
    """The launcher refuses it before starting anything, naming the parameter."""
    from formation_keeper.launcher import EXIT_BAD_CONFIG, run_launch
    doc = _sections()
    edit(doc)
    out = io.StringIO()
    code = run_launch(_write(doc, tmp_path / 'bad.yaml'), 10.0, tmp_path / 'bag', True,
                      out=out)
    lines = out.getvalue().splitlines()
    assert code == EXIT_BAD_CONFIG
    assert len(lines) == 1 and lines[0].startswith('[launcher] error: '), lines
    assert repr(parameter) in lines[0] or parameter in lines[0], lines
    assert not (tmp_path / 'bag').exists()


def test_formation_sim_refuses_a_bad_file_by_parameter(tmp_path: Path) -> None:
    """No file, or a file that is not a formation: one line naming formation_file, exit 2."""
    pytest.importorskip('rclpy')
    env = node_environment(pick_test_domain(DOMAIN_ENV))
    for given in ([], ['-p', f'formation_file:={REPO / "config" / "default.yaml"}'],
                  ['-p', f'formation_file:={tmp_path / "none.yaml"}']):
        proc = subprocess.run([sys.executable, '-m', 'formation_keeper.nodes.formation_sim',
                               '--ros-args', *given], env=env,
                              capture_output=True, text=True, timeout=60)
        output = proc.stdout + proc.stderr
        assert proc.returncode == 2, output
        assert "'formation_file'" in output and 'Traceback' not in output, output


# ------------------------------------------------------------------- analyze of a bag
def _pose(x: float, y: float, t: float) -> Any:
    from formation_keeper.nodes import conversions as conv
    return conv.pose_stamped(np.array([x, y]), 0.0, t, 'world')


def test_analyze_a_synthetic_formation_bag(tmp_path: Path) -> None:
    """
    Two followers written with the package's bag writer: f1 reaches its place at t = 5 s and
    stays, f2 stays 0.3 m off on every link. Metrics per follower and for the formation (the
    worst follower), and the plot.
    """
    pytest.importorskip('rclpy')
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from formation_keeper.analysis.report import analyze
    from formation_keeper.bag.writer import BagWriter
    leaders = {'l1': (0.0, 0.0), 'l2': (0.0, 4.0), 'l3': (-3.4641, 2.0)}
    f1_target = np.array([3.4641, 2.0])
    f2_target = np.array([3.4641, -2.0])
    configs = {
        'f1': {'neighbor_names': ['l1', 'l2', 'l3'], 'desired_distances': [4.0, 4.0, 6.9282],
               'nominal_neighbor_positions': [0.0, 0.0, 0.0, 4.0, -3.4641, 2.0]},
        'f2': {'neighbor_names': ['l1', 'l2', 'f1'], 'desired_distances': [4.0, 6.9282, 4.0],
               'nominal_neighbor_positions': [0.0, 0.0, 0.0, 4.0, 3.4641, 2.0]},
    }
    bag = tmp_path / 'bag'
    t0 = 1_000.0
    with BagWriter(bag) as writer:
        for name in list(leaders) + list(configs):
            writer.add_topic(f'/truth/{name}', 'geometry_msgs/msg/PoseStamped')
        for ns, cfg in configs.items():
            writer.add_topic(f'/{ns}/supervisor/config', 'std_msgs/msg/String')
            writer.write(f'/{ns}/supervisor/config',
                         serialize_message(String(data=yaml.safe_dump(cfg))), int(t0 * 1e9))
        for i in range(401):   # 20 s at 20 Hz, everyone moving at 0.2 m/s along +x
            t = 0.05 * i
            places = {**leaders,
                      'f1': f1_target + [2.0 * max(0.0, 1.0 - t / 5.0), 0.0],
                      'f2': f2_target + [0.0, -0.3]}
            for name, (x, y) in places.items():
                writer.write(f'/truth/{name}', serialize_message(_pose(x + 0.2 * t, y, t0 + t)),
                             int((t0 + t) * 1e9))
    metrics = analyze(bag, tmp_path / 'out')
    followers = metrics['followers']
    assert set(followers) == {'f1', 'f2'}
    assert followers['f1']['converged'] and followers['f1']['convergence_time_s'] == \
        pytest.approx(5.0, abs=0.2)
    assert followers['f1']['final_range_error_m'] < 1e-3
    assert followers['f1']['final_target_distance_m'] < 1e-3
    assert not followers['f2']['converged']
    assert followers['f2']['final_target_distance_m'] == pytest.approx(0.3, abs=0.05)
    assert 'error' in followers['f2']['replay']      # no input log, no ranges: said
    total = metrics['formation']
    assert total['followers'] == 2 and total['followers_converged'] == 1
    assert total['slowest_follower'] == 'f2'
    assert total['final_range_error_m'] == pytest.approx(followers['f2']['final_range_error_m'])
    saved = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert saved['formation']['slowest_follower'] == 'f2'
    assert (tmp_path / 'out' / 'analysis.png').stat().st_size > 10_000


# ------------------------------------------------------------------------- live over DDS
def _reduced_formation(path: Path, path_segments: list[float] | None = None) -> Path:
    """six_robots.yaml reduced to f1 and f2, starting 3 m from their targets, straight."""
    doc = _sections()
    truth = doc['/**/neighbor_sim']['ros__parameters']
    truth.update(follower_names=['f1', 'f2'],
                 follower_positions=[23.4641 + 3.0, 12.0, 23.4641, 8.0 - 3.0],
                 follower_headings=[2.0, -2.5], follower_models=['holonomic', 'holonomic'],
                 follower_noise_std=[0.05, 0.05], path_segments=path_segments or [])
    del doc['/f3/supervisor']
    return _write(doc, path)


def _kill_if_alive(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


class _Observer(Spinner):
    """Follows every follower's commands, truth pose and truth error."""

    def __init__(self, context: Any, names: list[str]) -> None:
        from geometry_msgs.msg import PoseStamped, Twist
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import Float64
        self.node = Node('formation_observer', context=context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.commands = dict.fromkeys(names, 0)
        self.poses: dict[str, list[tuple[float, float]]] = {n: [] for n in names}
        self.errors: dict[str, list[float]] = {n: [] for n in names}
        for n in names:
            self.node.create_subscription(Twist, f'/{n}/cmd_vel',
                                          lambda m, n=n: self._count(n), 10)
            self.node.create_subscription(
                PoseStamped, f'/truth/{n}',
                lambda m, n=n: self.poses[n].append((m.pose.position.x, m.pose.position.y)), 10)
            self.node.create_subscription(Float64, f'/{n}/truth/range_error',
                                          lambda m, n=n: self.errors[n].append(m.data), 10)

    def _count(self, name: str) -> None:
        self.commands[name] += 1

    def moved(self, name: str) -> float:
        """How far the follower's truth is from its first pose received."""
        p = self.poses[name]
        return float(np.hypot(p[-1][0] - p[0][0], p[-1][1] - p[0][1])) if len(p) > 1 else 0.0

    def settled(self) -> bool:
        """Every follower commanded, moved, and its error under half its first value."""
        return all(self.commands[n] > 100 and self.moved(n) > 1.0 and len(self.errors[n]) > 10
                   and self.errors[n][-1] < 0.5 * self.errors[n][0]
                   for n in self.commands)

    def close(self) -> None:
        """Destroy the node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def test_a_reduced_formation_runs_live_and_analyze_reads_its_bag(tmp_path: Path) -> None:
    """
    Leaders and two followers (f2 ranges to f1) as real processes over DDS: each follower's
    supervisor commands, the simulator moves each follower and its error drops under half its
    first value; SIGINT stops every node cleanly and the bag is closed; ``analyze`` gives
    metrics per follower, each replayed to the bit from its own input log.
    """
    pytest.importorskip('rclpy')
    from ros_util import private_context

    from formation_keeper.analysis.report import analyze
    domain = pick_test_domain(DOMAIN_ENV)
    config = _reduced_formation(tmp_path / 'two.yaml')
    bag = tmp_path / 'bag'
    log = tmp_path / 'launcher.log'
    contexts = private_context(domain)
    context = next(contexts)
    observer = _Observer(context, ['f1', 'f2'])
    try:
        with open(log, 'w') as out:
            proc = subprocess.Popen([sys.executable, '-m', 'formation_keeper.launcher',
                                     str(config), '--bag', str(bag), '--domain-id', str(domain)],
                                    env=node_environment(domain), stdout=out,
                                    stderr=subprocess.STDOUT)
            try:
                started = time.monotonic()
                observer.spin_until(lambda: observer.settled() or proc.poll() is not None, 60.0)
                took = time.monotonic() - started
                assert observer.settled(), (
                    observer.commands, {n: observer.moved(n) for n in observer.poses},
                    {n: e[:1] + e[-1:] for n, e in observer.errors.items()},
                    log.read_text()[-3000:])
                proc.send_signal(signal.SIGINT)
                code = proc.wait(timeout=30)
            finally:
                _kill_if_alive(proc)
    finally:
        observer.close()
        next(contexts, None)
    output = log.read_text()
    assert code == 0, output[-3000:]
    for name in ('f1/supervisor', 'f2/supervisor', 'formation_sim', 'recorder'):
        assert f'[launcher] {name} stopped (exit code 0)' in output, output[-3000:]
    assert 'FAILED' not in output and 'Traceback' not in output, output[-3000:]
    assert (bag / 'metadata.yaml').exists()
    metrics = analyze(bag, tmp_path / 'analysis')
    assert set(metrics['followers']) == {'f1', 'f2'}, took
    for name, m in metrics['followers'].items():
        assert m['replay']['source'] == 'input_log', (name, m['replay'])
        assert m['replay']['reproduced'], (name, m['replay'])
        # The bag's truth (from the last supervisor's start on) shows the error dropping too.
        assert m['final_range_error_m'] < 0.8 * m['peak_range_error_m'], (name, m)
    assert metrics['formation']['followers'] == 2


@pytest.mark.soak
def test_six_robots_live_on_a_straight_path(tmp_path: Path) -> None:
    """
    The soak: config/six_robots.yaml without its arc, 90 s live with the recorder: every
    follower stays under 10 cm by the end (docs/benchmarks.md Sec. 9), every replay reproduces.
    """
    pytest.importorskip('rclpy')
    from formation_keeper.analysis.report import analyze
    doc = _sections()
    doc['/**/neighbor_sim']['ros__parameters']['path_segments'] = []
    config = _write(doc, tmp_path / 'six_straight.yaml')
    domain = pick_test_domain(DOMAIN_ENV)
    bag = tmp_path / 'bag'
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper.launcher', str(config),
                           '--duration', '90', '--bag', str(bag), '--domain-id', str(domain)],
                          env=node_environment(domain), capture_output=True, text=True,
                          timeout=240)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-3000:]
    metrics = analyze(bag, tmp_path / 'analysis', threshold=0.1)
    for name, m in metrics['followers'].items():
        assert m['converged'], (name, m)
        assert m['replay']['reproduced'], (name, m['replay'])
    assert metrics['formation']['followers_converged'] == 3
