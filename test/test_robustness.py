"""Robust ranges, the watchdog, time jumps, determinism and the acceptance figures of defaults."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile, SupervisorConfig
from formation_keeper.core.gate import RangeGate
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Command, Status

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ScenarioFile.load(ROOT / 'config' / 'default.yaml')


def test_gate_rejects_nlos_outliers_and_counts_them() -> None:
    """Positive excess ranges of 0.5-3 m are gated; line-of-sight samples pass."""
    rng = np.random.default_rng(0)
    gate = RangeGate()
    rejected = 0
    outliers = 0
    for i in range(3000):
        t = i * 0.02
        truth = 5.0 + 0.3 * math.sin(0.2 * t)
        y = truth + rng.normal(0, 0.05)
        is_outlier = rng.random() < 0.1
        if is_outlier:
            y += rng.uniform(0.8, 3.0)
            outliers += 1
        held = gate.offer(t, y)
        if held is None:
            rejected += 1
            assert is_outlier, 'a line-of-sight sample was gated'
    assert gate.gated == rejected
    assert rejected >= 0.97 * outliers


def test_gate_accepts_a_lasting_jump_after_reset_count() -> None:
    """A real jump (e.g. a neighbour replaced) is adopted after reset_count rejections."""
    gate = RangeGate(reset_count=10)
    for i in range(100):
        gate.offer(i * 0.02, 5.0)
    results = [gate.offer(2.0 + i * 0.02, 9.0) for i in range(12)]
    assert results[:9] == [None] * 9
    assert results[9] == pytest.approx(9.0)
    assert results[10] == pytest.approx(9.0)
    assert gate.resets == 1


def feed(sup: Supervisor, t: float, ranges: list[float]) -> None:
    """Offer one sample per link at time t."""
    for i, y in enumerate(ranges):
        sup.add_range(i, t, y)


def test_invalid_ranges_are_discarded_and_counted() -> None:
    """NaN, Inf, negative, zero and beyond max_range never reach the estimator."""
    sup = Supervisor(DEFAULT.supervisor)
    for t in np.arange(0, 2, 0.02):
        feed(sup, float(t), [6.0, 5.5, 7.0])
        for bad in (math.nan, math.inf, -math.inf, -1.0, 0.0, 1e6):
            assert sup.add_range(1, float(t), bad) == 'invalid'
        cmd = sup.update(float(t))
        assert np.all(np.isfinite(cmd.velocity))
    assert sup.links[1].invalid == 6 * 100
    assert sup.links[0].invalid == 0


def test_out_of_order_samples_are_refused() -> None:
    """A sample older than the link's last one is counted and ignored."""
    sup = Supervisor(DEFAULT.supervisor)
    feed(sup, 1.0, [6.0, 5.5, 7.0])
    assert sup.add_range(0, 0.5, 6.1) == 'out_of_order'
    assert sup.links[0].out_of_order == 1


def test_stale_link_stops_the_robot_and_resumes() -> None:
    """A silent link gives zero commands within stale_timeout + one period; it recovers."""
    cfg = DEFAULT.supervisor
    sup = Supervisor(cfg)
    statuses = []
    t = 0.0
    dt = 1.0 / cfg.control_rate
    for tick in range(500):
        t = tick * dt
        silent = 4.0 <= t < 6.0
        ranges = [6.0, 5.5, 7.0] if not silent else [6.0, math.nan, 7.0]
        cmd = sup.update(t, np.array(ranges))
        statuses.append((t, cmd.status, float(np.linalg.norm(cmd.velocity))))
    stale = [(t, s, v) for t, s, v in statuses if s == Status.STALE]
    assert stale, 'never went stale'
    first = stale[0][0]
    assert first <= 4.0 + cfg.stale_timeout + dt + 1e-9
    assert all(v == 0.0 for _, _, v in stale)
    after = [s for t, s, _ in statuses if t > 6.0 + dt]
    assert after and all(s == Status.OK for s in after)


def test_time_going_backwards_resets() -> None:
    """A looping bag or restarted sim clock: reset, report, no NaN."""
    sup = Supervisor(DEFAULT.supervisor)
    for tick in range(100):
        sup.update(tick * 0.02, np.array([6.0, 5.5, 7.0]))
    cmd = sup.update(0.5, np.array([6.0, 5.5, 7.0]))
    assert cmd.status == Status.TIME_RESET and sup.time_resets == 1
    assert sup.update(0.52, np.array([6.0, 5.5, 7.0])).status == Status.WAITING
    for tick in range(27, 100):
        cmd = sup.update(tick * 0.02, np.array([6.0, 5.5, 7.0]))
        assert np.all(np.isfinite(cmd.velocity))
    assert cmd.status == Status.OK


def test_runs_are_deterministic() -> None:
    """Same seed, same result, to the bit."""
    a = simulate(DEFAULT.scenario, DEFAULT.supervisor, 10.0)
    b = simulate(DEFAULT.scenario, DEFAULT.supervisor, 10.0)
    np.testing.assert_array_equal(a.agent0, b.agent0)
    c = simulate(DEFAULT.scenario, DEFAULT.supervisor, 10.0, seed=99)
    assert not np.array_equal(a.agent0, c.agent0)


def test_defaults_meet_the_standard_triangle_figures() -> None:
    """Defaults, 5 cm noise at 50 Hz, full-circle heading, 8 m away: <= 20 s, <= 2 cm, <= 2x."""
    for heading, seed in ((2.0, 1), (-2.5, 2), (0.0, 3), (4.0, 4)):
        scn = dataclasses.replace(DEFAULT.scenario, agent0_heading=heading, seed=seed)
        m = simulate(scn, DEFAULT.supervisor, 60.0).metrics
        assert m['initial_range_error_m'] > 7.5
        assert m['converged'] and m['convergence_time_s'] <= 20.0, m
        assert m['steady_rms_range_error_m'] <= 0.02, m
        assert m['peak_range_error_m'] <= 2.0 * m['initial_range_error_m'], m



@pytest.mark.parametrize('duration', [
    pytest.param(180.0, id='reduced-3min'),
    pytest.param(600.0, id='full-10min', marks=pytest.mark.soak),
])
def test_defaults_hold_under_nlos_and_dropouts(duration: float) -> None:
    """5 % NLOS outliers (+0.5-3 m) and 20 % dropouts: steady RMS <= 5 cm, outliers gated."""
    scn = dataclasses.replace(DEFAULT.scenario, outlier_rate=0.05, dropout_rate=0.2, seed=5)
    m = simulate(scn, DEFAULT.supervisor, duration).metrics
    assert m['steady_rms_range_error_m'] <= 0.05, m
    expected_outliers = 0.05 * 0.8 * 3 * 50 * duration
    assert m['gated_samples'] >= 0.8 * expected_outliers, m


def test_core_does_not_import_rclpy() -> None:
    """The core is numpy/scipy only: importing all of it pulls in no rclpy or messages."""
    code = ('import sys, formation_keeper.core.supervisor, formation_keeper.core.simulate, '
            'formation_keeper.core.config, formation_keeper.core.metrics\n'
            'bad = [m for m in sys.modules if m.startswith(("rclpy", "sensor_msgs", '
            '"geometry_msgs", "std_msgs"))]\nassert not bad, bad')
    subprocess.run([sys.executable, '-c', code], check=True, cwd=ROOT, timeout=60)


def test_simulate_cli_writes_metrics_series_and_plot(tmp_path: Path) -> None:
    """formation-keeper simulate CONFIG --duration --out writes the three artefacts."""
    import json
    proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'simulate',
                           str(ROOT / 'config' / 'default.yaml'), '--duration', '30',
                           '--out', str(tmp_path), '--seed', '3', '--threshold', '0.1'],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    for key in ('converged', 'convergence_time_s', 'threshold_m', 'initial_range_error_m',
                'peak_range_error_m', 'final_range_error_m', 'steady_rms_range_error_m',
                'switches', 'gated_samples', 'duration_s', 'ghat_stayed_in_parameter_set'):
        assert key in metrics
    assert metrics['threshold_m'] == 0.1 and metrics['converged']
    header = (tmp_path / 'timeseries.csv').read_text().splitlines()[0].split(',')
    assert {'t', 'x0', 'y0', 'range_error', 'ux', 'uy'} <= set(header)
    assert (tmp_path / 'plot.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_supervisor_config_is_frozen() -> None:
    """Configuration objects are immutable."""
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.supervisor.max_speed = 3.0  # type: ignore[misc]
    assert isinstance(DEFAULT.supervisor, SupervisorConfig)


def test_gate_survives_bursts_of_samples_at_receipt_time() -> None:
    """Two samples received microseconds apart (DDS batching) must not fling the tracker."""
    rng = np.random.default_rng(1)
    gate = RangeGate()
    t = 0.0
    gated = 0
    for i in range(3000):
        t += 0.02 if i % 7 else 0.00001  # every 7th sample arrives right after the previous
        truth = 6.0 + 1.5 * math.sin(0.3 * t)
        if gate.offer(t, truth + rng.normal(0, 0.05)) is None:
            gated += 1
    assert gated == 0


def test_recovery_after_a_lost_link_does_not_overshoot() -> None:
    """
    Link n2 silent for 5 s while the formation moves on: on return the error only shrinks.

    The robot stands still during the outage; the estimator, frozen, did not see the
    formation move, so on resume Z_1 b is shifted by the jump of e. Without the shift the
    error grew from 1.6 m to about 3 m after the link returned.
    """
    def silence(times: np.ndarray, links: np.ndarray, off: np.ndarray) -> np.ndarray:
        off = off.copy()
        off[(links == 1) & (times > 40.0) & (times < 45.0)] = np.nan
        return off

    res = simulate(DEFAULT.scenario, DEFAULT.supervisor, 90.0, range_hook=silence)
    t, err = res.t, res.range_error
    assert err[np.searchsorted(t, 39.9)] < 0.05
    stale = [s for s, tt in zip(res.status, t) if 40.0 < tt < 45.0]
    assert stale.count('stale') > 0.8 * len(stale)
    resume = np.searchsorted(t, 45.1)
    assert err[resume:].max() <= 1.05 * err[resume], (err[resume], err[resume:].max())
    back = t[resume + np.nonzero(err[resume:] < 0.05)[0][0]]
    assert back - 45.0 < 12.0, back


def test_an_outage_is_not_a_manoeuvre() -> None:
    """
    After n2's 5 s outage the station schedule closes the jump on its tracking gains without
    counting a manoeuvre or lengthening its memory, and is back on the fine gains soon after.

    Before, the jump counted as a manoeuvre once per tick while the links' sampling bound
    climbed back from the 5 s gap (three ticks: memory 64), and the fine gains came back only
    after more than a minute (a fresh-clone run of ``test_lost_link`` took 59 s).
    """
    def silence(times: np.ndarray, links: np.ndarray, off: np.ndarray) -> np.ndarray:
        off = off.copy()
        off[(links == 1) & (times > 40.0) & (times < 45.0)] = np.nan
        return off

    modes: list[tuple[float, str]] = []

    class Recorder(Supervisor):
        def update(self, t: float, ranges: np.ndarray | None = None) -> Command:
            out = super().update(t, ranges)
            modes.append((t, self.schedule.mode))
            return out

    for seed in (0, 4):
        modes.clear()
        sup = Recorder(DEFAULT.supervisor)
        simulate(DEFAULT.scenario, DEFAULT.supervisor, 90.0, seed=seed, controller=sup,
                 range_hook=silence)
        schedule = sup.schedule
        assert {m for t, m in modes if 39.0 < t < 40.0} == {'fine'}, seed
        assert schedule.manoeuvres == 0, (seed, schedule.manoeuvres)   # type: ignore[attr-defined]
        assert schedule._memory == 1.0, seed                          # type: ignore[attr-defined]
        after = [(t, m) for t, m in modes if t > 45.0 and m != 'fine']
        assert after and after[0][1] == 'track', after[:3]
        back = next(t for t, m in modes if t > after[-1][0])
        assert back - 45.0 < 40.0, (seed, back)


def test_a_gap_is_not_a_sample_period() -> None:
    """
    A 5 s gap moves a 50 Hz link's period estimate by at most GAP_FACTOR periods' worth; a link
    that slows to 1 Hz for good is still followed within a few samples.
    """
    gate = RangeGate()
    t = 0.0
    for _ in range(200):
        t += 0.02
        gate.offer(t, 5.0)
    assert gate.period == pytest.approx(0.02)
    gate.offer(t + 5.0, 5.0)
    assert gate.period < 0.04, gate.period
    t += 5.0
    for _ in range(20):
        t += 1.0
        gate.offer(t, 5.0)
    assert 0.8 < gate.period <= 1.0, gate.period


def test_stamps_refuse_resends_and_adopt_a_restarted_clock() -> None:
    """Header stamps not newer than the last are refused; a run of them means a new clock."""
    sup = Supervisor(DEFAULT.supervisor)
    assert sup.add_range(0, 1.00, 6.0, stamp=100.0) == 'accepted'
    assert sup.add_range(0, 1.02, 6.0, stamp=100.0) == 'out_of_order'     # duplicate
    assert sup.add_range(0, 1.04, 6.0, stamp=99.9) == 'out_of_order'      # late resend
    assert sup.add_range(0, 1.06, 6.0, stamp=100.02) == 'accepted'
    verdicts = [sup.add_range(0, 1.1 + 0.02 * i, 6.0, stamp=5.0 + 0.02 * i) for i in range(12)]
    assert verdicts[:10] == ['out_of_order'] * 10 and verdicts[10] == 'accepted'
    assert sup.add_range(1, 1.0, 5.0) == 'accepted'                       # no stamp: no check
    assert sup.links[0].out_of_order == 12
