"""
The package as a ROS 2 user gets it: built with colcon, executables found as ``ros2 run`` does.

``ros2 run PKG EXE`` (ros2cli jazzy) takes ``get_package_prefix(PKG)`` from the ament index and
runs the executable file ``<prefix>/lib/PKG/EXE``. This test builds the package in a temporary
workspace, resolves the five executables that way after ``source install/setup.bash``, starts
the supervisor from that path, feeds it ranges over DDS and receives finite commands.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest
from ros_util import pick_test_domain

ROOT = Path(__file__).resolve().parents[1]
DOMAIN_ID = str(pick_test_domain('FK_TEST_DOMAIN_ID_PACKAGE'))
EXECUTABLES = ('supervisor', 'supervisor_lifecycle', 'neighbor_sim', 'formation_sim', 'recorder',
               'range_adapter')
RESOLVE = ('import os, sys\n'
           'from ament_index_python.packages import get_package_prefix\n'
           'prefix = get_package_prefix("formation_keeper")\n'
           'for exe in sys.argv[1:]:\n'
           '    path = os.path.join(prefix, "lib", "formation_keeper", exe)\n'
           '    assert os.path.isfile(path) and os.access(path, os.X_OK), path\n'
           '    print(path)\n')


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = sys.prefix
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = DOMAIN_ID
    env.pop('PYTHONPATH', None)
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A colcon workspace with this package built into install/."""
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.fail('colcon is not installed: pip install -r requirements-test.txt')
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / 'formation_keeper'
    files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        if rel.startswith('.venv') or not (ROOT / rel).is_file():
            continue
        dest = src / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, dest)
    proc = subprocess.run([str(colcon), 'build', '--packages-select', 'formation_keeper'],
                          cwd=ws, env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws


def _in_workspace(ws: Path, command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['bash', '-c', f'source install/setup.bash && {command}'], cwd=ws,
                          env=_env(), capture_output=True, text=True, timeout=60)


def _resolve(ws: Path, *exes: str) -> list[str]:
    """Paths of ``exes`` as ros2 run finds them, in the sourced workspace."""
    script = ws / 'resolve.py'
    script.write_text(RESOLVE)
    proc = _in_workspace(ws, f'{sys.executable} {script} ' + ' '.join(exes))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_executables_resolve_through_the_ament_index(workspace: Path) -> None:
    """get_package_prefix + lib/formation_keeper/<exe>, exactly as ros2 run looks them up."""
    paths = _resolve(workspace, *EXECUTABLES)
    assert [Path(p).name for p in paths] == list(EXECUTABLES)
    assert all(str(workspace / 'install') in p for p in paths)
    share = workspace / 'install' / 'formation_keeper' / 'share' / 'formation_keeper'
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'default.yaml').is_file()


def test_installed_supervisor_turns_ranges_into_finite_commands(workspace: Path) -> None:
    """Start the installed supervisor, publish ranges, receive finite cmd_vel."""
    exe = _resolve(workspace, 'supervisor')[0]
    params = workspace / 'install' / 'formation_keeper' / 'share' / 'formation_keeper' / \
        'config' / 'default.yaml'
    child = subprocess.Popen(['bash', '-c', f'source install/setup.bash && exec {exe} '
                              f'--ros-args --params-file {params} -p dwell_time_check:=false'],
                             cwd=workspace, env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from geometry_msgs.msg import Twist
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Range
    context = Context()
    rclpy.init(context=context, domain_id=int(DOMAIN_ID))
    commands: list[Twist] = []
    try:
        node = rclpy.create_node('feeder', context=context)
        pubs = [node.create_publisher(Range, f'range/{n}', qos_profile_sensor_data)
                for n in ('n1', 'n2', 'n3')]
        node.create_subscription(Twist, 'cmd_vel', commands.append, 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 45.0
        nonzero = 0
        while time.monotonic() < deadline and nonzero < 20:
            for pub, value in zip(pubs, (6.0, 5.5, 7.0)):
                msg = Range()
                msg.range = value
                msg.min_range = 0.05
                msg.max_range = 100.0
                msg.header.stamp = node.get_clock().now().to_msg()
                pub.publish(msg)
            executor.spin_once(timeout_sec=0.02)
            nonzero = sum(1 for c in commands if abs(c.linear.x) + abs(c.linear.y) > 0)
        assert nonzero >= 20, f'only {len(commands)} commands, {nonzero} non-zero'
        for c in commands:
            assert math.isfinite(c.linear.x) and math.isfinite(c.linear.y)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        child.send_signal(signal.SIGINT)
        try:
            out, _ = child.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            child.kill()
            out, _ = child.communicate()
    assert child.returncode == 0, out
