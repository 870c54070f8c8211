"""E, C, M and S against closed forms and a fine ODE solver (sections of docs/algorithm.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.controller import CertaintyEquivalenceController
from formation_keeper.core.estimator import MultiEstimator
from formation_keeper.core.linear import A0, B, C, double_pole_gains
from formation_keeper.core.monitor import Monitor
from formation_keeper.core.parameter_set import Ball, ParameterSet
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.switching import DwellTimeSwitching

TRIANGLE = {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
            'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]}


def test_gains_place_double_poles() -> None:
    """F and k give (s + p)^2 for A = A_0 - b f and A_0 + k c (docs/algorithm.md Sec. 3)."""
    f, k = double_pole_gains(1.5)
    for mat in (A0 - np.outer(B, f), A0 + np.outer(k, C)):
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(mat).real), [-1.5, -1.5],
                                   atol=1e-6)


def test_estimator_error_obeys_r_dot_equals_r_a() -> None:
    """R = Z_1 + G Z_2 - Q satisfies dR/dt = R A without errors (eqs. 25-26, misprint fixed)."""
    rng = np.random.default_rng(3)
    g = rng.standard_normal((2, 2)) + 2 * np.eye(2)
    f, _ = double_pole_gains(1.5)
    est = MultiEstimator(2, f)
    z1 = rng.standard_normal((2, 2))
    z2 = rng.standard_normal((2, 2))
    q = rng.standard_normal((2, 2))

    def u_of(t: float) -> np.ndarray:
        return np.array([math.sin(t), math.cos(2 * t)])

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        a1, a2, qq = s[:4].reshape(2, 2), s[4:8].reshape(2, 2), s[8:].reshape(2, 2)
        u = u_of(t)
        e = qq @ B                        # e = Q b without errors
        d1, d2 = est.derivative(a1, a2, e, u)
        dq = qq @ A0 + np.outer(g @ u, C)  # Q' = Q A_0 + G u c (eqs. 15-16)
        return np.concatenate([d1.ravel(), d2.ravel(), dq.ravel()])

    sol = solve_ivp(rhs, (0, 3), np.concatenate([z1.ravel(), z2.ravel(), q.ravel()]),
                    rtol=1e-11, atol=1e-12)
    end = sol.y[:, -1]
    r0 = z1 + g @ z2 - q
    r3 = end[:4].reshape(2, 2) + g @ end[4:8].reshape(2, 2) - end[8:].reshape(2, 2)
    np.testing.assert_allclose(r3, r0 @ expm(est.a * 3.0), atol=1e-8)


def test_controller_with_true_g_gives_q_dot_q_a0_plus_kc() -> None:
    """Eq. 27 with Ĝ = G and R = 0: Q' = Q (A_0 + k c)."""
    rng = np.random.default_rng(4)
    g = rng.standard_normal((3, 2))      # n = 4: left inverse
    _, k = double_pole_gains(1.5)
    ctrl = CertaintyEquivalenceController(k)
    q = g @ rng.standard_normal((2, 2))  # columns in range(G)
    z2 = rng.standard_normal((2, 2))
    z1 = q - g @ z2                      # R = 0
    u = ctrl.rate(g, z1, z2)
    np.testing.assert_allclose(q @ A0 + np.outer(g @ u, C), q @ (A0 + np.outer(k, C)),
                               atol=1e-10)


def test_monitor_signal_is_the_weighted_integral() -> None:
    """Eq. 29: trace([I P] W [I P]^T) equals the forgetting integral of the readout error."""
    mon = Monitor(2, 0.3)
    rng = np.random.default_rng(5)
    p = rng.standard_normal((2, 2))
    phis = rng.standard_normal((400, 4))
    dt = 0.01
    integral = 0.0
    w = np.zeros((4, 4))
    for phi in phis:
        w = math.exp(-2 * 0.3 * dt) * w + np.outer(phi, phi) * dt
        err = phi[:2] + p @ phi[2:]        # [I P] phi = ê_P - e
        integral = math.exp(-2 * 0.3 * dt) * integral + float(err @ err) * dt
    mon.w = w
    assert mon.signal(p) == pytest.approx(integral, rel=1e-12)


def test_switching_respects_dwell_time_and_computation_time() -> None:
    """Switches are >= tau_D apart; X is sampled tau_C before the decision."""
    balls = [Ball(np.eye(2) * 3, 1.0), Ball(-np.eye(2) * 3, 1.0)]
    pset = ParameterSet(balls, balls[0].center)
    logic = DwellTimeSwitching(pset, dwell_time=1.0, computation_time=0.2)
    w22 = np.eye(2)
    switch_times = []
    t = 0.0
    dt = 0.01
    for i in range(1000):
        t += dt
        target = -3 * np.eye(2) if (i // 150) % 2 else 3 * np.eye(2) + 0.1 * (i % 7)
        event = logic.advance(dt, -target @ w22, w22, 0.0)
        if event is not None and event.switched:
            switch_times.append(t)
    assert len(switch_times) >= 4
    assert np.min(np.diff(switch_times)) >= 1.0 - 1e-9


def test_no_switch_when_the_current_estimate_is_best() -> None:
    """M(X, P_X) < M(X, Ĝ) is strict: the optimal estimate is kept."""
    c = np.eye(2) * 3
    pset = ParameterSet([Ball(c, 1.0)], c)
    logic = DwellTimeSwitching(pset, 1.0, 0.0)
    for _ in range(500):
        logic.advance(0.01, -c @ np.eye(2), np.eye(2), 0.0)
    assert logic.switches == 0


def _rhs_composed(cfg: SupervisorConfig, g_hat: np.ndarray, e: np.ndarray):  # type: ignore[no-untyped-def]
    """
    The 17 ODEs of docs/algorithm.md Sec. 3 composed from the named pieces, built from ``cfg``.

    E (``MultiEstimator.derivative``, eqs. 25-26), C (``CertaintyEquivalenceController.rate``,
    eq. 27), the integrator (eq. 11) and M (``Monitor.phi``/``Monitor.derivative``, eq. 28),
    each made here from the configuration's constants, not taken from the Supervisor under test:
    what its fused row system must reproduce.
    """
    f, k = double_pole_gains(1.5 * cfg.estimator_margin)
    m = 2 if cfg.n == 2 else cfg.n - 1
    est = MultiEstimator(m, f)
    ctrl = CertaintyEquivalenceController(k)
    mon = Monitor(m, cfg.convergence_rate)

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        z1, z2 = s[:2 * m].reshape(m, 2), s[2 * m:2 * m + 4].reshape(2, 2)
        w = s[2 * m + 6:].reshape(m + 2, m + 2)
        u = ctrl.rate(g_hat, z1, z2)                     # eq. 27
        dz1, dz2 = est.derivative(z1, z2, e, u)          # eqs. 25-26
        dw = mon.derivative(w, mon.phi(z1, z2, e))       # eq. 28
        return np.concatenate([dz1.ravel(), dz2.ravel(), u, dw.ravel()])   # u_0' = u (11)
    return rhs


def test_composed_pieces_are_the_papers_17_odes() -> None:
    """The composition of E, C and M is eqs. 25-28 written out (misprint fixed: u, not v)."""
    cfg = SupervisorConfig.from_params(TRIANGLE)
    sup = Supervisor(cfg)
    rng = np.random.default_rng(7)
    g_hat = sup.g_hat
    e = rng.standard_normal(2)
    f, k = double_pole_gains(1.5 * cfg.estimator_margin)
    a = A0 - np.outer(B, f)
    lam0 = cfg.convergence_rate
    for _ in range(5):
        s = rng.standard_normal(26)
        z1, z2, w = s[:4].reshape(2, 2), s[4:8].reshape(2, 2), s[10:].reshape(4, 4)
        u = np.linalg.solve(g_hat, (z1 + g_hat @ z2) @ k)
        phi = np.concatenate([z1 @ B - e, z2 @ B])
        by_hand = np.concatenate([(z1 @ a + np.outer(e, f)).ravel(),
                                  (z2 @ a + np.outer(u, C)).ravel(), u,
                                  (-2 * lam0 * w + np.outer(phi, phi)).ravel()])
        np.testing.assert_allclose(_rhs_composed(cfg, g_hat, e)(0.0, s), by_hand,
                                   rtol=1e-12, atol=1e-12)


def test_sampled_data_integration_matches_a_fine_ode_solution() -> None:
    """
    The Supervisor's fused row system agrees with the composed E, C, M under DOP853.

    Exact E, C, u_0 at 1e-9; Simpson on M at 1e-6 (h = 0.02 s, irregular steps).
    """
    cfg = SupervisorConfig.from_params({**TRIANGLE, 'max_speed': 0.0, 'dwell_time': 100.0,
                                        'computation_time': 0.0, 'gate_enabled': False})
    sup = Supervisor(cfg)
    ranges = np.array([3.0, 2.5, 6.0])
    for i in range(3):
        sup.add_range(i, 0.0, float(ranges[i]))
    sup.update(0.0)
    e = sup.snapshot().e
    state = np.zeros(26)
    state[[0, 2]] = e          # the estimator starts at the first measurement: Z_1 b = e
    np.testing.assert_array_equal(sup.estimator_state[0][:, 0], e)
    t = 0.0
    for tick in range(1, 26):
        t_new = tick * 0.02 + (0.003 if tick % 3 else 0.0)  # irregular steps
        sol = solve_ivp(_rhs_composed(cfg, sup.g_hat, e), (t, t_new), state, rtol=1e-12,
                        atol=1e-14, method='DOP853')
        state = sol.y[:, -1]
        for i in range(3):
            sup.add_range(i, t_new, float(ranges[i]))
        sup.update(t_new)
        t = t_new
    snap = sup.snapshot()
    np.testing.assert_allclose(snap.velocity, state[8:10], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sup.monitor.w, state[10:].reshape(4, 4), rtol=1e-6,
                               atol=1e-10)


def test_saturation_drives_the_estimator_with_the_applied_rate() -> None:
    """With max_speed binding, |u_0| <= max_speed and Z_2 follows the applied rate (§9.5)."""
    cfg = SupervisorConfig.from_params({**TRIANGLE, 'max_speed': 0.5, 'gate_enabled': False})
    sup = Supervisor(cfg)
    ranges = [12.0, 11.0, 15.0]
    for i in range(3):
        sup.add_range(i, 0.0, ranges[i])
    sup.update(0.0)
    saturated = 0
    for tick in range(1, 200):
        t = tick * 0.02
        z2_before = sup.estimator_state[1]
        u_before = sup.velocity
        for i in range(3):
            sup.add_range(i, t, ranges[i])
        cmd = sup.update(t)
        assert np.linalg.norm(cmd.velocity) <= 0.5 + 1e-12
        if cmd.saturated:
            saturated += 1
            ubar = (cmd.velocity - u_before) / 0.02
            # Z_2' = Z_2 A + ubar c with ubar held: exact solution over the step.
            a = sup.estimator.a
            aug = np.zeros((3, 3))
            aug[:2, :2] = a.T
            aug[:2, 2] = C
            expected = np.zeros((2, 2))
            for row in range(2):
                big = np.zeros((3, 3))
                big[:2, :2] = a.T
                big[:2, 2] = C * ubar[row]
                x = expm(big * 0.02) @ np.concatenate([z2_before[row], [1.0]])
                expected[row] = x[:2]
            np.testing.assert_allclose(sup.estimator_state[1], expected, atol=1e-10)
    assert saturated > 10


def test_jittered_steps_use_an_exact_taylor_correction() -> None:
    """Timer jitter: T(h) from the nominal step plus a Taylor term equals expm to 1e-13."""
    cfg = SupervisorConfig.from_params(TRIANGLE)
    sup = Supervisor(cfg)
    for gains in (sup.coarse, sup.fine):
        assert gains is not None
        mat, sat = gains.mats
        for h in (0.0201, 0.0193, 0.021, 0.02):
            tr = gains.transition(h)
            full, half = expm(mat * h), expm(mat * h / 2)
            np.testing.assert_allclose(tr.step[:, :6], full, atol=1e-13)
            np.testing.assert_allclose(tr.half, half, atol=1e-13)
            # phi columns: Z_1 b - e (x[0] - x[2]) and Z_2 b (x[3]) at 0, h/2, h.
            for j, t_mat in enumerate((np.eye(6), half, full)):
                np.testing.assert_allclose(tr.step[:, 6 + j], t_mat[:, 0] - t_mat[:, 2],
                                           atol=1e-13)
                np.testing.assert_allclose(tr.step[:, 9 + j], t_mat[:, 3], atol=1e-13)
            sat_full = expm(sat * h)
            np.testing.assert_allclose(tr.sat_half, expm(sat * h / 2), atol=1e-13)
            np.testing.assert_allclose(tr.sat_step[:, :2], sat_full[:, :2], atol=1e-13)
            # phi = z_2 b of the saturated row at h/2 and h.
            np.testing.assert_allclose(tr.sat_step[:, 2], expm(sat * h / 2)[:, 0], atol=1e-13)
            np.testing.assert_allclose(tr.sat_step[:, 3], sat_full[:, 0], atol=1e-13)
        far = gains.transition(0.5)
        np.testing.assert_allclose(far.step[:, :6], expm(mat * 0.5), atol=1e-12)


def test_row_generator_is_assembled_from_the_pieces() -> None:
    """The generator M is the block matrix of docs/algorithm.md Sec. 9.2, and eq. 27 in rows."""
    cfg = SupervisorConfig.from_params(TRIANGLE)
    sup = Supervisor(cfg)
    rng = np.random.default_rng(8)
    for gains, margin in ((sup.coarse, cfg.estimator_margin), (sup.fine,
                                                                 cfg.fine_estimator_margin)):
        assert gains is not None
        f, k = double_pole_gains(1.5 * margin)
        a = A0 - np.outer(B, f)
        kc = np.outer(k, C)
        block = np.zeros((6, 6))          # rows/columns: z_1 (2), e (1), z_2 (2), u_0 (1)
        block[0:2, 0:2], block[0:2, 3:5], block[0:2, 5] = a, kc, k
        block[2, 0:2] = f
        block[3:5, 3:5], block[3:5, 5] = a + kc, k
        np.testing.assert_allclose(gains.mats[0], block, atol=1e-14)
        sat = np.zeros((3, 3))
        sat[0:2, 0:2], sat[2, 0:2] = a, C
        np.testing.assert_allclose(gains.mats[1], sat, atol=1e-14)
        # Eq. 27 written as the paper does equals its row form (W = G^+ Z_1).
        g = rng.standard_normal((3, 2))
        z1, z2 = rng.standard_normal((3, 2)), rng.standard_normal((2, 2))
        ctrl = gains.controller
        np.testing.assert_allclose(ctrl.rate(g, z1, z2),
                                   ctrl.row_rate(np.linalg.pinv(g) @ z1, z2), atol=1e-12)


def test_start_and_resume_set_the_readout_along_b() -> None:
    """Z_1 b = e after match_readout; shift_readout moves Z_1 b by delta; only along b."""
    rng = np.random.default_rng(9)
    z1 = rng.standard_normal((3, 2))
    before = z1.copy()
    e = rng.standard_normal(3)
    MultiEstimator.match_readout(z1, e)
    np.testing.assert_allclose(z1 @ B, e, atol=1e-12)
    orth = np.array([-B[1], B[0]])
    np.testing.assert_allclose(z1 @ orth, before @ orth, atol=1e-12)
    delta = rng.standard_normal(3)
    MultiEstimator.shift_readout(z1, delta)
    np.testing.assert_allclose(z1 @ B, e + delta, atol=1e-12)


def test_links_error_is_the_geometry_error_vector() -> None:
    """The intake's fast e (eq. 7, differenced) equals geometry.error_vector, n = 2, 3, 4."""
    from formation_keeper.core.gate import RangeGate
    from formation_keeper.core.geometry import error_vector
    from formation_keeper.core.links import RangeLinks
    rng = np.random.default_rng(10)
    for n in (2, 3, 4):
        desired = rng.uniform(1.0, 5.0, n)
        links = RangeLinks(desired, 0.05, 200.0, [RangeGate(enabled=False) for _ in range(n)])
        ranges = rng.uniform(1.0, 9.0, n)
        for i, y in enumerate(ranges):
            assert links.offer(i, 0.1, float(y)) == 'accepted'
        np.testing.assert_allclose(links.error(), error_vector(ranges, desired), rtol=1e-13)


def test_input_log_round_trip_and_malformed_records() -> None:
    """encode/decode of the input log are inverse; a malformed record is refused by name."""
    from formation_keeper.core.errors import FormationKeeperError
    from formation_keeper.core.inputlog import decode_inputs, encode_inputs
    from formation_keeper.core.types import Status
    samples = [(0, 1.25, 3.5, 1.2), (2, 1.26, float('nan'), 0.0)]
    for status in Status:
        data = encode_inputs(1.3, 7, [0.1, -0.2], status, samples)
        tick = decode_inputs(data)
        assert (tick.t, tick.tick, tick.velocity, tick.status) == (1.3, 7, (0.1, -0.2), status)
        assert tick.samples[0] == samples[0] and tick.samples[1][:2] == samples[1][:2]
        assert math.isnan(tick.samples[1][2])
    assert decode_inputs(encode_inputs(0.0, 0, [0, 0], 'bogus', [])).status == 'unknown'
    with pytest.raises(FormationKeeperError, match='too short'):
        decode_inputs([0.0, 1.0])
    with pytest.raises(FormationKeeperError, match='does not hold'):
        decode_inputs(encode_inputs(0.0, 0, [0, 0], Status.OK, samples)[:-1])


def test_input_log_batches_round_trip_and_malformed_batches() -> None:
    """join/split of input-log batches are inverse; a message without the label: one record."""
    from formation_keeper.core.errors import FormationKeeperError
    from formation_keeper.core.inputbatch import (
        BATCH_LABEL,
        join_records,
        records_of,
        split_records,
    )
    records = [[1.0, 2.0], [], [3.0, 4.0, 5.0]]
    data = join_records(records)
    assert [list(r) for r in split_records(data, 3)] == records
    assert [list(r) for r in records_of(data, [BATCH_LABEL], [3])] == records
    assert records_of([1.0, 2.0], [], []) == [[1.0, 2.0]]
    assert records_of([1.0, 2.0], ['state'], [2]) == [[1.0, 2.0]]
    for bad, count in ((data[:-1], 3), (data, 4), (data + [0.0], 3), ([2.5, 1.0, 2.0], 1)):
        with pytest.raises(FormationKeeperError, match='batch'):
            split_records(bad, count)


def test_clearing_reset_clears_every_counter() -> None:
    """reset(clear_counters=True) zeroes time resets, guard brakes, mode changes, link books."""
    from formation_keeper.core.config import ScenarioFile
    from formation_keeper.core.saturation import CommandLimiter
    from formation_keeper.core.simulate import simulate
    f = ScenarioFile.load('config/default.yaml')
    sup = Supervisor(f.supervisor)
    simulate(f.scenario, f.supervisor, 30.0, controller=sup)
    sup.update(1.0)                               # time went backwards
    changes = sup.mode_changes          # down the fine ladder: one per rung reached
    assert sup.time_resets == 1 and changes >= 1 and sup.links[0].accepted > 0
    sup.reset()
    assert (sup.time_resets, sup.mode_changes) == (1, changes)
    sup.reset(clear_counters=True)
    assert (sup.time_resets, sup.guard_brakes, sup.mode_changes) == (0, 0, 0)
    assert sup.links[0].accepted == 0 and not sup.fine_mode
    # The guard's brake count, the same way.
    limiter = CommandLimiter(1.0, 0.1, 0.2)
    fast = np.array([3.0, 0.0])
    for t, e in ((0.0, 1.0), (0.2, 2.0)):
        assert limiter.limit(fast, fast)[1]
        limiter.observe(t, True, np.array([e]))
    assert limiter.armed and limiter.brakes == 1
    np.testing.assert_allclose(limiter.limit(fast, fast)[0], 0.2 * fast)
    limiter.reset()
    assert limiter.brakes == 1 and not limiter.armed
    limiter.reset(clear_counters=True)
    assert limiter.brakes == 0


@pytest.mark.parametrize('hold', ['previous', 'latest'])
def test_the_command_after_a_sample_depends_on_it(hold: str) -> None:
    """
    error_hold latest: the command of the tick that takes a sample in depends on it; previous:
    only the next tick's does (e held over the step, docs/algorithm.md Sec. 9.1).
    """
    cfg = SupervisorConfig.from_params({**TRIANGLE, 'error_hold': hold})
    twins = [Supervisor(cfg), Supervisor(cfg)]
    ranges = np.array([3.9, 2.1, 6.2])
    rng = np.random.default_rng(12)
    commands: list[list[np.ndarray]] = [[], []]
    for k in range(40):
        t = 0.02 * k
        noise = rng.normal(0.0, 0.01, 3)
        for which, sup in enumerate(twins):
            for i, y in enumerate(ranges + noise):
                # At tick 30 one twin's n1 sample is 1 cm longer.
                nudge = 0.01 if (which, i, k) == (1, 0, 30) else 0.0
                assert sup.add_range(i, t - 0.005, float(y) + nudge) == 'accepted'
            cmd = sup.update(t)
            assert cmd.status == ('ok' if k >= 1 else 'waiting')
            commands[which].append(cmd.velocity)
    a, b = (np.array(c) for c in commands)
    assert np.array_equal(a[:30], b[:30])
    assert np.any(a[31] != b[31])
    # The tick that took the sample in: its command depends on it only with error_hold latest.
    assert np.any(a[30] != b[30]) == (hold == 'latest')
