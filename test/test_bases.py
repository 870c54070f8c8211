"""Real bases: the drive mapping, the simulated body, odometry, and closed loops on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_keeper.baselines import make_controller
from formation_keeper.core.body import Body
from formation_keeper.core.config import ScenarioConfig, ScenarioFile, SupervisorConfig
from formation_keeper.core.drive import Drive, rotate, tag_velocity
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.inputlog import decode_inputs, encode_inputs
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Status

DEFAULT = 'config/default.yaml'


def _file(sim: dict | None = None, sup: dict | None = None) -> ScenarioFile:
    return ScenarioFile.load(DEFAULT, {'neighbor_sim': sim or {}, 'supervisor': sup or {}})


def _supervisor_config(**over: object) -> SupervisorConfig:
    return _file(sup=dict(over)).supervisor


# ------------------------------------------------------------------------------ parameters
@pytest.mark.parametrize('section, name, value', [
    ('supervisor', 'base_type', 'tank'),
    ('supervisor', 'velocity_source', 'imu'),
    ('supervisor', 'heading_source', 'compass'),
    ('supervisor', 'tag_offset', [0.1, 0.2, 0.3]),
    ('supervisor', 'base_time_constant', -0.1),
    ('supervisor', 'max_angular_speed', 0.0),
    ('supervisor', 'unicycle_track_margin', 0.0),
    ('neighbor_sim', 'agent0_model', 'tank'),
    ('neighbor_sim', 'base_time_constant', -0.3),
    ('neighbor_sim', 'max_acceleration', -1.0),
    ('neighbor_sim', 'tag_offset', [0.2]),
])
def test_bad_base_parameters_are_refused_by_name(section: str, name: str,
                                                 value: object) -> None:
    with pytest.raises(ConfigError) as err:
        ScenarioFile.load(DEFAULT, {section: {name: value}})
    assert err.value.parameter == name
    assert name in str(err.value)


def test_unicycle_track_margin_must_stay_above_the_fine_gains() -> None:
    with pytest.raises(ConfigError) as err:
        ScenarioFile.load(DEFAULT, {'supervisor': {'base_type': 'unicycle',
                                                   'unicycle_track_margin': 0.1}})
    assert err.value.parameter == 'unicycle_track_margin'
    assert 'fine_estimator_margin' in str(err.value)


@pytest.mark.parametrize('base, tag, margin', [
    ('holonomic', [0.0, 0.0], 2.5), ('unicycle', [0.0, 0.0], 1.0),
    ('unicycle', [0.1, 0.0], 1.0), ('unicycle', [0.2, 0.0], 2.5),
    ('unicycle', [-0.3, 0.1], 2.5)])
def test_tracking_gains_are_capped_for_a_unicycle_steering_a_point_ahead(
        base: str, tag: list[float], margin: float) -> None:
    """
    A tag within unicycle_lever (0.2 m) of the axle: the tracking gains at most
    unicycle_track_margin (docs/algorithm.md Sec. 11); the ladder below them follows.
    """
    from formation_keeper.core.schedule import track_margin
    cfg = _supervisor_config(base_type=base, tag_offset=tag)
    assert track_margin(cfg) == margin
    sup = Supervisor(cfg)
    assert sup.track is not None and sup.track.margin == margin
    assert sup.schedule.modes['ladder1'].margin < margin


# ----------------------------------------------------------------------------------- drive
@pytest.mark.parametrize('tag', [(0.2, 0.0), (0.3, -0.1), (-0.25, 0.05)])
def test_unicycle_moves_an_off_axis_tag_exactly_as_commanded(tag: tuple[float, float]) -> None:
    drive = Drive(_supervisor_config(base_type='unicycle', tag_offset=list(tag),
                                     heading_source='command', max_angular_speed=100.0))
    rng = np.random.default_rng(3)
    for _ in range(50):
        u0 = rng.uniform(-0.5, 0.5, 2)
        twist, moved = drive.command(u0, 0.02)
        assert twist[1] == 0.0
        base = tag_velocity(*twist, tag)
        np.testing.assert_allclose(rotate(drive.heading, *base), u0, atol=1e-12)
        np.testing.assert_allclose(moved, u0, atol=1e-12)


def test_unicycle_limits_turn_rate_and_speed_and_reports_what_the_tag_gets() -> None:
    drive = Drive(_supervisor_config(base_type='unicycle', heading_source='command',
                                     max_angular_speed=1.0, max_speed=0.5))
    twist, moved = drive.command(np.array([0.0, 2.0]), 0.02)   # straight to the left
    assert abs(twist[2]) == pytest.approx(1.0)
    assert abs(twist[0]) <= 0.5
    # Tag on the axle: it can only move along the heading (x of the command frame here).
    assert moved[1] == pytest.approx(0.0, abs=1e-12)


def test_unicycle_heading_from_commands_integrates_angular_speed() -> None:
    drive = Drive(_supervisor_config(base_type='unicycle', heading_source='command'))
    twist, _ = drive.command(np.array([0.3, 0.1]), 0.02)
    drive.command(np.array([0.3, 0.1]), 0.05)
    assert drive.heading == pytest.approx(twist[2] * 0.05)


def test_heading_from_odometry_is_relative_to_the_first_message() -> None:
    drive = Drive(_supervisor_config(base_type='unicycle'))
    assert not drive.ready()
    drive.add_odometry(0.0, 2.0, 0.0, 0.0, 0.0)
    drive.add_odometry(0.1, 2.5, 0.0, 0.0, 0.0)
    assert drive.heading == pytest.approx(0.5)
    assert drive.add_odometry(0.2, math.nan, 0.0, 0.0, 0.0) == 'invalid'
    assert drive.add_odometry(0.05, 2.0, 0.0, 0.0, 0.0) == 'out_of_order'
    assert drive.invalid == 1 and drive.out_of_order == 1


def test_odometry_velocity_source_reports_the_measured_tag_velocity() -> None:
    drive = Drive(_supervisor_config(velocity_source='odom', tag_offset=[0.0, 0.0]))
    drive.add_odometry(0.0, 0.0, 0.1, -0.2, 0.0)
    twist, moved = drive.command(np.array([1.0, 1.0]), 0.02)
    assert twist == (1.0, 1.0, 0.0)
    np.testing.assert_allclose(moved, [0.1, -0.2])


def test_lead_compensation_commands_u0_plus_time_constant_times_rate() -> None:
    drive = Drive(_supervisor_config(base_time_constant=0.5))
    twist, moved = drive.command(np.array([0.2, 0.0]), 0.02, np.array([1.0, -1.0]))
    assert twist[:2] == pytest.approx((0.7, -0.5))
    np.testing.assert_allclose(moved, [0.2, 0.0])


# ------------------------------------------------------------------------------------ body
def _body(**over: object) -> Body:
    return Body(_file(sim=dict(over)).scenario)


def test_body_lag_is_a_first_order_step_response() -> None:
    body = _body(base_time_constant=0.5, agent0_position=[0.0, 0.0], agent0_heading=0.0)
    body.advance(0.5, (1.0, 0.0, 0.0))
    assert body.twist[0] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-9)
    # Position: the integral of 1 - exp(-t/T), to the trapezoid rule's accuracy.
    assert body.x == pytest.approx(0.5 - 0.5 * (1.0 - math.exp(-1.0)), abs=1e-5)


def test_body_acceleration_limit_ramps_the_velocity() -> None:
    body = _body(max_acceleration=1.0, agent0_position=[0.0, 0.0], agent0_heading=0.0)
    body.advance(0.3, (2.0, 0.0, 0.0))
    assert body.twist[0] == pytest.approx(0.3)
    assert body.x == pytest.approx(0.5 * 0.3 ** 2, rel=1e-6)


def test_unicycle_body_drives_a_circle_and_ignores_linear_y() -> None:
    body = _body(agent0_model='unicycle', agent0_position=[0.0, 0.0], agent0_heading=0.0)
    radius, speed = 2.0, 0.5
    body.advance(math.pi * radius / speed, (speed, 7.0, speed / radius))   # half a circle
    assert body.psi == pytest.approx(math.pi)
    assert (body.x, body.y) == pytest.approx((0.0, 2 * radius), abs=1e-5)


def test_tag_offset_turns_with_the_base() -> None:
    body = _body(agent0_model='unicycle', tag_offset=[0.2, 0.0], agent0_position=[1.0, 1.0],
                 agent0_heading=0.0)
    assert body.tag_position() == pytest.approx((1.0, 1.0))
    body.advance(1.0, (0.0, 0.0, math.pi / 2))   # turn in place by 90 degrees
    assert body.tag_position() == pytest.approx((0.8, 1.2), abs=1e-9)


def test_odometry_carries_drift_and_noise() -> None:
    body = _body(agent0_model='unicycle', odom_yaw_drift=0.01, agent0_heading=1.0)
    body.advance(10.0, (0.0, 0.0, 0.0))
    yaw, vx, vy, wz = body.odometry()
    assert yaw == pytest.approx(0.1)
    noisy = _body(odom_noise_std=0.1)
    draws = np.array([noisy.odometry(np.random.default_rng(k)) for k in range(200)])
    assert 0.05 < float(np.std(draws[:, 1])) < 0.15


# ------------------------------------------------------------------------------ supervisor
def test_odometry_that_never_arrives_stops_the_robot_as_stale() -> None:
    cfg = _supervisor_config(velocity_source='odom')
    sup = Supervisor(cfg)
    for k in range(10):
        cmd = sup.update(0.02 * k, np.array([5.0, 5.0, 5.0]))
    assert cmd.status == Status.STALE
    assert cmd.base_twist() == (0.0, 0.0, 0.0)
    assert math.isinf(sup.snapshot().odom_age)


def test_stale_odometry_stops_a_running_supervisor() -> None:
    cfg = _supervisor_config(base_type='unicycle')
    sup = Supervisor(cfg)
    for k in range(20):
        t = 0.02 * k
        sup.add_odometry(t, 0.0, 0.0, 0.0, 0.0)
        cmd = sup.update(t, np.array([6.0, 6.0, 6.0]))
    assert cmd.status == Status.OK
    for k in range(20, 60):
        cmd = sup.update(0.02 * k, np.array([6.0, 6.0, 6.0]))
    assert cmd.status == Status.STALE and cmd.base_twist() == (0.0, 0.0, 0.0)
    sup.add_odometry(1.21, 0.0, 0.0, 0.0, 0.0)
    assert sup.update(1.22, np.array([6.0, 6.0, 6.0])).status == Status.OK


def test_input_log_carries_odometry_and_reads_old_records() -> None:
    samples = [(0, 0.01, 5.0, 0.0), (2, 0.015, 4.0, 0.0)]
    odom = [(0.012, 0.1, 0.2, 0.0, -0.3)]
    tick = decode_inputs(encode_inputs(0.02, 1, (0.1, 0.2), Status.OK, samples, odom))
    assert tick.samples == tuple(samples) and tick.odometry == tuple(odom)
    old = decode_inputs(encode_inputs(0.02, 1, (0.1, 0.2), Status.OK, samples))
    assert old.odometry == ()


def test_holonomic_command_source_is_the_paper_path() -> None:
    """Without a base model the supervisor's commands have no twist: today's arithmetic."""
    f = _file()
    res = simulate(f.scenario, f.supervisor, 5.0, seed=1)
    assert res.yaw is None
    assert Drive(f.supervisor).ideal


# ------------------------------------------------------------------------- closed loops
def _convergence(sim: dict, sup: dict, threshold: float, seed: int = 1,
                 duration: float = 60.0, controller: str = 'supervisor') -> float:
    f = _file(sim, sup)
    factory = None if controller == 'supervisor' else (
        lambda truth: make_controller(controller, truth, f.supervisor))
    res = simulate(f.scenario, f.supervisor, duration, seed=seed, controller_factory=factory)
    above = np.nonzero(res.range_error > threshold)[0]
    return duration if above.size and above[-1] == len(res.t) - 1 else \
        float(res.t[above[-1] + 1]) if above.size else 0.0


UNICYCLE = {'agent0_model': 'unicycle'}


@pytest.mark.parametrize('tag', [[0.0, 0.0], [0.2, 0.0]])
def test_unicycle_converges_about_as_fast_as_the_holonomic_point(tag: list[float]) -> None:
    """Reduced form of the target (1.5x the holonomic time to 10 cm, one seed)."""
    holonomic = _convergence({}, {}, 0.10)
    unicycle = _convergence({**UNICYCLE, 'tag_offset': tag},
                            {'base_type': 'unicycle', 'tag_offset': tag}, 0.10)
    assert unicycle <= 1.5 * holonomic, (unicycle, holonomic)


def test_lagging_unicycle_with_odometry_converges() -> None:
    """
    Reduced form of the target (5 cm within 30 s from 8 m): here 10 cm within 30 s; the 5 cm
    figure over triangles and seeds is benchmarks/bench_bases.py's (docs/benchmarks.md).
    """
    sim = {**UNICYCLE, 'base_time_constant': 0.3, 'max_acceleration': 1.0}
    sup = {'base_type': 'unicycle', 'velocity_source': 'odom', 'base_time_constant': 0.3,
           'max_acceleration': 1.0}
    assert _convergence(sim, sup, 0.10, duration=45.0) <= 30.0
    assert _convergence(sim, sup, 0.05, duration=60.0) < 60.0


def test_a_one_second_lag_is_held_by_odometry_and_lead() -> None:
    no_lag = _convergence({}, {}, 0.10)
    lag = {'base_time_constant': 1.0}
    led = _convergence(lag, {'velocity_source': 'odom', 'base_time_constant': 1.0}, 0.10)
    plain = _convergence(lag, {}, 0.10)
    assert led <= 1.5 * no_lag, (led, no_lag)
    assert plain > led    # what the lead and the odometry buy


@pytest.mark.parametrize('controller', ['oracle', 'ekf'])
def test_baselines_drive_the_same_unicycle(controller: str) -> None:
    sim = {**UNICYCLE, 'tag_offset': [0.2, 0.0]}
    sup = {'base_type': 'unicycle', 'tag_offset': [0.2, 0.0]}
    assert _convergence(sim, sup, 0.10, controller=controller) < 40.0


def test_scenario_config_defaults_are_the_paper_point() -> None:
    cfg = ScenarioConfig.from_params({'neighbor_positions': [0.0, 0.0, 6.0, 0.0, 3.0, 5.0]})
    assert Body.is_ideal(cfg)


@pytest.mark.parametrize('schedule', ['station', 'fine_mode'])
def test_odometry_recovers_from_an_estop_without_overshoot(schedule: str) -> None:
    """
    An e-stop of 10 s: driven by odometry, no overshoot after the release, faster back. With
    the fine mode alone (``track_estimator_margin: 0``) the commands' wrong velocity takes a
    slow loop a long way past the release; the station schedule's tracking gains take the
    error at the release back quickly either way, and odometry is still faster.
    """
    def estop(t: float, twist: tuple[float, float, float]) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0) if 30.0 <= t < 40.0 else twist

    figures = {}
    for source in ('command', 'odom'):
        f = _file(sup={'velocity_source': source,
                       **({'track_estimator_margin': 0.0} if schedule == 'fine_mode' else {})})
        res = simulate(f.scenario, f.supervisor, 70.0, seed=1, base_hook=estop)
        after = res.t >= 40.0
        at_release = float(res.range_error[after][0])
        above = np.nonzero((res.range_error > 0.10) & after)[0]
        figures[source] = (float(res.range_error[after].max()) / at_release,
                           float(res.t[above[-1]]) - 40.0)
    assert figures['odom'][0] < 1.01, figures
    if schedule == 'fine_mode':
        assert figures['command'][0] > 1.01, figures
        assert figures['odom'][1] < 0.6 * figures['command'][1], figures
    else:
        assert figures['odom'][1] < figures['command'][1], figures
