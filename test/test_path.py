"""
The formation path model (core/path.py, core/scenario.py ``Truth``): closed forms, repetition,
rotation, the constant-velocity case unchanged, the oracle on paths, the sweep carrying a path.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from formation_keeper.baselines import OracleController
from formation_keeper.core.config import load_params_file, ScenarioConfig, ScenarioFile
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.geometry import rotation
from formation_keeper.core.path import FormationPath, initial_heading
from formation_keeper.core.scenario import formation_scenario, Truth
from formation_keeper.core.simulate import simulate
from formation_keeper.sweep.trials import BaseScenario, make_trials, run_trial

ROOT = Path(__file__).resolve().parents[1]
MANOEUVRES = ROOT / 'config' / 'manoeuvres.yaml'
DEFAULT = ROOT / 'config' / 'default.yaml'
SHAPE = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.4641]])
TARGET = np.array([2.0, -2.0])


def _scenario(**overrides: object) -> ScenarioConfig:
    """The standard triangle at (10, 5), noise-free, with scenario ``overrides``."""
    scn, _ = formation_scenario(SHAPE, TARGET, offset=(10.0, 5.0), velocity=(0.0, 1.0),
                                scenario_overrides=dict(overrides))
    return scn


def test_quarter_circle_arc_in_closed_form() -> None:
    """Heading north, turning left at 0.1 rad/s at 0.5 m/s: a quarter circle of radius 5 m."""
    w, s = 0.1, 0.5
    quarter = 0.5 * math.pi / w
    truth = Truth(_scenario(path_segments=[quarter, s, w]))
    assert truth.motion.heading0 == pytest.approx(0.5 * math.pi)   # along formation_velocity
    c0 = truth.x_init.mean(axis=0)
    radius = s / w
    # The centre of the turn is 5 m to the west: a quarter turn ends 5 m west and 5 m north.
    centroid = truth.neighbors(quarter).mean(axis=0)
    assert centroid == pytest.approx(c0 + [-radius, radius], abs=1e-12)
    assert truth.formation_heading(quarter) == pytest.approx(math.pi)
    assert truth.formation_velocity(quarter) == pytest.approx([-s, 0.0], abs=1e-15)
    # Half way round: on the circle, at 45 degrees.
    half = truth.displacement(0.5 * quarter)
    expected = radius * np.array([math.cos(math.pi / 4) - 1.0, math.sin(math.pi / 4)])
    assert half == pytest.approx(expected, abs=1e-12)
    # After the last segment its motion continues: the circle closes after four quarters.
    assert truth.displacement(4.0 * quarter) == pytest.approx([0.0, 0.0], abs=1e-12)
    assert truth.formation_heading(4.0 * quarter) == pytest.approx(2.5 * math.pi)
    # Without formation_rotates the shape translates: every neighbour moved alike.
    moved = truth.neighbors(quarter) - truth.x_init
    assert np.ptp(moved, axis=0) == pytest.approx([0.0, 0.0], abs=1e-12)


def test_heading_step_then_straight() -> None:
    """5 s east at 1 m/s, a 90-degree left turn in 1 s, then north; the last motion continues."""
    w = 0.5 * math.pi
    path = FormationPath([(5.0, 1.0, 0.0), (1.0, 1.0, w), (4.0, 1.0, 0.0)], heading=0.0)
    r = 1.0 / w
    times = np.array([5.0, 6.0, 10.0, 12.0])
    expected = np.array([[5.0, 0.0], [5.0 + r, r], [5.0 + r, r + 4.0], [5.0 + r, r + 6.0]])
    np.testing.assert_allclose(path.offsets(times), expected, atol=1e-12)
    np.testing.assert_allclose(path.headings(times), [0.0, w, w, w], atol=1e-15)
    np.testing.assert_allclose(path.velocities(times), [[1.0, 0.0], [0.0, 1.0], [0.0, 1.0],
                                                       [0.0, 1.0]], atol=1e-15)
    np.testing.assert_array_equal(path.turn_rates(np.array([2.0, 5.5, 8.0])), [0.0, w, 0.0])


def test_velocity_is_the_rate_of_the_offset() -> None:
    """The closed-form velocity and turn rate are the derivatives of the offset and heading."""
    path = FormationPath([(2.0, 0.7, 0.3), (1.5, 0.0, -1.0), (3.0, 1.2, 0.0), (1.0, 0.4, 2.0)],
                         heading=0.4, repeat=True)
    t = np.array([0.3, 2.7, 4.9, 7.8, 11.2, 23.3])
    h = 1e-6
    rate = (path.offsets(t + h) - path.offsets(t - h)) / (2 * h)
    np.testing.assert_allclose(rate, path.velocities(t), atol=1e-7)
    turn = (path.headings(t + h) - path.headings(t - h)) / (2 * h)
    np.testing.assert_allclose(turn, path.turn_rates(t), atol=1e-7)


def test_rotating_formation_keeps_its_shape_and_turns_with_the_heading() -> None:
    """Distances between neighbours are kept; the bearing n1 -> n2 turns as the heading does."""
    # 20 s on an arc, then straight on (a last segment of zero duration goes on for ever).
    truth = Truth(_scenario(path_segments=[20.0, 0.5, 0.2, 0.0, 0.5, 0.0],
                            formation_rotates=True))
    assert truth.rotates
    times = np.linspace(0.0, 40.0, 81)
    nbrs = truth.neighbors_at(times)

    def distances(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=3)

    np.testing.assert_allclose(distances(nbrs), np.broadcast_to(
        distances(truth.x_init[None]), (times.size, 3, 3)), atol=1e-12)
    side = nbrs[:, 1] - nbrs[:, 0]
    bearing = np.unwrap(np.arctan2(side[:, 1], side[:, 0]))
    turned = truth.motion.headings(times) - truth.motion.heading0
    np.testing.assert_allclose(bearing - bearing[0], turned, atol=1e-12)
    assert turned[-1] == pytest.approx(20.0 * 0.2)      # straight on after 20 s
    # The centroid follows the path: c0 + p(t).
    np.testing.assert_allclose(nbrs.mean(axis=1), truth.center + truth.displacements(times),
                               atol=1e-12)
    # One sample per row gives the same positions as all neighbours at all times.
    links = np.array([0, 1, 2, 1])
    rows = np.array([3, 10, 50, 80])
    np.testing.assert_allclose(truth.sample_positions(times[rows], links),
                               nbrs[rows, links], atol=1e-15)
    # A formation-fixed point's velocity is the rate of its position; initial() inverts it.
    point = np.array([3.0, -1.0])
    t, h = 7.3, 1e-6
    track = truth.follow(np.array([point, point]), np.array([t - h, t + h]))
    assert truth.point_velocity(point, t) == pytest.approx((track[1] - track[0]) / (2 * h),
                                                           abs=1e-7)
    assert truth.initial(truth.follow(point[None], np.array([t]))[0], t) == pytest.approx(
        point, abs=1e-12)
    # Without formation_rotates the same path translates the shape.
    fixed = Truth(_scenario(path_segments=[20.0, 0.5, 0.2]))
    side = fixed.neighbors_at(times)[:, 1] - fixed.neighbors_at(times)[:, 0]
    np.testing.assert_allclose(side, np.broadcast_to(side[0], side.shape), atol=1e-12)


def test_repeat_is_one_rigid_motion_per_period() -> None:
    """p(t + T) = D + R(Delta) p(t) and psi(t + T) = psi(t) + Delta, for a turning period."""
    path = FormationPath([(3.0, 0.8, 0.0), (2.0, 0.5, 0.6), (1.0, 0.0, 0.0)], heading=-0.7,
                         repeat=True)
    assert path.period == pytest.approx(6.0) and path.net_turn == pytest.approx(1.2)
    t = np.linspace(0.0, 60.0, 241)
    d = np.array([path.displacement.real, path.displacement.imag])
    later = path.offsets(t + path.period)
    np.testing.assert_allclose(later, d + path.offsets(t) @ rotation(path.net_turn).T,
                               atol=1e-12)
    np.testing.assert_allclose(path.headings(t + path.period), path.headings(t) + 1.2,
                               atol=1e-12)
    # The rigid motion turns by Delta: the path circles its fixed point and stays bounded.
    centre = path.displacement / (1.0 - np.exp(1j * path.net_turn))
    z = path.offsets(np.linspace(0.0, 600.0, 2001)) @ np.array([1.0, 1j])
    assert np.abs(z - centre).max() < np.abs(centre) + 5.0
    # Without repeat the last segment (a stop) continues instead.
    once = FormationPath(path.segments, heading=-0.7)
    assert once.offsets(np.array([100.0])) == pytest.approx(once.offsets(np.array([6.0])))


def test_repeat_periodic_cases() -> None:
    """Go and back is exactly periodic; the heading steps of manoeuvres.yaml: the heading."""
    go_and_back = FormationPath([(5.0, 1.0, 0.0), (1.0, 0.0, math.pi), (5.0, 1.0, 0.0),
                                 (1.0, 0.0, math.pi)], heading=0.3, repeat=True)
    assert abs(go_and_back.displacement) < 1e-14
    t = np.linspace(0.0, 100.0, 401)
    np.testing.assert_allclose(go_and_back.offsets(t + go_and_back.period),
                               go_and_back.offsets(t), atol=1e-12)
    # Far from the origin the offset is on the segment between 0 and 5 m along the heading.
    far = go_and_back.offsets(np.array([1e4 + 2.5]))[0]
    assert np.linalg.norm(far) <= 5.0 + 1e-9
    assert math.atan2(far[1], far[0]) == pytest.approx(0.3)

    scn = ScenarioConfig.from_params(load_params_file(MANOEUVRES)['neighbor_sim'])
    truth = Truth(scn)
    path = truth.motion
    assert isinstance(path, FormationPath) and path.net_turn == 0.0
    assert path.period == pytest.approx(20.0)
    np.testing.assert_array_equal(path.headings(t + 20.0), path.headings(t))
    # Each period shifts the zigzag by the same displacement.
    d = np.array([path.displacement.real, path.displacement.imag])
    np.testing.assert_allclose(truth.neighbors_at(t + 20.0) - truth.neighbors_at(t),
                               np.broadcast_to(d, (t.size, 3, 2)), atol=1e-12)
    assert np.linalg.norm(d) == pytest.approx(7.4, abs=0.05)


def test_constant_velocity_is_unchanged() -> None:
    """Empty path_segments: x_i(0) + v t, the same floats, whatever formation_rotates says."""
    sf = ScenarioFile.load(DEFAULT)
    v = np.array(sf.scenario.formation_velocity)
    times = np.arange(3001) * (1.0 / sf.supervisor.control_rate)    # the simulator's ticks
    expected = np.array(sf.scenario.neighbor_positions)[None] + (v[None] * times[:, None])[
        :, None, :]
    for rotates in (False, True):
        truth = Truth(ScenarioConfig.from_params({**sf.raw['neighbor_sim'],
                                                  'formation_rotates': rotates}))
        assert not truth.rotates
        np.testing.assert_array_equal(truth.neighbors_at(times), expected)
        np.testing.assert_array_equal(truth.formation_velocity(12.0), v)
        assert truth.formation_heading(30.0) == math.atan2(v[1], v[0])
    run = simulate(sf.scenario, sf.supervisor, 2.0)
    np.testing.assert_array_equal(run.neighbors, expected[:run.t.size])
    # Piecewise-constant velocity changes (tests' manoeuvres) still work, but not with a path.
    truth = Truth(sf.scenario, velocity_changes=[(10.0, -0.2, 0.3)])
    assert truth.displacement(15.0) == pytest.approx(10.0 * v + 5.0 * np.array([-0.2, 0.3]))
    with pytest.raises(ConfigError) as info:
        Truth(ScenarioConfig.from_params(load_params_file(MANOEUVRES)['neighbor_sim']),
              velocity_changes=[(10.0, -0.2, 0.3)])
    assert info.value.parameter == 'path_segments'


def test_initial_heading_of_a_zero_velocity() -> None:
    """The path starts along formation_velocity; 0 when it is zero (even -0.0)."""
    assert initial_heading((0.0, 0.0)) == 0.0
    assert initial_heading((-0.0, -0.0)) == 0.0
    assert initial_heading((-1.0, 0.0)) == pytest.approx(math.pi)
    assert Truth(_scenario(formation_velocity=[0.0, 0.0], path_segments=[1.0, 1.0, 0.0])
                 ).displacement(1.0) == pytest.approx([1.0, 0.0])


@pytest.mark.parametrize('overrides', [
    {'path_segments': [200.0, 0.5, 0.1]},                                  # an arc
    {'path_segments': [200.0, 0.5, 0.1], 'formation_rotates': True},       # a turning convoy
    {'path_segments': [4.0, 0.5, 0.0, 1.0, 0.0, 0.0, 2.0, 0.4, 0.3],       # stop and go, turns
     'path_repeat': True, 'formation_rotates': True},
    {'path_segments': [4.013, 0.5, 0.0, 1.0, 0.0, 0.0],    # its jumps fall inside holds
     'path_repeat': True},
])
def test_oracle_converges_to_zero_error_on_paths(overrides: dict) -> None:
    """
    The oracle knows the target's motion (rotation included): it stays the limit.

    Its feed-forward on a path is the target's mean velocity over each hold, so that the error
    at the ticks contracts exactly, speed jumps inside a hold included.
    """
    scn, sup = formation_scenario(SHAPE, TARGET, offset=(10.0, 5.0), velocity=(0.3, 0.2),
                                  start_distance=4.0, heading=1.0,
                                  scenario_overrides=overrides)
    run = simulate(scn, sup, 40.0, track_target=True,
                   controller_factory=lambda truth: OracleController(truth, sup))
    m = run.metrics
    assert m['initial_range_error_m'] > 2.0
    assert m['converged'] and m['convergence_time_s'] < 6.0
    assert m['steady_rms_range_error_m'] < 1e-5
    late = run.t > 20.0
    assert np.abs(run.target[late] - run.agent0[late]).max() < 1e-5


@pytest.mark.parametrize('overrides, translation_only, lag', [
    ({'path_segments': [200.0, 0.5, 0.1], 'formation_rotates': True}, True, 1e-3),
    ({'path_segments': [4.013, 0.5, 0.0, 1.0, 0.0, 0.0], 'path_repeat': True}, False, 1e-4),
])
def test_oracle_feed_forward_matters(overrides: dict, translation_only: bool,
                                     lag: float) -> None:
    """
    A lesser feed-forward leaves a lag: the test above can fail.

    The velocity of the middle of each hold (the oracle on a constant velocity): without the
    rotation on a turning convoy; with it, on a stop-and-go path whose jumps fall inside holds.
    """
    scn, sup = formation_scenario(SHAPE, TARGET, offset=(10.0, 5.0), velocity=(0.3, 0.2),
                                  start_distance=4.0, scenario_overrides=overrides)

    def factory(truth: Truth) -> OracleController:
        if translation_only:
            truth.point_velocity = lambda point, t: truth.formation_velocity(t)  # type: ignore
        oracle = OracleController(truth, sup)
        oracle.on_path = False
        return oracle

    run = simulate(scn, sup, 40.0, controller_factory=factory)
    assert run.metrics['steady_rms_range_error_m'] > lag


def test_sweep_carries_the_path_of_its_base() -> None:
    """A trial of a base with a path has the same path; the oracle runs it."""
    base = BaseScenario.from_file(MANOEUVRES)
    assert base.start_distance == pytest.approx(8.0, abs=1e-3)
    trials = make_trials(base, 2, ('heading', 'formation'), seed=3, controllers=('oracle',),
                         duration=20.0)
    rotating = ScenarioConfig.from_params({**load_params_file(MANOEUVRES)['neighbor_sim'],
                                           'formation_rotates': True})
    for trial in trials:
        scn, _ = trial.configs()
        assert scn.path_segments == base.scenario.path_segments
        assert scn.path_repeat and not scn.formation_rotates
        assert scn.formation_velocity == base.scenario.formation_velocity
    trial = make_trials(dataclasses.replace(base, scenario=rotating), 1, (), seed=3,
                        controllers=('oracle',), duration=20.0)[0]
    assert trial.configs()[0].formation_rotates
    (row,) = run_trial(trial)
    assert row['error'] == '' and row['first_reach_time_s'] is not None
