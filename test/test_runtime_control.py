"""
Run-time control of the core supervisor (docs/algorithm.md Sec. 9.10): enable/disable, reset
by request and a new shape while running, headless.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile, SupervisorConfig
from formation_keeper.core.design import carry_estimate, parameter_set_for
from formation_keeper.core.geometry import least_squares_target, rotation
from formation_keeper.core.linear import B
from formation_keeper.core.simulate import SimResult, simulate
from formation_keeper.core.supervisor import Supervisor
from formation_keeper.core.types import Command, Status

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ScenarioFile.load(ROOT / 'config' / 'default.yaml')
RATE = 50.0     # control_rate of the shipped files

Action = tuple[float, Callable[[Supervisor], Any]]


class Scripted(Supervisor):
    """A supervisor that runs ``actions`` (time, call) at the first tick at or after each."""

    def __init__(self, config: SupervisorConfig, actions: list[Action]) -> None:
        super().__init__(config)
        self.actions = sorted(actions, key=lambda a: a[0])

    def update(self, t: float, ranges: Any = None) -> Command:
        """Run the due actions, then the tick."""
        while self.actions and t >= self.actions[0][0]:
            self.actions.pop(0)[1](self)
        return super().update(t, ranges)


def _params(f: ScenarioFile) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in f.raw['supervisor'].items()}


def _reshaped(f: ScenarioFile, **shape: list[float]) -> SupervisorConfig:
    return SupervisorConfig.from_params({**_params(f), **shape})


# ------------------------------------------------------------------------- enable/disable
def test_disabled_commands_zero_with_frozen_integrators_and_resumes_without_a_transient() -> None:
    """
    Disabled for 5 s once on station: zero commands, status disabled, nothing integrated; on
    enable the error is what the formation's motion made it, and it only falls from there
    (the stale-resume shift, Sec. 9.8), back under 5 cm within 8 s (11.2 s without the shift).
    """
    t0, t1 = 40.0, 45.0
    frozen: list[tuple[np.ndarray, ...]] = []

    def keep(s: Supervisor) -> None:
        z1, z2 = s.estimator_state
        frozen.append((z1, z2, s.velocity, s.monitor.w.copy(), np.array([s.logic.tau])))

    sup = Scripted(DEFAULT.supervisor, [(t0, lambda s: s.set_enabled(False)),
                                        (t0 + 0.5, keep), (t1 - 0.01, keep),
                                        (t1, lambda s: s.set_enabled(True))])
    res = simulate(DEFAULT.scenario, DEFAULT.supervisor, 80.0, controller=sup)
    k0, k1 = int(t0 * RATE), int(t1 * RATE)
    assert set(res.status[k0:k1]) == {Status.DISABLED}
    assert not np.any(res.velocity[k0:k1])
    assert res.status[k1] == Status.OK and np.any(res.velocity[k1])
    for a, b in zip(*frozen):
        assert np.array_equal(a, b)
    err = res.range_error
    assert err[k0] < 0.05
    assert err[k1] > 1.0                       # the formation moved on meanwhile
    assert err[k1:].max() <= err[k1] + 1e-6
    back = int(np.argmax(err[k1:] < 0.05)) / RATE
    assert 0.0 < back < 8.0, back
    assert res.metrics['final_range_error_m'] < 0.05


def test_disabled_before_the_start_then_enabled_starts_normally() -> None:
    """Disabled from the first tick: disabled until enabled, then waiting, then ok."""
    sup = Scripted(DEFAULT.supervisor, [(0.0, lambda s: s.set_enabled(False)),
                                        (3.0, lambda s: s.set_enabled(True))])
    res = simulate(DEFAULT.scenario, DEFAULT.supervisor, 40.0, controller=sup)
    k = int(3.0 * RATE)
    assert set(res.status[:k]) == {Status.DISABLED}
    assert res.status[k] == Status.WAITING and res.status[k + 1] == Status.OK
    assert res.metrics['converged']


# ----------------------------------------------------------------------------------- reset
def test_restart_is_a_fresh_start_from_the_ranges_held_afterwards() -> None:
    """After restart() the commands are those of a new supervisor fed the same samples."""
    rng = np.random.default_rng(3)
    ranges = np.array([4.0, 5.0, 6.0])
    sup, fresh = Supervisor(DEFAULT.supervisor), Supervisor(DEFAULT.supervisor)
    for k in range(200):
        sup.update(0.02 * k, ranges + rng.normal(0.0, 0.05, 3))
    assert sup.snapshot().status == Status.OK
    sup.restart()
    assert sup.restarts == 1 and sup.snapshot().status == Status.WAITING
    for k in range(200, 400):
        y = ranges + rng.normal(0.0, 0.05, 3)
        a, b = sup.update(0.02 * k, y), fresh.update(0.02 * k, y)
        assert a.status == b.status and np.array_equal(a.velocity, b.velocity)
    assert sup.restarts == 1 and sup.links[0].received == 400     # counters kept


# --------------------------------------------------------------------------------- reshape
def _reshape_run(f: ScenarioFile, distance: float, angle: float, t_change: float = 40.0,
                 duration: float = 90.0) -> tuple[float, float, float, SimResult]:
    """
    Converge, then move agent 0's place by ``distance`` m at ``angle``; return the position
    error to the new place at the change, its peak after it, its mean over the last second.
    """
    scn, cfg = f.scenario, f.supervisor
    x = np.array(scn.neighbor_positions)
    place = least_squares_target(x, np.array(cfg.desired_distances))
    new_place = place + distance * np.array([math.cos(angle), math.sin(angle)])
    new = _reshaped(f, desired_distances=np.linalg.norm(x - new_place, axis=1).tolist())
    sup = Scripted(cfg, [(t_change, lambda s: s.reshape(new))])
    res = simulate(scn, cfg, duration, controller=sup)
    k0 = int(round(t_change * RATE))
    d = np.array(new.desired_distances)
    ks = range(k0, len(res.t), 5)
    target = np.array([least_squares_target(res.neighbors[k], d, guess=res.agent0[k])
                       for k in ks])
    err = np.linalg.norm(res.agent0[k0::5] - target, axis=1)
    return float(err[0]), float(err.max()), float(err[-10:].mean()), res


@pytest.mark.parametrize('config', ['default.yaml', 'fine_mode', 'unicycle.yaml'])
@pytest.mark.parametrize('distance, angle', [(0.5, 0.3), (2.0, 4.0), (4.0, 1.0)])
def test_reshaping_moves_agent0_to_its_new_place_without_overshoot(
        config: str, distance: float, angle: float) -> None:
    """
    A new place d m away: the peak error to it is at most d + 10 %, and agent 0 gets there
    (docs/algorithm.md Sec. 9.10 has the figures); with the default station schedule, with
    the fine mode alone (``track_estimator_margin: 0``) and on a unicycle.
    """
    if config == 'fine_mode':
        f = ScenarioFile.load(ROOT / 'config' / 'default.yaml',
                              {'supervisor': {'track_estimator_margin': 0.0}})
    else:
        f = ScenarioFile.load(ROOT / 'config' / config)
    at_change, peak, end, res = _reshape_run(f, distance, angle)
    assert at_change == pytest.approx(distance, abs=0.05)
    assert peak <= 1.1 * distance, (at_change, peak)
    assert end < 0.05, end
    assert res.status[-1] == Status.OK


def test_reshaping_keeps_the_estimator_and_shifts_the_readout() -> None:
    """
    A change of the distances (n = 3): Z_2, u_0, W, G-hat and the dwell timer stay; Z_1
    moves only along b, by the jump of e (eq. 7); the next ticks run on, status ok.
    """
    f = DEFAULT
    sup = Supervisor(f.supervisor)
    ranges = np.array([4.0, 5.0, 6.0])
    for k in range(300):
        sup.update(0.02 * k, ranges)
    z1, z2 = sup.estimator_state
    before = (z2, sup.velocity, sup.monitor.w.copy(), sup.g_hat.copy(), sup.logic.tau)
    e_before = sup.snapshot().e
    d_new = [d + 0.3 for d in f.supervisor.desired_distances]
    sup.reshape(_reshaped(f, desired_distances=d_new))
    z1_new, z2_new = sup.estimator_state
    after = (z2_new, sup.velocity, sup.monitor.w, sup.g_hat, sup.logic.tau)
    for a, b in zip(before, after):
        assert np.array_equal(a, b)
    e_new = sup.snapshot().e
    sq = ranges ** 2 - np.array(d_new) ** 2
    assert np.allclose(e_new, sq[:-1] - sq[-1])
    delta = z1_new - z1
    assert np.allclose(delta, np.outer(e_new - e_before, B) / (B @ B))
    assert sup.reshapes == 1 and sup.config.desired_distances == tuple(d_new)
    assert sup.update(6.02, ranges).status == Status.OK
    # Only the shape may change: anything else is a programming error.
    with pytest.raises(ValueError, match='only desired_distances'):
        sup.reshape(dataclasses.replace(sup.config, max_speed=1.0))


def test_a_new_nominal_shape_keeps_the_heading_learnt() -> None:
    """
    The estimate carried to the P of a new shape is the new G_f at the heading the old
    estimate stands for (orthogonal Procrustes), inside the new P.
    """
    old_cfg = DEFAULT.supervisor
    old = parameter_set_for(old_cfg)
    g_old = old.geometry.g_formation
    phi = 2.2
    g_hat = g_old @ rotation(phi) + 0.05 * np.random.default_rng(1).normal(size=g_old.shape)
    positions = [0.0, 0.0, 5.0, 1.0, 1.0, 4.0]
    new_cfg = SupervisorConfig.from_params({**_params(DEFAULT),
                                            'nominal_neighbor_positions': positions})
    new = parameter_set_for(new_cfg)
    carried = carry_estimate(g_hat, old, new)
    assert new.contains(carried)
    expected = new.geometry.g_formation @ rotation(phi)
    assert np.linalg.norm(carried - expected) < 0.05 * np.linalg.norm(expected)
    # An estimate the new set holds stays as it is (a change of the distances only).
    assert carry_estimate(old.nominal, old, old) is old.nominal
    sup = Supervisor(old_cfg)
    sup.update(0.0, np.array([4.0, 5.0, 6.0]))
    sup.logic.g_hat = g_hat
    sup.reshape(new_cfg)
    assert np.allclose(sup.g_hat, carried) and sup.pset is not old
