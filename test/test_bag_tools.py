"""
A recorded launcher run through the bag tools: the run converges and closes its bag, replay
reproduces it, analyze measures it, and bad inputs get one clear line and a non-zero exit.
"""

from __future__ import annotations

import json
from pathlib import Path
import re
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from ros_util import node_environment, pick_test_domain  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'default.yaml'
# Simulated seconds of the recorded run.
RUN_S = 40.0
DOMAIN_ID = pick_test_domain('FK_TEST_DOMAIN_ID_BAGTOOLS')


def _env() -> dict[str, str]:
    return node_environment(DOMAIN_ID)


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'formation_keeper', *args], cwd=REPO,
                          env=_env(), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def recorded_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """
    A bag of a 40 s launcher run of the default scenario.

    Live runs of this scenario have taken 15.6-29.9 s to converge to 5 cm, longer on a loaded
    machine (one full-suite run measured 0.12 m left after 25 s): 40 s, as the demo runs,
    leaves the margin a 25 s run did not.
    """
    bag = tmp_path_factory.mktemp('run') / 'bag'
    proc = _cli('launch', str(CONFIG), '--duration', str(RUN_S), '--bag', str(bag),
                '--domain-id', str(DOMAIN_ID), timeout=150)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert (bag / 'metadata.yaml').exists()
    (bag.parent / 'launch.log').write_text(proc.stdout + proc.stderr)
    return bag


# The launcher's last line on the truth, and the topics every bag of the stack must hold.
FINAL = re.compile(r'\[launcher\] final range error ([0-9.eE+-]+) m')
BAG_TOPICS = ('/cmd_vel', '/truth/range_error', '/range/n1', '/diagnostics')


def test_the_launch_converged_stopped_cleanly_and_closed_its_bag(recorded_bag: Path) -> None:
    """
    The default scenario live, 1x (the fixture's run): the truth range error ends below
    0.1 m, every node stopped with exit code 0, and the bag was closed with the stack's topics.
    """
    output = (recorded_bag.parent / 'launch.log').read_text()
    match = FINAL.search(output)
    assert match, output[-3000:]
    assert float(match.group(1)) < 0.1, output[-3000:]
    for name in ('supervisor', 'neighbor_sim', 'recorder'):
        assert f'[launcher] {name} stopped (exit code 0)' in output, output[-3000:]
    assert 'FAILED' not in output and 'Traceback' not in output, output[-3000:]
    text = (recorded_bag / 'metadata.yaml').read_text()
    for topic in BAG_TOPICS:
        assert topic in text, topic


def test_replay_with_recorded_parameters_reproduces_the_commands(recorded_bag: Path,
                                                                 tmp_path: Path) -> None:
    """The determinism check: same inputs, same parameters, the very same commands."""
    proc = _cli('replay', str(recorded_bag), '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / 'replay.json').read_text())
    assert summary['source'] == 'input_log'
    assert summary['parameters'] == 'recorded'
    assert summary['reproducible'] and summary['reproduced'], summary
    assert summary['ticks'] > 20 * 50
    assert summary['max_command_difference_mps'] == 0.0
    header = (tmp_path / 'replay.csv').read_text().splitlines()[0].split(',')
    assert {'t', 'vx', 'recorded_vx', 'monitor_signal', 'ghat_0', 'e_0', 'e_hat_0'} <= set(header)
    assert (tmp_path / 'replay.png').stat().st_size > 10_000


def test_replay_with_other_parameters_shows_what_they_would_command(recorded_bag: Path,
                                                                    tmp_path: Path) -> None:
    """Other parameters: a different command history, no claim of reproduction."""
    params = tmp_path / 'slow.yaml'
    params.write_text(CONFIG.read_text().replace('max_speed: 2.0', 'max_speed: 0.5'))
    proc = _cli('replay', str(recorded_bag), '--params', str(params), '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / 'replay.json').read_text())
    assert summary['parameters'] == str(params)
    assert summary['max_command_difference_mps'] > 0.1


def test_analyze_measures_the_run_from_truth(recorded_bag: Path, tmp_path: Path) -> None:
    """metrics.json with the simulate keys from truth poses, and the plot."""
    proc = _cli('analyze', str(recorded_bag), '--out', str(tmp_path), '--threshold', '0.1')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['metrics_source'] == 'truth'
    assert metrics['final_range_error_m'] < 0.1
    assert metrics['initial_range_error_m'] > 5.0
    assert metrics['switches'] > 0
    # Converged to 0.1 m within 30 s: live demo runs of this config have reached 5 cm in
    # 15.6-29.9 s. A fixed bound, not the run's length.
    assert 5.0 < metrics['convergence_time_s'] < 30.0, metrics
    assert metrics['duration_s'] < RUN_S + 5.0
    assert (tmp_path / 'analysis.png').stat().st_size > 20_000


def test_rosbags_reads_the_input_log(recorded_bag: Path) -> None:
    """The independent reader sees the supervisor's topics with their types."""
    from rosbags.rosbag2 import Reader
    with Reader(recorded_bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types['/supervisor/inputs'] == 'std_msgs/msg/Float64MultiArray'
    assert types['/supervisor/config'] == 'std_msgs/msg/String'
    assert types['/cmd_vel'] == 'geometry_msgs/msg/Twist'


@pytest.mark.parametrize('command', ['replay', 'analyze', 'salvage', 'play'])
def test_missing_path_is_a_clear_error(command: str, tmp_path: Path) -> None:
    """A missing bag: one line, exit 2, no traceback."""
    extra = ['--out', str(tmp_path / 'o')] if command in ('replay', 'analyze') else []
    proc = _cli(command, str(tmp_path / 'nope'), *extra)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'does not exist' in proc.stderr and 'Traceback' not in proc.stderr


def test_foreign_and_truncated_files_are_clear_errors(recorded_bag: Path,
                                                      tmp_path: Path) -> None:
    """Not MCAP, a cut MCAP, a bag without range topics: clear messages, exit 2."""
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'this is not a bag' * 10)
    proc = _cli('analyze', str(junk), '--out', str(tmp_path / 'o'))
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr, proc.stderr
    mcap = next(recorded_bag.glob('*.mcap'))
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    proc = _cli('replay', str(cut), '--out', str(tmp_path / 'o'))
    assert proc.returncode == 2 and 'salvage' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr
    from formation_keeper.bag.writer import BagWriter
    empty = tmp_path / 'no_ranges'
    writer = BagWriter(empty)
    writer.close()
    params = tmp_path / 'p.yaml'
    params.write_text(CONFIG.read_text())
    proc = _cli('replay', str(empty), '--params', str(params), '--out', str(tmp_path / 'o'))
    assert proc.returncode == 2 and 'no range topics' in proc.stderr, proc.stderr


def test_analyze_says_when_the_replay_fails(tmp_path: Path) -> None:
    """A malformed input log: metrics from truth still, and a warning instead of silence."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, String
    import yaml

    from formation_keeper.bag.writer import BagWriter
    from formation_keeper.core.config import load_params_file
    params = load_params_file(CONFIG)['supervisor']
    writer = BagWriter(tmp_path / 'bad_log')
    writer.add_topic('/supervisor/config', 'std_msgs/msg/String')
    writer.add_topic('/supervisor/inputs', 'std_msgs/msg/Float64MultiArray')
    writer.write('/supervisor/config', serialize_message(String(data=yaml.safe_dump(params))), 1)
    writer.write('/supervisor/inputs',
                 serialize_message(Float64MultiArray(data=[1.0, 2.0, 3.0])), 2)
    for name in ('agent0', 'n1', 'n2', 'n3'):
        writer.add_topic(f'/truth/{name}', 'geometry_msgs/msg/PoseStamped')
        for k in range(20):
            pose = PoseStamped()
            pose.header.stamp.sec = k
            pose.pose.position.x = float(k) if name == 'agent0' else 10.0 + k
            writer.write(f'/truth/{name}', serialize_message(pose), 10 + k)
    writer.close()
    proc = _cli('analyze', str(tmp_path / 'bad_log'), '--out', str(tmp_path / 'o'))
    assert proc.returncode == 0, proc.stderr
    assert 'warning: no replay' in proc.stderr and 'input-log record' in proc.stderr
    metrics = json.loads((tmp_path / 'o' / 'metrics.json').read_text())
    assert metrics['metrics_source'] == 'truth' and 'error' in metrics['replay']


def test_replay_reads_batched_and_per_tick_input_logs_alike(tmp_path: Path) -> None:
    """
    The same ticks logged one record per message (logs before batching) and in batches of
    several records (the node's inputs_period) replay to the same commands, to the bit; so do
    ticks at the ranges' arrival times (tick_on_range), not on a grid.
    """
    import numpy as np
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String
    import yaml

    from formation_keeper.analysis.replay import replay
    from formation_keeper.bag.writer import BagWriter
    from formation_keeper.core.config import load_params_file, SupervisorConfig
    from formation_keeper.core.inputbatch import BATCH_LABEL, join_records
    from formation_keeper.core.inputlog import encode_inputs
    from formation_keeper.core.supervisor import Supervisor
    params = {**load_params_file(CONFIG)['supervisor'], 'error_hold': 'latest'}
    sup = Supervisor(SupervisorConfig.from_params(params))
    rng = np.random.default_rng(5)
    ranges = np.array([7.0, 9.0, 8.0])
    records = []
    t = 0.0
    for k in range(300):                    # a tick at each range's arrival, 3 links
        t += float(rng.uniform(0.001, 0.012))
        sample = (k % 3, t, float(ranges[k % 3] + rng.normal(0.0, 0.05)), 1.0 + 0.01 * k)
        sup.add_range(*sample)
        cmd = sup.update(t)
        records.append(encode_inputs(t, k, cmd.velocity, cmd.status, [sample]))
    assert cmd.status == 'ok'
    config = serialize_message(String(data=yaml.safe_dump(params)))
    summaries = []
    for batch in (1, 7):
        writer = BagWriter(tmp_path / f'log_{batch}')
        writer.add_topic('/supervisor/config', 'std_msgs/msg/String')
        writer.add_topic('/supervisor/inputs', 'std_msgs/msg/Float64MultiArray')
        writer.write('/supervisor/config', config, 1)
        for j in range(0, len(records), batch):
            chunk = records[j:j + batch]
            msg = Float64MultiArray(data=chunk[0])
            if batch > 1:
                data = join_records(chunk)
                msg = Float64MultiArray(data=data, layout=MultiArrayLayout(dim=[
                    MultiArrayDimension(label=BATCH_LABEL, size=len(chunk),
                                        stride=len(data))]))
            writer.write('/supervisor/inputs', serialize_message(msg), 2 + j)
        writer.close()
        result = replay(tmp_path / f'log_{batch}')
        summaries.append(result.summary)
        assert result.summary['ticks'] == 300
        assert result.summary['reproduced'], result.summary
        assert result.summary['max_command_difference_mps'] == 0.0
    assert summaries[0] == {**summaries[1], 'bag': summaries[0]['bag']}
