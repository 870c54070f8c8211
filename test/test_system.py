"""
System tests: the launcher's processes (simulator, supervisor, recorder) on the default scenario.

The launcher runs as a subprocess (``python -m formation_keeper.launcher``) in a domain of these
tests' own (``FK_TEST_DOMAIN_ID_SYSTEM``, else a free one: ``ros_util.pick_test_domain``) with
localhost discovery; it prints the truth-based range error, which is what these tests read. The
default scenario's plain live run (it converges, stops cleanly, closes its bag) is tested on the
run that test_bag_tools records, not on one of its own.
"""

from __future__ import annotations

from pathlib import Path
import re
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')

from ros_util import node_environment, pick_test_domain  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
# The module's own domain: $DOMAIN_ENV, else a free one (another run of the suite may be on).
DOMAIN_ENV = 'FK_TEST_DOMAIN_ID_SYSTEM'
DOMAIN_ID = pick_test_domain(DOMAIN_ENV)
HAVE_RECORDER = (REPO / 'formation_keeper' / 'nodes' / 'recorder.py').exists()
CONVERGED = 0.1        # m, truth range error
FINAL = re.compile(r'\[launcher\] final range error ([0-9.eE+-]+) m')


def _environment() -> dict[str, str]:
    return node_environment(DOMAIN_ID)


def _launcher_argv(duration: float, bag: Path | None, *extra: str,
                   config: Path = CONFIG) -> list[str]:
    argv = [sys.executable, '-m', 'formation_keeper.launcher', str(config),
            '--duration', str(duration), '--domain-id', str(DOMAIN_ID), *extra]
    if bag is None:
        argv.append('--no-record')
    else:
        argv += ['--bag', str(bag)]
    return argv


def _bag(tmp_path: Path) -> Path | None:
    return tmp_path / 'bag' if HAVE_RECORDER else None


# Topics every bag of the stack must hold.
BAG_TOPICS = ('/cmd_vel', '/truth/range_error', '/range/n1', '/diagnostics')


def _check_bag(bag: Path | None) -> None:
    if bag is None:
        return
    metadata = bag / 'metadata.yaml'
    assert metadata.exists(), 'the bag was not closed'
    text = metadata.read_text()
    for topic in BAG_TOPICS:
        assert topic in text, topic


def _stopped_cleanly(output: str, bag: Path | None) -> None:
    names = ['supervisor', 'neighbor_sim'] + (['recorder'] if bag is not None else [])
    for name in names:
        assert f'[launcher] {name} stopped (exit code 0)' in output, output[-3000:]
    assert 'FAILED' not in output, output[-3000:]
    assert 'Traceback' not in output, output[-3000:]


def _launch_and_converge(duration: float, bag: Path | None, timeout: float,
                         config: Path = CONFIG) -> None:
    """Run the launcher: exit 0, final truth range error below CONVERGED, clean stops."""
    proc = subprocess.run(_launcher_argv(duration, bag, config=config), env=_environment(),
                          capture_output=True, text=True, timeout=timeout)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-3000:]
    match = FINAL.search(output)
    assert match, output[-3000:]
    assert float(match.group(1)) < CONVERGED, output[-3000:]
    _stopped_cleanly(output, bag)


def test_unicycle_stack_converges_with_planar_commands_and_odometry(tmp_path: Path) -> None:
    """
    config/unicycle.yaml live: a lagging differential drive with its tag ahead, the supervisor
    on odometry. It converges; the bag holds /odom; every command is linear.x and angular.z
    only; replay reproduces the commands from the input log, odometry included.
    """
    if not HAVE_RECORDER:
        pytest.skip('needs the recorder')
    from rosbags.highlevel import AnyReader

    from formation_keeper.analysis.replay import replay
    bag = tmp_path / 'bag'
    _launch_and_converge(40.0, bag, 120.0, REPO / 'config' / 'unicycle.yaml')
    commands = odometry = 0
    with AnyReader([bag]) as reader:
        wanted = [c for c in reader.connections if c.topic in ('/cmd_vel', '/odom')]
        assert {c.topic for c in wanted} == {'/cmd_vel', '/odom'}
        for connection, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == '/odom':
                odometry += 1
                assert msg.child_frame_id == 'base_link' and msg.header.frame_id == 'odom'
                continue
            commands += 1
            assert (msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y) == (0, 0, 0, 0)
    assert commands > 500 and odometry > 500, (commands, odometry)
    result = replay(bag)
    assert result.summary['reproduced'], result.summary


def test_launcher_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    """SIGINT to the launcher mid-run: every node stops, the bag is closed, exit code 0."""
    bag = _bag(tmp_path)
    log = tmp_path / 'launcher.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen(_launcher_argv(120.0, bag), env=_environment(), stdout=out,
                                stderr=subprocess.STDOUT)
        try:
            # Wait for the run, and for the recorder to have subscribed to every topic the bag
            # is checked for (it re-scans the graph every second; on a loaded host discovery
            # can take longer than any fixed window), then a second of messages.
            wanted = ['[launcher] simulation running', 'control running'] + [
                f'subscribed to {topic} ' for topic in BAG_TOPICS]
            end = time.monotonic() + 60.0
            while time.monotonic() < end and proc.poll() is None:
                text = log.read_text()
                if all(w in text for w in wanted):
                    break
                time.sleep(0.1)
            text = log.read_text()
            assert proc.poll() is None and all(w in text for w in wanted), text[-3000:]
            time.sleep(1.0)
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    output = log.read_text()
    assert code == 0, output[-3000:]
    assert '[launcher] stopped by SIGINT' in output
    _stopped_cleanly(output, bag)
    _check_bag(bag)


def test_launch_in_sim_time(tmp_path: Path) -> None:
    """time_scale 4: /clock from the simulator, use_sim_time elsewhere; still converges."""
    proc = subprocess.run(_launcher_argv(40.0, None, '--time-scale', '4'), env=_environment(),
                          capture_output=True, text=True, timeout=60)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-3000:]
    assert 'use_sim_time:=true' in output and 'publish_clock:=true' in output
    match = FINAL.search(output)
    assert match, output[-3000:]
    assert float(match.group(1)) < CONVERGED, output[-3000:]
    _stopped_cleanly(output, None)
