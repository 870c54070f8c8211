"""The acceleration member (docs/algorithm.md Sec. 10.2): its model, noise and selection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_keeper.core.accel import (
    A3,
    AccelerationMember,
    AccelerationSelector,
    B3,
    C3,
    triple_pole_gains,
)

H = 0.02


def test_gains_place_a_triple_pole_and_cancel_the_acceleration() -> None:
    f, k = triple_pole_gains(1.2)
    assert np.linalg.eigvals(A3 - np.outer(B3, f)) == pytest.approx([-1.2] * 3, abs=1e-4)
    # With R = 0 the law u = G^-1 Q k gives q_2' = q_3 + Q k: the q_3 terms cancel and q_1
    # has the double pole of the paper's controller.
    closed = A3 + np.outer(k, C3)
    assert closed[2, 1] == pytest.approx(0.0)
    assert np.sort(np.linalg.eigvals(closed[:2, :2]).real) == pytest.approx([-1.2, -1.2],
                                                                             abs=1e-4)


def _truth_step(q: np.ndarray, g: np.ndarray, u: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Exact step of Q = [q_1 q_2 q_3] for a formation accelerating at ``a`` (u held)."""
    q1, q2 = q[:, 0], q[:, 1]
    gu, ga = g @ u, g @ a
    q1 = q1 + H * q2 + 0.5 * H * H * (gu - ga)
    q2 = q2 + H * (gu - ga)
    return np.column_stack([q1, q2, -ga])


def test_estimator_error_decays_and_the_acceleration_is_found() -> None:
    """R = Z_1 + G Z_2 - Q obeys R' = R A (no noise): it decays whatever u; â -> a."""
    rng = np.random.default_rng(3)
    g = np.array([[8.0, 1.0], [-2.0, 7.0]])
    member = AccelerationMember(2, 0.7, 1.0)
    q = np.column_stack([g @ [1.0, -2.0], g @ [0.3, 0.1], np.zeros(2)])
    a = np.array([0.02, -0.01])
    member.match_readout(q[:, 0])
    g_pinv = np.linalg.inv(g)
    for _ in range(3000):
        u = rng.normal(0.0, 0.2, 2)
        q = _truth_step(q, g, u, a)
        # e sampled at the end of the step, held over the next (error_hold: latest).
        member.step(H, q[:, 0], u, g_pinv)
    r = member.z1 + g @ member.z2 - q
    assert np.abs(r).max() < 1e-3 * np.abs(q[:, :2]).max()
    assert member.acceleration(g_pinv) == pytest.approx(a, abs=1e-4)
    assert member.accel == pytest.approx(a, abs=1e-4)


def test_predicted_noise_of_the_acceleration_estimate_matches_a_simulation() -> None:
    """White noise on Ĝ^+ e: the filtered estimate's variance is the Lyapunov prediction."""
    rng = np.random.default_rng(5)
    member = AccelerationMember(2, 0.7, 1.0)
    sigma = 0.05                 # per sample, each component of Ĝ^+ e (Ĝ = I)
    samples = []
    for i in range(60_000):
        member.step(H, rng.normal(0.0, sigma, 2), np.zeros(2), np.eye(2))
        if i > 2000 and i % 25 == 0:
            samples.append(member.accel.copy())
    measured = float(np.mean(np.sum(np.array(samples) ** 2, axis=1)))
    predicted = member.accel_variance(2 * sigma ** 2 * H)
    assert measured == pytest.approx(predicted, rel=0.2)
    assert math.isnan(member.accel_variance(math.nan))


def _feed(sel: AccelerationSelector, member: AccelerationMember, t: float, seconds: float,
          accel: tuple[float, float], on_station: bool = True) -> tuple[float, list[bool]]:
    states = []
    for _ in range(int(round(seconds / H))):
        t += H
        member.accel = np.array(accel, dtype=float)
        states.append(sel.update(t, H, member, 1e-6, on_station))
    return t, states


def test_selector_takes_a_steady_acceleration_and_hands_back_when_calm() -> None:
    member = AccelerationMember(2, 0.7, 1.0)
    sel = AccelerationSelector(4.0, 0.002, 3.0, 5.0)
    # Sigma 1 mm/s^2: limit 4 mm/s^2. A steady 10 mm/s^2 is taken once the long mean has
    # caught up (within half of it), not at its first tick.
    t, states = _feed(sel, member, 0.0, 10.0, (0.01, 0.0))
    assert not states[0] and states[-1] and sel.takeovers == 1
    first = states.index(True) * H
    assert 3.0 < first < 8.0
    # Calm: handed back after calm_time below 0.6 x the limit, not before.
    t, states = _feed(sel, member, t, 4.9, (0.001, 0.0))
    assert all(states)
    t, states = _feed(sel, member, t, 0.3, (0.001, 0.0))
    assert not states[-1]
    # A manoeuvre (the schedule leaving its lower rungs) hands back at once.
    sel.reset()
    t, states = _feed(sel, member, t, 10.0, (0.01, 0.0))
    assert states[-1]
    t, states = _feed(sel, member, t, H, (0.01, 0.0), on_station=False)
    assert states == [False]
    # Back on station, the steadiness is timed afresh: hold_time again before taking charge.
    t, states = _feed(sel, member, t, 2.9, (0.01, 0.0))
    assert not any(states)
    t, states = _feed(sel, member, t, 0.2, (0.01, 0.0))
    assert states[-1]


def test_selector_ignores_a_decaying_tail_and_noise() -> None:
    """The tail a velocity step leaves (a decaying estimate) is not steady; noise is small."""
    member = AccelerationMember(2, 0.7, 1.0)
    sel = AccelerationSelector(4.0, 0.002, 3.0, 5.0)
    t, took = 0.0, []
    for _ in range(500):
        t += H
        member.accel = np.array([0.3 * math.exp(-t / 1.5), 0.0])
        took.append(sel.update(t, H, member, 1e-6, True))
    assert not any(took)
    t, states = _feed(sel, member, t, 10.0, (0.003, 0.0))       # below the 4 mm/s^2 limit
    assert not any(states)


def test_a_formation_at_constant_velocity_never_hands_it_the_command() -> None:
    """
    The paper's case: with the member on, the run is the same to the bit (it never takes
    charge), so the constant-velocity figures stand (docs/algorithm.md Sec. 10.2).
    """
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.simulate import simulate
    from formation_keeper.core.supervisor import Supervisor

    runs = []
    for margin in (0.0, 0.7):
        f = ScenarioFile.load('config/default.yaml',
                              {'supervisor': {'accel_estimator_margin': margin}})
        sup = Supervisor(f.supervisor)
        runs.append(simulate(f.scenario, f.supervisor, 60.0, controller=sup).agent0)
        if margin:
            assert sup.accel is not None and sup.accel_selector.takeovers == 0
    assert np.array_equal(runs[0], runs[1])


def test_the_member_needs_the_tracking_mode() -> None:
    """Without tracking gains (the fine mode alone) there is no member: that schedule's runs."""
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.supervisor import Supervisor

    on = ScenarioFile.load('config/default.yaml').supervisor
    assert on.accel_estimator_margin > 0.0 and Supervisor(on).accel is not None
    off = ScenarioFile.load('config/default.yaml',
                            {'supervisor': {'track_estimator_margin': 0.0}}).supervisor
    assert off.accel_estimator_margin > 0.0 and Supervisor(off).accel is None


def test_the_detecting_design_is_quieter_and_runs_until_the_member_is_in_charge() -> None:
    """
    The member detects on its slow design (less noise: a lower take-over limit) and commands
    on it while the offset it would leave on the arc is small; a turning arc changes it to the
    commanding design, a hand-back back to the detecting one (docs/algorithm.md Sec. 10.2).
    """
    fast = AccelerationMember(2, 0.7, 1.0)
    member = AccelerationMember(2, 0.7, 1.0, detect_margin=0.35)
    assert (member.margin, member.command_margin, fast.margin) == (0.35, 0.7, 0.7)
    # Halving lambda cuts the filtered estimate's noise variance about 15 times (the Lyapunov
    # figure: about p^4).
    ratio = member.accel_variance(1.0) / fast.accel_variance(1.0)
    assert 0.055 < ratio < 0.08, ratio
    sel = AccelerationSelector(4.0, 0.002, 3.0, 5.0, turn_offset=0.02)
    # A slow arc: 6 mm/s^2 turning at 0.012 rad/s leaves 10 w a / p^3 = 5 mm: slow design.
    member.turn_rate = 0.012
    t, states = _feed(sel, member, 0.0, 10.0, (0.006, 0.0))
    assert states[-1] and member.margin == 0.35
    # Faster turning (0.1 rad/s: 4.1 cm): the commanding design, for good while in charge.
    member.turn_rate = 0.1
    t, states = _feed(sel, member, t, H, (0.006, 0.0))
    assert states[-1] and member.margin == 0.7
    member.turn_rate = 0.0
    t, states = _feed(sel, member, t, 1.0, (0.006, 0.0))
    assert all(states) and member.margin == 0.7
    # Handed back (off station): the detecting design again.
    t, states = _feed(sel, member, t, H, (0.006, 0.0), on_station=False)
    assert states == [False] and member.margin == 0.35


def test_the_turn_rate_of_a_turning_estimate_is_found() -> None:
    """The low-passed turn rate of the filtered estimate follows an acceleration that turns."""
    member = AccelerationMember(2, 0.7, 1.0, detect_margin=0.35)
    omega = 0.03
    t = 0.0
    for _ in range(int(120.0 / H)):
        t += H
        member.accel = 0.01 * np.array([math.cos(omega * t), math.sin(omega * t)])
        # step() updates the rate from the filtered estimate; feed it a matching raw one.
        member.z1[:] = 0.0
        member.z2[:, 2] = -member.accel
        member.step(H, np.zeros(2), np.zeros(2), np.eye(2))
    assert member.turn_rate == pytest.approx(omega, rel=0.05)
    assert member.turn_offset(0.35) == pytest.approx(10 * omega * 0.01 / 0.525 ** 3, rel=0.05)


@pytest.mark.parametrize('radius, speed', [(25.0, 0.35), (20.0, 0.25)])
def test_slow_arcs_are_held_within_three_centimetres(radius: float, speed: float) -> None:
    """
    The arc target on slow arcs (4.9 and 3.1 mm/s^2), reduced: default parameters, three
    seeds, steady RMS (second half of 120 s) at most 3 cm, the member in charge. Detecting on
    the commanding design (``accel_detect_margin: 0``, the sixth session's member) never put it
    in charge on these runs and held 3.2-4.7 cm (measured when this test was written). The full
    figures: ``benchmarks/bench_manoeuvres.py``.
    """
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.simulate import simulate
    from formation_keeper.core.supervisor import Supervisor

    def rms(detect: float, seed: int) -> tuple[float, int]:
        f = ScenarioFile.load('config/default.yaml',
                              {'neighbor_sim': {'path_segments': [1000.0, speed, speed / radius]},
                               'supervisor': {'accel_detect_margin': detect}})
        sup = Supervisor(f.supervisor)
        res = simulate(f.scenario, f.supervisor, 120.0, seed=seed, controller=sup)
        half = res.t >= 60.0
        return float(np.sqrt(np.mean(res.range_error[half] ** 2))), \
            sup.accel_selector.takeovers

    for seed in (1, 2, 3):
        value, takeovers = rms(0.35, seed)
        assert value <= 0.03 and takeovers >= 1, (seed, value, takeovers)


def test_a_decaying_tail_is_not_steady_for_the_detecting_design() -> None:
    """
    With a slower detecting design the take-over also needs the estimate not to decay (at
    least NOT_DECAYING of its long mean's magnitude): a tail decaying over 10 s passes the
    steadiness band for the hold time but is refused; a steady value is taken. A single design
    keeps the rule without it (as before).
    """
    def tail(member: AccelerationMember) -> list[bool]:
        sel = AccelerationSelector(4.0, 0.002, 3.0, 5.0, turn_offset=0.02)
        states, t = [], 0.0
        for _ in range(int(8.0 / H)):          # the long mean warmed on 30 mm/s^2
            t += H
            member.accel = np.array([0.03, 0.0])
            sel.update(t, H, member, 1e-6, False)
        for _ in range(int(20.0 / H)):
            t += H
            member.accel = np.array([0.03 * math.exp(-(t - 8.0) / 10.0), 0.0])
            states.append(sel.update(t, H, member, 1e-6, True))
        return states

    assert not any(tail(AccelerationMember(2, 0.7, 1.0, detect_margin=0.35)))
    assert any(tail(AccelerationMember(2, 0.7, 1.0)))          # the single design: taken
    sel = AccelerationSelector(4.0, 0.002, 3.0, 5.0, turn_offset=0.02)
    _, states = _feed(sel, AccelerationMember(2, 0.7, 1.0, detect_margin=0.35), 0.0, 10.0,
                      (0.03, 0.0))
    assert states[-1]
