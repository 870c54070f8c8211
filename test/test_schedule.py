"""The station gain schedule as a state machine, driven by synthetic offset estimates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from formation_keeper.core.discretisation import Gains
from formation_keeper.core.schedule import StationSchedule

H = 0.02


def _gains(margin: float, rate: float) -> Gains:
    return Gains(2, margin, rate, H)


def _schedule(track: bool = True, fine: bool = True, drift_time: float = 0.0,
              sprint_time: float = 0.0, calm_time: float = 0.6) -> StationSchedule:
    """A station schedule; with tracking gains, sprint gains (lambda 5) for ``sprint_time``."""
    ladder = [_gains(1.0, 0.05), _gains(0.4, 0.045)] if track and fine else []
    return StationSchedule(
        _gains(0.6, 0.2), _gains(0.12, 0.04) if fine else None,
        _gains(2.5, 0.05) if track else None, enter_radius=0.2, exit_radius=0.6, hold_time=2.0,
        filter_time=1.0, track_enter_radius=1.0, track_exit_radius=2.0, track_hold_time=0.5,
        calm_time=calm_time, manoeuvre_filter_time=0.2, manoeuvre_sigmas=4.0,
        manoeuvre_radius=0.07, ladder=ladder, drift_radius=0.05, drift_time=drift_time,
        sprint=_gains(5.0, 0.05) if track else None, sprint_time=sprint_time)


def _run(s: StationSchedule, t0: float, seconds: float, offset: tuple[float, float],
         noise: float = 1e-4, saturated: bool = False) -> tuple[float, list[str]]:
    """Feed a constant offset for ``seconds``; return the end time and the modes entered."""
    modes = []
    t = t0
    for _ in range(int(round(seconds / H))):
        t += H
        if s.update(t, H, offset, saturated, lambda tau: noise):
            modes.append(s.mode)
    return t, modes


def test_way_in_tracks_then_walks_down_to_fine_when_calm() -> None:
    """Coarse -> track below 1 m, then every rung down to fine, slower rungs waiting longer."""
    s = _schedule()
    t, modes = _run(s, 0.0, 3.0, (1.5, 0.0))
    assert s.mode == 'coarse' and not modes
    s.reset()
    t, modes = _run(s, 0.0, 0.4, (0.5, 0.0))
    assert s.mode == 'coarse'                     # hold time 0.5 s not reached
    t, modes = _run(s, t, 0.2, (0.5, 0.0))
    assert modes == ['track']
    t_calm = t
    times = []
    for _ in range(60):
        t, modes = _run(s, t, 0.2, (0.0, 0.0))
        times += [(t, m) for m in modes]
    assert [m for _, m in times] == ['ladder1', 'ladder2', 'fine']
    waits = [b - a for a, b in zip([t_calm] + [x for x, _ in times], [x for x, _ in times])]
    # 0.6 s x 2.5 / lambda of the rung once calm (the first also waits for the slow filter).
    assert waits[1] == pytest.approx(1.5, abs=0.21) and waits[2] == pytest.approx(3.75, abs=0.21)
    assert s.manoeuvres == 0 and s.changes == 4


def test_saturation_keeps_the_coarse_gains() -> None:
    """No station while the command saturates."""
    s = _schedule()
    _run(s, 0.0, 3.0, (0.1, 0.0), saturated=True)
    assert s.mode == 'coarse'


def test_a_manoeuvre_on_a_slow_rung_goes_back_to_tracking_and_is_remembered() -> None:
    """A jump of the fast offset above 4 sigma (and 7 cm) -> track; the next calm lasts longer."""
    s = _schedule()
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    assert s.mode == 'fine'
    t, modes = _run(s, t, 0.5, (0.15, 0.0))
    assert modes == ['track'] and s.manoeuvres == 1
    # The memory: the tracking rung now waits four times longer before coming down.
    t0 = t
    while s.mode == 'track':
        t, _ = _run(s, t, H, (0.0, 0.0))
    assert t - t0 >= 4 * 0.6 * 0.9


def test_a_manoeuvre_sprints_then_tracks() -> None:
    """
    A manoeuvre below the tracking rung: the sprint gains for sprint_time (the tracking rung's
    calm rule waits), then track; counted as one manoeuvre and one sprint.
    """
    s = _schedule(sprint_time=1.5)
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    assert s.mode == 'fine' and not s.sprinting
    t, modes = _run(s, t, 0.5, (0.15, 0.0))
    assert modes == ['sprint'] and s.sprinting and s.manoeuvres == 1 and s.sprints == 1
    assert s.gains.margin == 5.0 and not s.below_tracking
    assert s.changes == 5               # way in, three rungs down, one change to the sprint
    ended = t
    while s.sprinting:
        ended, _ = _run(s, ended, H, (0.0, 0.0))
    # Started at the detection, within the 0.5 s window before t; lasts sprint_time.
    assert s.mode == 'track' and 1.0 - H <= ended - t <= 1.5 + H and s.changes == 6


def test_a_manoeuvre_on_the_tracking_rung_sprints_once_calm_on_station() -> None:
    """
    On the tracking rung a manoeuvre sprints, without a count in the memory, once the schedule
    has been on station (below the tracking rung) and the offset calm; not on the way in, not
    a second time before the offset has been calm again, not on resume.
    """
    approach = _schedule(sprint_time=1.5, calm_time=1000.0)  # never leaves the tracking rung
    t, modes = _run(approach, 0.0, 1.0, (0.5, 0.0))
    assert modes == ['track']               # the approach's 0.5 m: no sprint
    t, modes = _run(approach, t, 4.0, (0.0, 0.0))
    t, modes = _run(approach, t, 0.3, (0.4, 0.0))
    assert not modes and approach.sprints == 0      # calm, but not yet on station
    s = _schedule(sprint_time=1.5)
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.3, (0.15, 0.0))
    assert modes == ['sprint'] and s.manoeuvres == 1 and s.sprints == 1
    t, modes = _run(s, t, 2.0, (0.15, 0.0))     # not calm since: track, no second sprint
    assert modes == ['track'] and s.sprints == 1
    t, modes = _run(s, t, 2.5, (0.0, 0.0))      # calm again (memory 4: still tracking)
    assert not modes and s.mode == 'track'
    t, modes = _run(s, t, 0.3, (0.4, 0.0))
    assert modes == ['sprint'] and s.manoeuvres == 1 and s.sprints == 2
    assert s.resume() and s.mode == 'track' and not s.sprinting     # a resume ends it
    t, _ = _run(s, t, 1.0, (0.0, 0.0))          # calm again (the filters restarted): armed
    assert s.mode == 'track'
    assert not s.resume()                       # on the tracking rung: no change of gains
    t, modes = _run(s, t, 1.0, (0.4, 0.0))      # the outage's jump: no sprint
    assert 'sprint' not in modes and s.sprints == 2
    t, _ = _run(s, t, 3.0, (0.0, 0.0))
    s.offset_jumped()                           # a new shape: no sprint either
    t, modes = _run(s, t, 1.0, (0.4, 0.0))
    assert 'sprint' not in modes and s.sprints == 2
    t, _ = _run(s, t, 3.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.3, (0.4, 0.0))      # a manoeuvre again
    assert modes == ['sprint'] and s.sprints == 3


def _on_station_sprinting() -> tuple[StationSchedule, float]:
    s = _schedule(sprint_time=1.5)
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.3, (0.15, 0.0))
    assert modes == ['sprint']
    return s, t


def test_a_new_shape_starts_no_sprint_and_ends_one() -> None:
    """
    offset_jumped (a reshape): the jump right after is taken for a manoeuvre (to track) but
    starts no sprint, even though the slow filter is still calm for a few ticks; a sprint in
    progress ends; later manoeuvres sprint again.
    """
    s = _schedule(sprint_time=1.5)
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    assert s.mode == 'fine'
    s.offset_jumped()
    t, modes = _run(s, t, 1.0, (0.2, 0.0))
    assert 'track' in modes and 'sprint' not in modes and s.sprints == 0
    t, _ = _run(s, t, 4.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.3, (0.4, 0.0))
    assert modes == ['sprint'] and s.sprints == 1
    s.offset_jumped()
    assert s.mode == 'track' and not s.sprinting


def test_tracking_gains_alone_sprint_once_calm() -> None:
    """Without fine gains (no rung below tracking), calm on the tracking rung is the station."""
    s = _schedule(fine=False, sprint_time=1.5)
    t, modes = _run(s, 0.0, 1.0, (0.5, 0.0))
    assert modes == ['track']
    t, modes = _run(s, t, 4.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.3, (0.4, 0.0))
    assert modes == ['sprint'] and s.sprints == 1


def test_saturation_ends_a_sprint_and_starts_none() -> None:
    """A saturated command ends a sprint; a manoeuvre while saturated goes to track only."""
    s, t = _on_station_sprinting()
    t, modes = _run(s, t, H, (0.15, 0.0), saturated=True)
    assert modes == ['track'] and not s.sprinting
    calm = _schedule(sprint_time=1.5)
    t, _ = _run(calm, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(calm, t, 40.0, (0.0, 0.0))
    t, modes = _run(calm, t, 0.3, (0.15, 0.0), saturated=True)
    assert modes == ['track'] and calm.manoeuvres == 1 and calm.sprints == 0


def test_far_from_the_station_a_sprint_gives_way_to_the_papers_gains() -> None:
    """The tracking rung's exit to coarse does not wait for the sprint to end."""
    s, t = _on_station_sprinting()
    changes = s.changes
    t, modes = _run(s, t, 0.2, (20.0, 0.0))
    assert modes == ['coarse'] and not s.sprinting and s.changes == changes + 1


def test_without_a_sprint_a_manoeuvre_tracks() -> None:
    """sprint_time 0 (or no sprint gains): the schedule of the seventh session."""
    s = _schedule()
    assert 'sprint' not in s.modes
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    t, modes = _run(s, t, 0.5, (0.15, 0.0))
    assert modes == ['track'] and s.sprints == 0


def test_the_links_sampling_caps_the_sprint() -> None:
    """A cap below the sprint lambda: no sprint; a sprint in progress ends when it falls."""
    s = _schedule(sprint_time=1.5)
    t = 0.0
    for offset, seconds in (((0.5, 0.0), 1.0), ((0.0, 0.0), 40.0), ((0.15, 0.0), 0.5)):
        for _ in range(int(round(seconds / H))):
            t += H
            s.update(t, H, offset, False, lambda tau: 1e-8, max_margin=3.0)
    assert s.mode == 'track' and s.manoeuvres == 1 and s.sprints == 0
    fast = _schedule(sprint_time=1.5)
    t, _ = _run(fast, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(fast, t, 40.0, (0.0, 0.0))
    t, modes = _run(fast, t, 0.5, (0.15, 0.0))
    assert fast.sprinting
    assert fast.update(t + H, H, (0.0, 0.0), False, lambda tau: 1e-8, max_margin=3.0)
    assert fast.mode == 'track' and not fast.sprinting


def test_sprint_gains_must_be_faster() -> None:
    """The schedule refuses sprint gains without tracking gains or not faster than them."""
    with pytest.raises(ValueError, match='sprint'):
        StationSchedule(_gains(0.6, 0.2), _gains(0.12, 0.04), _gains(2.5, 0.05), 0.2, 0.6, 2.0,
                        1.0, sprint=_gains(2.0, 0.05), sprint_time=1.0)


def test_the_noise_sets_the_manoeuvre_limit() -> None:
    """With noisy ranges the same offset jump is noise, not a manoeuvre (scale-independent)."""
    s = _schedule()
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0), noise=0.05 ** 2)
    assert s.mode == 'fine'
    t, modes = _run(s, t, 0.5, (0.15, 0.0), noise=0.05 ** 2)
    assert 'track' not in modes and s.manoeuvres == 0
    assert s.noise == pytest.approx(0.05 ** 2)


def test_a_bias_the_rung_cannot_hold_climbs_back_without_a_manoeuvre() -> None:
    """A slow offset above the drift radius: up the ladder rung by rung, not counted."""
    s = _schedule()
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    assert s.mode == 'fine'
    # Rises slowly (no jump of the fast offset): 6 cm after a few seconds.
    modes: list[str] = []
    for i in range(300):
        t, m = _run(s, t, H, (0.06 * min(1.0, i / 200), 0.0))
        modes += m
    # One rung per tick while the slow offset stays above the limit: back to tracking.
    assert modes[:3] == ['ladder2', 'ladder1', 'track'] and s.manoeuvres == 0
    memory_before = s._memory
    assert memory_before < 1.5                    # a drift does not feed the memory


def test_a_bias_climbs_only_once_it_has_lasted_the_drift_time() -> None:
    """
    A slow offset above the drift radius for less than ``drift_time`` (a noise excursion of the
    slow filter) leaves the rung alone; one that lasts climbs, rung by rung, as before.
    """
    s = _schedule(drift_time=1.0)
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    assert s.mode == 'fine'
    # 6 cm for 2.3 s: the slow filter (1 s) is above 5 cm from ln 6 = 1.8 s, for 0.5 s.
    t, modes = _run(s, t, 2.3, (0.06, 0.0))
    t, more = _run(s, t, 3.0, (0.0, 0.0))
    assert modes + more == [] and s.mode == 'fine'
    # 6 cm for good: above the limit from 1.8 s on, climbing 1 s later.
    t, modes = _run(s, t, 2.7, (0.06, 0.0))
    assert modes == []
    t, modes = _run(s, t, 0.2, (0.06, 0.0))
    assert modes[:3] == ['ladder2', 'ladder1', 'track'] and s.manoeuvres == 0


def test_far_from_the_station_the_papers_gains_return() -> None:
    """Above the tracking exit radius: coarse."""
    s = _schedule()
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    assert s.mode == 'track'
    t, modes = _run(s, t, 5.0, (3.0, 0.0))
    assert modes[-1] == 'coarse'


def test_without_tracking_gains_it_is_the_fine_mode() -> None:
    """Coarse -> fine inside 0.2 m for 2 s, back above 0.6 m (the second session's rule)."""
    s = _schedule(track=False)
    assert set(s.modes) == {'coarse', 'fine'}
    t, modes = _run(s, 0.0, 1.9, (0.1, 0.0))
    assert not modes
    t, modes = _run(s, t, 0.3, (0.1, 0.0))
    assert modes == ['fine']
    t, modes = _run(s, t, 3.0, (1.0, 0.0))
    assert modes == ['coarse']


def test_clearing_reset() -> None:
    """reset(clear_counters=True) forgets changes, manoeuvres and the memory."""
    s = _schedule()
    t, _ = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, _ = _run(s, t, 40.0, (0.0, 0.0))
    _run(s, t, 0.5, (0.15, 0.0))
    assert s.changes > 0 and s.manoeuvres == 1
    s.reset()
    assert s.mode == 'coarse' and s.manoeuvres == 1
    s.reset(clear_counters=True)
    assert (s.changes, s.manoeuvres) == (0, 0) and math.isnan(s.noise) and s._memory == 1.0


def test_tracking_gains_without_fine_gains() -> None:
    """A schedule with tracking gains only: coarse -> track -> coarse, nothing below."""
    s = _schedule(fine=False)
    assert set(s.modes) == {'coarse', 'track'}
    t, modes = _run(s, 0.0, 1.0, (0.5, 0.0))
    t, more = _run(s, t, 20.0, (0.0, 0.0))
    assert modes + more == ['track']
    t, modes = _run(s, t, 5.0, (3.0, 0.0))
    assert modes == ['coarse']


def test_the_schedule_a_configuration_asks_for() -> None:
    """fixed, fine_mode or station, from the gains a configuration gives."""
    from formation_keeper.core.config import SupervisorConfig
    from formation_keeper.core.schedule import schedule_name
    cfg = SupervisorConfig.from_params(
        {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
         'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]})
    assert schedule_name(cfg) == 'station'
    fine_mode = dataclasses.replace(cfg, track_estimator_margin=0.0)
    assert schedule_name(fine_mode) == 'fine_mode'
    assert schedule_name(dataclasses.replace(fine_mode, fine_estimator_margin=0.0)) == 'fixed'


def test_the_sprint_obeys_the_tracking_gains_caps() -> None:
    """
    sprint_margin: the configured lambda within the base's cap; 0 when that leaves it no
    faster than the tracking gains, without them, or with sprint_time 0.
    """
    from formation_keeper.core.config import SupervisorConfig
    from formation_keeper.core.schedule import schedule_for, sprint_margin
    cfg = SupervisorConfig.from_params(
        {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
         'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]})
    assert sprint_margin(cfg) == 5.0 and 'sprint' in schedule_for(cfg, 2).modes
    assert sprint_margin(dataclasses.replace(cfg, base_time_constant=0.08)) == pytest.approx(5.0)
    assert sprint_margin(dataclasses.replace(cfg, base_time_constant=0.15)) == pytest.approx(
        0.5 / 0.15)
    lagging = dataclasses.replace(cfg, base_time_constant=0.2)      # caps both at 2.5
    assert sprint_margin(lagging) == 0.0 and 'sprint' not in schedule_for(lagging, 2).modes
    assert sprint_margin(dataclasses.replace(cfg, base_type='unicycle')) == 0.0
    assert sprint_margin(dataclasses.replace(cfg, track_estimator_margin=0.0)) == 0.0
    assert sprint_margin(dataclasses.replace(cfg, sprint_time=0.0)) == 0.0


def test_gate_scale_estimates_the_range_noise() -> None:
    """The gates' residual scale, which predicts the offset noise, is about sigma (10-100 Hz)."""
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.simulate import simulate
    from formation_keeper.core.supervisor import Supervisor
    f = ScenarioFile.load('config/default.yaml')
    for sigma, rate in ((0.02, 10.0), (0.05, 50.0), (0.1, 100.0)):
        scn = dataclasses.replace(f.scenario, noise_std=sigma, range_rate=rate, seed=3)
        cfg = dataclasses.replace(f.supervisor, control_rate=rate)
        sup = Supervisor(cfg)
        simulate(scn, cfg, 40.0, controller=sup)
        scales = [g.scale / sigma for g in sup.intake.gates]
        assert all(0.6 < x < 1.5 for x in scales), (sigma, rate, scales)
        assert sup.intake.sample_period() == pytest.approx(1.0 / rate, rel=0.05)
        cov = sup.intake.error_covariance()
        assert cov is not None and cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(cov) > 0)


# ----------------------------------------------------------------------- closed loop (reduced)
def _manoeuvre_run(kind: str, seed: int, **supervisor: float) -> dict[str, float]:
    """One run of benchmarks/bench_manoeuvres.py's class on the default triangle."""
    from pathlib import Path
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'benchmarks'))
    import bench_manoeuvres as bench

    from formation_keeper.core.config import ScenarioFile
    base = ScenarioFile.load(bench.CONFIG, {'supervisor': supervisor} if supervisor else None)
    return bench.run_case(kind, 0, seed, 'supervisor', 90.0, base)


@pytest.mark.parametrize('seed', [0, 1])
def test_station_schedule_follows_heading_steps(seed: int) -> None:
    """45 degree steps every 10 s at 0.4 m/s: peaks <= 0.4 m, under 10 cm in 6 s, RMS 10 cm."""
    fig = _manoeuvre_run('steps', seed)
    assert fig['manoeuvres'] >= 5
    assert fig['peak_m'] <= 0.4 and fig['recovery_s'] <= 6.0, fig
    assert fig['rms_after_first_m'] <= 0.10, fig


def test_station_schedule_keeps_a_rotating_convoy() -> None:
    """A rotating formation on an arc of >= 15 m at 0.4 m/s: steady RMS <= 10 cm."""
    fig = _manoeuvre_run('arc_rotating', 0)
    assert fig['steady_rms_m'] <= 0.10, fig


def test_acceleration_member_holds_arcs() -> None:
    """Arcs of 10-20 m at 0.5 m/s: steady RMS <= 3 cm, under 10 cm within 40 s (the target)."""
    fig = _manoeuvre_run('arc', 0)
    assert fig['steady_rms_m'] <= 0.03 and fig['first_10cm_s'] <= 40.0, fig


def test_arcs_need_the_acceleration_member() -> None:
    """
    The same arc without it: the constant-velocity model's bias (docs/algorithm.md 10.1) misses
    the 3 cm target, and the member takes at least a fifth of it away (a third, measured).
    """
    without = _manoeuvre_run('arc', 0, accel_estimator_margin=0.0)
    with_member = _manoeuvre_run('arc', 0)
    assert without['steady_rms_m'] > 0.03, without
    assert with_member['steady_rms_m'] < 0.8 * without['steady_rms_m'], (with_member, without)


@pytest.mark.parametrize('seed', [0, 1])
def test_sprints_shorten_stop_and_go(seed: int) -> None:
    """
    Stop-and-go (0.6 m/s, 3 s stops) on the default triangle: with the sprint gains every
    bound of the target holds here (peaks <= 0.4 m, under 10 cm within 6 s, RMS <= 10 cm;
    measured over 90 s: 0.35-0.37 m, 8.0-8.9 cm); without them (the seventh session's
    schedule) the RMS is over 10 cm (11.1-11.7 cm) and at least a sixth higher. Not every run
    of the benchmark meets the target: docs/benchmarks.md Sec. 4.
    """
    with_sprint = _manoeuvre_run('stop_go', seed)
    without = _manoeuvre_run('stop_go', seed, sprint_estimator_margin=0.0)
    assert with_sprint['manoeuvres'] >= 8
    assert with_sprint['peak_m'] <= 0.4 and with_sprint['recovery_s'] <= 6.0, with_sprint
    assert with_sprint['rms_after_first_m'] <= 0.10, with_sprint
    assert without['rms_after_first_m'] > 0.10, without
    assert with_sprint['rms_after_first_m'] < 0.85 * without['rms_after_first_m'], (
        with_sprint, without)


def test_s_holds_its_estimate_through_every_sprint() -> None:
    """
    In the closed loop (stop-and-go, default triangle, seed 0): no switch of Ĝ falls on a tick
    that a sprint was in charge at the start of, and there are sprints to look at.
    """
    from pathlib import Path
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'benchmarks'))
    import bench_manoeuvres as bench

    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.supervisor import Supervisor

    ticks: list[tuple[bool, int]] = []

    class Watched(Supervisor):
        def update(self, t: float, ranges: object = None) -> object:
            sprinting = self.schedule.sprinting
            out = super().update(t, ranges)
            ticks.append((sprinting, self.logic.switches))
            return out

    original = bench.make_controller
    bench.make_controller = lambda name, truth, sup: Watched(sup)
    try:
        bench.run_case('stop_go', 0, 0, 'supervisor', 60.0, ScenarioFile.load(bench.CONFIG))
    finally:
        bench.make_controller = original
    held = [i for i in range(1, len(ticks)) if ticks[i][0]]
    assert len(held) > 200                          # several sprints of 75 ticks
    assert all(ticks[i][1] == ticks[i - 1][1] for i in held)
    assert ticks[-1][1] > 20                        # S switches outside the sprints


def test_the_links_sampling_caps_the_tracking_rung() -> None:
    """
    ``max_margin`` below the tracking lambda: the fastest rung within it plays the tracking
    rung (the way in, a manoeuvre, a bias climb all stop there); without a cap, track.
    """
    s = _schedule()
    t, modes = _run(s, 0.0, 1.0, (0.5, 0.0))
    assert modes == ['track']
    capped = _schedule()
    t = 0.0
    modes = []
    for _ in range(int(round(1.0 / H))):
        t += H
        if capped.update(t, H, (0.5, 0.0), False, lambda tau: 1e-8, max_margin=0.5):
            modes.append(capped.mode)
    assert modes == ['ladder2'] and not capped.below_tracking     # lambda 0.4 <= 0.5
    # Calm: down to fine; a manoeuvre goes back to ladder2, not to track.
    for _ in range(int(round(40.0 / H))):
        t += H
        capped.update(t, H, (0.0, 0.0), False, lambda tau: 1e-8, max_margin=0.5)
    assert capped.mode == 'fine' and capped.below_tracking
    for _ in range(int(round(0.5 / H))):
        t += H
        capped.update(t, H, (0.15, 0.0), False, lambda tau: 1e-8, max_margin=0.5)
    assert capped.mode == 'ladder2' and capped.manoeuvres == 1
    # A link slows down while on the tracking rung: down to the rung it allows at once.
    s.update(t, H, (0.5, 0.0), False, lambda tau: 1e-8, max_margin=1.0)
    assert s.mode == 'ladder1'


def test_a_one_hertz_link_keeps_the_station_schedule_off_its_fast_rungs() -> None:
    """
    One link at 1 Hz (the others 50 Hz, stale_timeout 1.5 s), headless: the tracking gains
    would hold its range for a second, a lag they cannot take (without the cap the error
    hovered at 0.5-5 m for a minute); with it the error falls under 30 cm within 60 s.
    """
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.simulate import simulate
    from formation_keeper.core.supervisor import Supervisor

    def one_hertz(times: np.ndarray, links: np.ndarray, y: np.ndarray) -> np.ndarray:
        y = y.copy()
        kept = -math.inf
        for i in range(len(times)):
            if links[i] == 2:
                if times[i] - kept >= 1.0:
                    kept = times[i]
                else:
                    y[i] = np.nan
        return y

    f = ScenarioFile.load('config/default.yaml', {'supervisor': {'stale_timeout': 1.5}})
    modes = []

    class Recorded(Supervisor):
        def update(self, t: float, ranges: np.ndarray | None = None) -> object:
            out = super().update(t, ranges)
            modes.append(self.gain_mode)
            return out

    sup = Recorded(f.supervisor)
    res = simulate(f.scenario, f.supervisor, 60.0, seed=1, controller=sup, range_hook=one_hertz)
    assert 'track' not in modes and 'ladder1' not in modes and 'ladder2' not in modes
    assert float(np.max(res.range_error[res.t > 55.0])) < 0.3, res.range_error[-1]
