"""The guarantees of Cao and Morse (docs/algorithm.md Sec. 4), reproduced in closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from formation_keeper.core.geometry import rotation
from formation_keeper.core.scenario import formation_scenario
from formation_keeper.core.simulate import simulate
from formation_keeper.core.supervisor import Supervisor


def random_triangle(rng: np.random.Generator) -> np.ndarray:
    """A non-degenerate triangle (smallest angle above 25 degrees), sides 2-6 m."""
    while True:
        pts = rng.uniform(-3, 3, size=(3, 2))
        sides = [np.linalg.norm(pts[i] - pts[(i + 1) % 3]) for i in range(3)]
        u, v = pts[1] - pts[0], pts[2] - pts[0]
        area = 0.5 * abs(u[0] * v[1] - u[1] * v[0])
        angles = []
        for i in range(3):
            a, b = pts[(i + 1) % 3] - pts[i], pts[(i + 2) % 3] - pts[i]
            angles.append(math.degrees(math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))))
        if min(angles) > 25 and 2.0 < min(sides) and max(sides) < 6.0 and area > 1.0:
            return pts


def fitted_rate(t: np.ndarray, dist: np.ndarray, lo: float, hi: float) -> float:
    """Slope of -log(dist) where lo < dist < hi (least squares)."""
    mask = (dist > lo) & (dist < hi)
    slope = np.polyfit(t[mask], np.log(dist[mask]), 1)[0]
    return float(-slope)


CASES = list(range(8))


@pytest.mark.parametrize('fine', [False, True], ids=['paper_gains', 'fine_mode'])
@pytest.mark.parametrize('case', CASES)
def test_noise_free_convergence_is_exponential_at_rate_lambda0(case: int, fine: bool) -> None:
    """
    Claim 1: with no errors, x_0 -> x* at least as fast as exp(-lambda_0 t), to < 1e-4 m.

    With the paper's constant gains (no fine mode, no tracking gains), at the rate lambda_0;
    with the fine mode alone forced on (``fine_noise_floor: 0``: otherwise noiseless ranges
    keep the paper's gains), the last metres are covered with the fine gains, at their rate.
    """
    rng = np.random.default_rng(100 + case)
    shape = random_triangle(rng)
    target = shape.mean(axis=0) + rotation(rng.uniform(0, 2 * math.pi)) @ [rng.uniform(3, 6), 0]
    scn, sup = formation_scenario(
        shape, target, orientation=rng.uniform(-math.pi, math.pi), offset=rng.uniform(-20, 20, 2),
        velocity=rng.uniform(-0.5, 0.5, 2), start_distance=rng.uniform(1.0, 15.0),
        start_bearing=rng.uniform(0, 2 * math.pi), heading=rng.uniform(-math.pi, math.pi),
        supervisor_overrides={'max_speed': 0.0, 'track_estimator_margin': 0.0,
                              **({'fine_noise_floor': 0.0} if fine
                                 else {'fine_estimator_margin': 0.0})})
    controller = Supervisor(sup)
    res = simulate(scn, sup, 80.0, controller=controller, track_target=True)
    dist = np.linalg.norm(res.agent0 - res.target, axis=1)
    assert dist[-1] < 1e-4
    rate = fitted_rate(res.t, dist, 1e-8, 1e-1)
    lambda0 = sup.fine_convergence_rate if fine else sup.convergence_rate
    assert rate >= lambda0, f'fitted rate {rate:.3f} < lambda_0 = {lambda0}'
    assert controller.fine_mode == fine
    assert res.metrics['ghat_stayed_in_parameter_set']


@pytest.mark.parametrize('schedule', ['station', 'fine_mode'])
@pytest.mark.parametrize('case', CASES[:4])
def test_noiseless_ranges_meet_claim_1_with_the_default_schedules(case: int,
                                                                  schedule: str) -> None:
    """
    Defaults, no errors, from 8 m: claim 1's < 1e-4 m within 60 s. The station schedule (the
    default) walks down to the fine gains once calm; the fine mode alone
    (``track_estimator_margin: 0``) is not entered (nothing to reject), so the paper's gains
    keep it at the paper's rate.
    """
    rng = np.random.default_rng(200 + case)
    shape = random_triangle(rng)
    target = shape.mean(axis=0) + rotation(rng.uniform(0, 2 * math.pi)) @ [rng.uniform(3, 6), 0]
    scn, sup = formation_scenario(
        shape, target, orientation=rng.uniform(-math.pi, math.pi), velocity=(0.3, -0.2),
        start_distance=8.0, start_bearing=rng.uniform(0, 2 * math.pi),
        heading=rng.uniform(-math.pi, math.pi),
        supervisor_overrides={} if schedule == 'station' else {'track_estimator_margin': 0.0})
    controller = Supervisor(sup)
    res = simulate(scn, sup, 60.0, controller=controller, track_target=True)
    assert np.linalg.norm(res.agent0[-1] - res.target[-1]) < 1e-4
    if schedule == 'fine_mode':
        assert controller.mode_changes == 0 and controller.gain_mode == 'coarse'
    else:
        assert controller.gain_mode == 'fine'


def _steady(noise_bound: float, misalignment: float, seed: int = 3) -> float:
    shape = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.4641]])
    target = np.array([2.0, -2.0])
    scn, sup = formation_scenario(shape, target, orientation=0.5, velocity=(0.3, 0.2),
                                  heading=2.0, scenario_overrides={'noise_bound': noise_bound,
                                                                   'seed': seed})
    if misalignment:
        d = np.array(sup.desired_distances) + misalignment * np.array([1.0, -1.0, 0.5])
        sup = dataclasses.replace(sup, desired_distances=tuple(d))
    res = simulate(scn, sup, 120.0)
    return res.metrics['steady_rms_range_error_m']


def test_bounded_noise_gives_bounded_error_growing_about_linearly() -> None:
    """Claim 2: steady error bounded, and about proportional to the noise bound.

    The median over four seeds per level: a single seed may switch to another ball at one
    level and not at the next, which is bounded but not proportional.
    """
    errs = [float(np.median([_steady(b, 0.0, seed) for seed in (1, 2, 3, 4)]))
            for b in (0.01, 0.02, 0.04)]
    assert all(math.isfinite(e) for e in errs)
    assert errs[0] < errs[1] < errs[2] < 0.1
    for lo, hi in zip(errs, errs[1:]):
        assert 1.5 < hi / lo < 2.6, errs


def test_misalignment_gives_bounded_error_growing_about_linearly() -> None:
    """Claim 2 with eps-bar: constant miss-alignment leaves a proportional error."""
    errs = [_steady(0.0, m) for m in (0.02, 0.04, 0.08)]
    assert errs[0] < errs[1] < errs[2] < 0.3
    for lo, hi in zip(errs, errs[1:]):
        assert 1.5 < hi / lo < 2.5, errs


def test_two_neighbours_converge_from_near_the_target() -> None:
    """Claim 3 (algorithm.md §7): n = 2 works from near the target, the mirror by the prior."""
    shape = np.array([[0.0, 0.0], [4.0, 0.0]])
    target = np.array([2.0, -2.5])
    scn, sup = formation_scenario(shape, target, orientation=0.3, velocity=(0.2, 0.1),
                                  start_distance=0.5, start_bearing=1.0, heading=0.4,
                                  supervisor_overrides={'heading_uncertainty': 0.5,
                                                        'nominal_heading': 0.6})
    res = simulate(scn, sup, 60.0, track_target=True)
    assert np.linalg.norm(res.agent0[-1] - res.target[-1]) < 1e-3


def test_four_neighbours_converge() -> None:
    """N = 4: e in R^3, G 3 x 2 with a left inverse (docs/algorithm.md Sec. 7)."""
    shape = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
    target = np.array([2.0, -2.0])
    scn, sup = formation_scenario(shape, target, orientation=-0.8, velocity=(0.3, -0.1),
                                  start_distance=8.0, start_bearing=2.0, heading=1.3)
    res = simulate(scn, sup, 60.0, track_target=True)
    assert np.linalg.norm(res.agent0[-1] - res.target[-1]) < 1e-4


def test_parameter_set_prevents_drift_under_noise() -> None:
    """Why P matters (algorithm.md §5): unconstrained, G-hat drifts under 5 cm noise; P holds."""
    shape = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.4641]])
    target = np.array([2.0, -2.0])
    out = {}
    for mode in ('unconstrained', 'heading_cover'):
        scn, sup = formation_scenario(
            shape, target, orientation=0.5, velocity=(0.3, 0.2), heading=2.0,
            scenario_overrides={'noise_std': 0.05, 'seed': 7},
            supervisor_overrides={'parameter_set': mode, 'max_speed': 0.0})
        res = simulate(scn, sup, 300.0)
        g = res.g_hat.reshape(-1, 2, 2)
        out[mode] = (res.metrics, float(np.max(np.linalg.norm(g, axis=(1, 2)))))
    cover, cover_gmax = out['heading_cover']
    free, free_gmax = out['unconstrained']
    assert cover['steady_rms_range_error_m'] < 0.03
    assert cover['ghat_stayed_in_parameter_set']
    assert not free['ghat_stayed_in_parameter_set']
    assert free_gmax > 10 * cover_gmax or free['steady_rms_range_error_m'] > 1.0


def test_far_start_under_saturation_has_no_runaway_transient() -> None:
    """
    From 20 m at 2 m/s the error must not grow far beyond its start.

    A regression test of a sweep finding: with the estimator started at zero, its transient
    R = -Q (hundreds of m^2) dominated the monitor, which picked the mirror candidate -G; at a
    constant saturated speed no excitation came to correct it, and the robot ran 120 m away.
    """
    shape = np.array([[4.0886, 0.7695], [-3.3197, -1.7319], [-0.7689, 0.9624]])
    target = np.array([-2.6277, -3.6500])
    scn, sup = formation_scenario(
        shape, target, orientation=-0.2148, offset=(10.0, 5.0), velocity=(0.3, 0.2),
        start_distance=19.738, start_bearing=0.0759, heading=-0.2994,
        scenario_overrides={'range_rate': 48.15, 'noise_std': 0.0003, 'seed': 462293404},
        supervisor_overrides={'control_rate': 48.15})
    res = simulate(scn, sup, 60.0)
    m = res.metrics
    assert m['peak_range_error_m'] <= 1.2 * m['initial_range_error_m'], m
    assert m['converged'] and m['convergence_time_s'] < 30.0, m


def test_saturation_guard_brakes_when_saturated_and_diverging() -> None:
    """A parameter set that misses G (heading prior wrong by pi): the guard keeps braking."""
    shape = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.4641]])
    target = np.array([2.0, -2.0])
    out = {}
    for guard in (2.0, 0.0):
        scn, sup = formation_scenario(
            shape, target, velocity=(0.3, 0.2), heading=math.pi, start_distance=10.0,
            supervisor_overrides={'heading_uncertainty': 0.2, 'nominal_heading': 0.0,
                                  'saturation_guard_time': guard})
        from formation_keeper.core.supervisor import Supervisor
        sv = Supervisor(sup)
        res = simulate(scn, sup, 30.0, controller=sv)
        out[guard] = (sv.guard_brakes, float(res.range_error[-1]))
    assert out[2.0][0] >= 3 and out[0.0][0] == 0, out
    assert out[2.0][1] < out[0.0][1], out
