"""
The trials of a sweep: scenarios drawn around a parameters file, and the runs of one trial.

:func:`make_trials` draws ``N`` scenarios around the one in ``CONFIG`` (a parameters file with
``neighbor_sim`` and ``supervisor`` sections, taken apart by :class:`BaseScenario`);
:func:`run_trial` runs every controller of a trial (:data:`CONTROLLER_NAMES`:
``supervisor``, ``oracle``, ``extremum_seeking``, ``ekf``; :mod:`formation_keeper.baselines`) on
its scenario and returns one row per controller (the columns of
:mod:`formation_keeper.sweep.columns`), with the run's ``success`` as
:mod:`formation_keeper.sweep.targets` defines it. What may be varied (:data:`VARY_KEYS`):

==========  ===================================================================================
heading     agent 0's heading (unknown to the supervisor), uniform on the full circle
noise       Gaussian range noise, standard deviation uniform in [0, 10] cm
start       start 1-30 m from the target (uniform), at a uniform bearing
formation   a random non-degenerate triangle (sides 2-8 m, smallest angle >= 20 deg,
            ``sigma_min(G) / sigma_max(G) >= 0.2``) with a random target 1-6 m from its centroid
            (every desired distance >= 1 m), at a random orientation; the supervisor's nominal
            shape is the true one
rate        range rate = control rate, uniform in [10, 100] Hz
==========  ===================================================================================

Every trial draws every value, varied or not, in one fixed order from
``numpy.random.default_rng([seed, trial])``, so a trial is the same whatever is varied, however
many jobs run it and on which machine. What is not varied comes from ``CONFIG``; the desired
distances are always the exact ones of the trial's target (``formation_scenario``), so a file's
rounded distances do not add a miss-alignment. The formation's motion is the trial's
manoeuvre (:mod:`formation_keeper.sweep.manoeuvres`), drawn after everything above from a
generator of its own: by default ``straight``, the base's (``formation_velocity`` and its path:
``path_segments``, ``path_repeat``, ``formation_rotates``), so that a sweep without
``--manoeuvres`` is the sweep as before; :class:`BaseScenario` fits the true formation at
t = 0. Agent 0's base (:mod:`formation_keeper.sweep.bases`) is drawn last, from a generator of
its own too: by default the paper's holonomic point, the sweep as before. It replaces the base
settings of ``CONFIG`` in both sections (but for the odometry's errors, ``odom_yaw_drift`` and
``odom_noise_std``, which a unicycle keeps). The duration is fixed (:data:`DEFAULT_DURATION`):
a 30 m start at 2 m/s takes 15 s, the rest is settling and the steady half.

Besides the metrics of ``simulate``, each row has the run's response to the manoeuvres
(:func:`formation_keeper.core.metrics.manoeuvre_response` on the onsets of the trial's path):
the largest range-error norm after an onset once the run has first reached the threshold, and
the slowest return under 10 cm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
import math
from pathlib import Path
import time
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.baselines import CONTROLLERS, make_controller
from formation_keeper.core.config import ScenarioConfig, ScenarioFile, SupervisorConfig
from formation_keeper.core.design import parameter_set_for
from formation_keeper.core.errors import FormationKeeperError
from formation_keeper.core.geometry import g_matrix, least_squares_target, rotation
from formation_keeper.core.metrics import DEFAULT_THRESHOLD, manoeuvre_response
from formation_keeper.core.path import formation_motion
from formation_keeper.core.scenario import formation_scenario
from formation_keeper.core.simulate import simulate
from formation_keeper.sweep.bases import (
    BaseModel,
    DEFAULT_BASE_ACCELERATION,
    DEFAULT_BASE_LAG,
    DEFAULT_BASES,
    draw_base,
)
from formation_keeper.sweep.columns import METRIC_COLUMNS
from formation_keeper.sweep.manoeuvres import (
    DEFAULT_MANOEUVRES,
    draw_manoeuvre,
    Manoeuvre,
)
from formation_keeper.sweep.targets import SETTLED_FRACTION, SUCCESS_RMS_BOUND

FloatArray = NDArray[np.float64]

#: What ``--vary`` may name, in the order the values are drawn.
VARY_KEYS = ('heading', 'noise', 'start', 'formation', 'rate')
#: Controllers a sweep may run, in the order it runs and reports them: the names of the
#: registry :data:`formation_keeper.baselines.CONTROLLERS`, in its order.
CONTROLLER_NAMES = tuple(CONTROLLERS)
#: Simulated seconds per run.
DEFAULT_DURATION = 120.0
#: Ranges of the varied parameters.
NOISE_MAX = 0.10            # m
START_MIN, START_MAX = 1.0, 30.0      # m
RATE_MIN, RATE_MAX = 10.0, 100.0      # Hz
SIDE_MIN, SIDE_MAX = 2.0, 8.0         # m, random triangles
MIN_ANGLE = math.radians(20.0)        # smallest interior angle of a random triangle
MIN_CONDITION = 0.2                   # sigma_min / sigma_max of G for a random triangle
TARGET_MIN, TARGET_MAX = 1.0, 6.0     # m, target distance from the centroid
MIN_DESIRED = 1.0                     # m, smallest desired distance of a random target


@dataclass(frozen=True)
class BaseScenario:
    """The scenario of ``CONFIG`` taken apart into what a trial may vary."""

    scenario: ScenarioConfig
    supervisor: SupervisorConfig
    shape: tuple[tuple[float, float], ...]
    target: tuple[float, float]
    orientation: float
    offset: tuple[float, float]
    start_distance: float
    start_bearing: float

    @classmethod
    def from_file(cls, path: str | Path) -> 'BaseScenario':
        """Load ``path`` and fit its true formation as a rotated, shifted nominal shape."""
        sf = ScenarioFile.load(path)
        parameter_set_for(sf.supervisor)      # refuse a bad geometry at load, by parameter
        shape = np.array(sf.supervisor.nominal_neighbor_positions, dtype=float)
        world = np.array(sf.scenario.neighbor_positions, dtype=float)
        if shape.shape != world.shape:
            raise FormationKeeperError(f'{path}: the supervisor and neighbor_sim sections '
                                       'name different numbers of neighbours')
        # 2-D Procrustes: world ~ shape R^T + offset.
        cs, cw = shape.mean(axis=0), world.mean(axis=0)
        a, b = shape - cs, world - cw
        angle = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                           float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
        offset = cw - rotation(angle) @ cs
        target = least_squares_target(shape, np.array(sf.supervisor.desired_distances))
        target_world = rotation(angle) @ target + offset
        rel = np.array(sf.scenario.agent0_position) - target_world
        return cls(sf.scenario, sf.supervisor, tuple((float(x), float(y)) for x, y in shape),
                   (float(target[0]), float(target[1])), angle,
                   (float(offset[0]), float(offset[1])), float(np.hypot(*rel)),
                   math.atan2(float(rel[1]), float(rel[0])))


@dataclass(frozen=True)
class Trial:
    """One randomised scenario, with everything needed to build and run it."""

    index: int
    seed: int
    heading: float
    noise_std: float
    start_distance: float
    start_bearing: float
    rate: float
    orientation: float
    shape: tuple[tuple[float, float], ...]
    target: tuple[float, float]
    base: BaseScenario
    controllers: tuple[str, ...]
    duration: float
    threshold: float
    rms_bound: float
    manoeuvre: Manoeuvre
    base_model: BaseModel = BaseModel('holonomic')

    def configs(self) -> tuple[ScenarioConfig, SupervisorConfig]:
        """The (truth, supervisor) pair of this trial."""
        base = self.base
        scn = base.scenario
        sup = base.supervisor
        scenario_overrides = {
            'range_rate': self.rate, 'noise_std': self.noise_std, 'seed': self.seed,
            'tick_on_range': scn.tick_on_range,       # the node's ticks on arrival, if modelled
            'noise_bound': scn.noise_bound, 'outlier_rate': scn.outlier_rate,
            'outlier_min': scn.outlier_min, 'outlier_max': scn.outlier_max,
            'dropout_rate': scn.dropout_rate, 'range_bias': list(scn.range_bias),
            # The manoeuvre's path: it starts at the heading of formation_velocity (below).
            'path_segments': [v for segment in self.manoeuvre.segments for v in segment],
            'path_repeat': self.manoeuvre.repeat, 'formation_rotates': self.manoeuvre.rotates,
            **self.base_model.scenario_overrides(scn)}
        skip = {'neighbor_names', 'desired_distances', 'nominal_neighbor_positions',
                'target_side'}
        supervisor_overrides: dict[str, Any] = {}
        for name in SupervisorConfig.__dataclass_fields__:
            if name in skip:
                continue
            value = getattr(sup, name)
            supervisor_overrides[name] = list(value) if isinstance(value, tuple) else value
        supervisor_overrides['control_rate'] = self.rate
        supervisor_overrides['stale_timeout'] = max(sup.stale_timeout, 2.0 / self.rate)
        supervisor_overrides.update(self.base_model.supervisor_overrides())
        return formation_scenario(
            np.array(self.shape), np.array(self.target), orientation=self.orientation,
            offset=base.offset, velocity=scn.formation_velocity,
            start_distance=self.start_distance, start_bearing=self.start_bearing,
            heading=self.heading, scenario_overrides=scenario_overrides,
            supervisor_overrides=supervisor_overrides)

    def parameters(self) -> dict[str, Any]:
        """The scenario columns of this trial's rows."""
        shape = np.array(self.shape)
        g = g_matrix(shape, np.array(self.target))     # eq. 13 (eq. 17 for n = 2)
        s = np.linalg.svd(g, compute_uv=False)
        desired = np.linalg.norm(shape - np.array(self.target)[None, :], axis=1)
        return {'trial': self.index, 'seed': self.seed, 'heading_rad': self.heading,
                'noise_std_m': self.noise_std, 'start_distance_m': self.start_distance,
                'start_bearing_rad': self.start_bearing, 'rate_hz': self.rate,
                'orientation_rad': self.orientation,
                'shape': ' '.join(f'{v:.4f}' for v in shape.ravel()),
                'target': ' '.join(f'{v:.4f}' for v in self.target),
                'desired_distances': ' '.join(f'{v:.4f}' for v in desired),
                'g_condition': float(s[-1] / s[0]), 'duration_s_set': self.duration,
                **self.manoeuvre.columns(), **self.base_model.columns()}


def random_triangle(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """
    A non-degenerate triangle and a target for it (formation frame).

    Sides in [SIDE_MIN, SIDE_MAX], every angle >= MIN_ANGLE, ``sigma_min(G) / sigma_max(G)``
    of eq. 13 >= MIN_CONDITION; the target 1-6 m from the centroid at a uniform bearing with
    every desired distance >= MIN_DESIRED. Rejection sampling (a few draws on average).
    """
    while True:
        pts = rng.uniform(0.0, SIDE_MAX, size=(3, 2))
        sides = np.array([np.linalg.norm(pts[i] - pts[(i + 1) % 3]) for i in range(3)])
        if sides.min() < SIDE_MIN or sides.max() > SIDE_MAX:
            continue
        a, b, c = sides
        angles = np.arccos(np.clip([(b * b + c * c - a * a) / (2 * b * c),
                                    (a * a + c * c - b * b) / (2 * a * c),
                                    (a * a + b * b - c * c) / (2 * a * b)], -1.0, 1.0))
        if angles.min() < MIN_ANGLE:
            continue
        g = g_matrix(pts)
        s = np.linalg.svd(g, compute_uv=False)
        if s[-1] / s[0] < MIN_CONDITION:
            continue
        pts = pts - pts.mean(axis=0)
        break
    while True:
        radius = rng.uniform(TARGET_MIN, TARGET_MAX)
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        target = radius * np.array([math.cos(bearing), math.sin(bearing)])
        if np.linalg.norm(pts - target[None, :], axis=1).min() >= MIN_DESIRED:
            return pts, target


def make_trials(base: BaseScenario, trials: int, vary: Sequence[str], seed: int,
                controllers: Sequence[str], duration: float = DEFAULT_DURATION,
                threshold: float = DEFAULT_THRESHOLD,
                rms_bound: float = SUCCESS_RMS_BOUND,
                manoeuvres: Sequence[str] = DEFAULT_MANOEUVRES,
                bases: Sequence[str] = DEFAULT_BASES,
                base_lag: tuple[float, float] = DEFAULT_BASE_LAG,
                base_acceleration: tuple[float, float] = DEFAULT_BASE_ACCELERATION
                ) -> list[Trial]:
    """
    Draw ``trials`` scenarios around ``base`` (see the module docstring for the ranges).

    ``manoeuvres``: the classes a trial's manoeuvre is drawn from
    (:data:`~formation_keeper.sweep.manoeuvres.MANOEUVRE_CLASSES`, expanded); ``bases``: those
    its base is drawn from (:data:`~formation_keeper.sweep.bases.BASE_CLASSES`, expanded), a
    unicycle's lag and acceleration limit in ``base_lag`` and ``base_acceleration`` (checked).
    """
    out = []
    varied = set(vary)
    for i in range(trials):
        rng = np.random.default_rng([seed, i])
        heading = rng.uniform(-math.pi, math.pi)
        noise = rng.uniform(0.0, NOISE_MAX)
        start = rng.uniform(START_MIN, START_MAX)
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        formation_rng = np.random.default_rng(rng.integers(2**63))
        orientation = rng.uniform(-math.pi, math.pi)
        rate = rng.uniform(RATE_MIN, RATE_MAX)
        noise_seed = int(rng.integers(1, 2**31 - 1))
        # Last, each from a generator of its own: the draws above do not depend on them (nor
        # the manoeuvre on the base).
        manoeuvre = draw_manoeuvre(tuple(manoeuvres),
                                   np.random.default_rng(rng.integers(2**63)), duration,
                                   base.scenario)
        base_model = draw_base(tuple(bases), np.random.default_rng(rng.integers(2**63)),
                               base_lag, base_acceleration)
        shape: tuple[tuple[float, float], ...] = base.shape
        target = base.target
        if 'formation' in varied:
            pts, tgt = random_triangle(formation_rng)
            shape = tuple((float(x), float(y)) for x, y in pts)
            target = (float(tgt[0]), float(tgt[1]))
        else:
            orientation = base.orientation
        out.append(Trial(
            index=i, seed=noise_seed,
            heading=heading if 'heading' in varied else base.scenario.agent0_heading,
            noise_std=noise if 'noise' in varied else base.scenario.noise_std,
            start_distance=start if 'start' in varied else base.start_distance,
            start_bearing=bearing if 'start' in varied else base.start_bearing,
            rate=rate if 'rate' in varied else base.supervisor.control_rate,
            orientation=orientation, shape=shape, target=target, base=base,
            controllers=tuple(controllers), duration=duration, threshold=threshold,
            rms_bound=rms_bound, manoeuvre=manoeuvre, base_model=base_model))
    return out


def run_trial(trial: Trial) -> list[dict[str, Any]]:
    """Run every controller of ``trial`` on its scenario; one row per controller."""
    params = trial.parameters()
    rows = []
    try:
        scn, sup = trial.configs()
        # The geometry and P as well: a trial the supervisor cannot be built for is an error
        # row for every controller, not a supervisor crash beside baselines that ran.
        parameter_set_for(sup)
    except FormationKeeperError as exc:
        return [{**params, 'controller': name, 'success': False, 'error': str(exc)}
                for name in trial.controllers]
    onsets = formation_motion(scn).onsets(trial.duration)
    for name in trial.controllers:
        row: dict[str, Any] = {**params, 'controller': name}
        started = time.perf_counter()
        try:
            result = simulate(scn, sup, trial.duration, threshold=trial.threshold,
                              controller_factory=partial(make_controller, name, config=sup))
        except Exception as exc:  # a crash of one controller must not lose the sweep
            row.update(success=False, error=f'{type(exc).__name__}: {exc}')
            rows.append(row)
            continue
        m = result.metrics
        row.update({k: m[k] for k in METRIC_COLUMNS})
        below = np.nonzero(result.range_error <= trial.threshold)[0]
        row['first_reach_time_s'] = float(result.t[below[0]]) if below.size else None
        row.update(manoeuvre_response(result.t, result.range_error, onsets, trial.threshold))
        rms = m['steady_rms_range_error_m']
        conv = m['convergence_time_s']
        settled = conv is not None and conv <= (1.0 - SETTLED_FRACTION) * trial.duration
        row['success'] = bool(settled and rms is not None and rms <= trial.rms_bound)
        row['wall_time_s'] = time.perf_counter() - started
        row['error'] = ''
        rows.append(row)
    return rows
