"""
Configuration: ROS 2 parameters files turned into frozen, validated dataclasses.

A scenario file has two sections, ``neighbor_sim`` (the truth) and ``supervisor`` (what agent 0
knows), each ``{ros__parameters: {...}}`` with flat arrays only, so the same file feeds the ROS
nodes with ``--params-file``. Every user-facing parameter is listed once in
:data:`SUPERVISOR_PARAMETERS` or :data:`SCENARIO_PARAMETERS` with its type, default, unit,
bounds and description; the ROS nodes build their ``ParameterDescriptor`` objects from these
tables, and the README's tables are generated from them (``formation-keeper params``), so
documentation and code cannot disagree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from formation_keeper.core.errors import ConfigError, FormationKeeperError

# Types of parameter values, as ROS 2 names them.
DOUBLE = 'double'
INTEGER = 'integer'
BOOL = 'bool'
STRING = 'string'
DOUBLE_ARRAY = 'double[]'
STRING_ARRAY = 'string[]'


@dataclass(frozen=True)
class ParameterSpec:
    """One user-facing parameter: what the ROS descriptor and the README say about it."""

    name: str
    type: str
    default: Any
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = True


def _spec(name: str, type_: str, default: Any, unit: str, description: str,
          minimum: float | None = None, maximum: float | None = None,
          read_only: bool = True) -> ParameterSpec:
    return ParameterSpec(name, type_, default, unit, description, minimum, maximum, read_only)


# Defaults of the design constants were chosen by measurement (docs/tuning.md,
# benchmarks/tune_defaults.py): standard triangle, 5 cm noise, 50 Hz, full-circle heading.
SUPERVISOR_PARAMETERS: tuple[ParameterSpec, ...] = (
    _spec('neighbor_names', STRING_ARRAY, ['n1', 'n2', 'n3'], '',
          'Neighbour names; ranges arrive on range/<name>. At least two.'),
    _spec('desired_distances', DOUBLE_ARRAY, [], 'm',
          'Desired distance d_i to each neighbour, in neighbor_names order (eq. 5). May be set '
          'while running: agent 0 moves to its new place (docs/algorithm.md Sec. 9.10).',
          read_only=False),
    _spec('nominal_neighbor_positions', DOUBLE_ARRAY, [], 'm',
          'Neighbour positions in the formation frame, flat [x1, y1, x2, y2, ...]: the shape '
          'agent 0 believes in (only differences matter). May be set while running, with '
          'desired_distances (docs/algorithm.md Sec. 9.10).', read_only=False),
    _spec('nominal_heading', DOUBLE, 0.0, 'rad',
          "Best guess of the heading of agent 0's command frame relative to the formation "
          'frame.', -2 * math.pi, 2 * math.pi),
    _spec('heading_uncertainty', DOUBLE, math.pi, 'rad',
          'Half-width of the heading interval the parameter set covers (pi = full circle).',
          0.0, math.pi),
    _spec('geometry_tolerance', DOUBLE, 0.05, 'm',
          'How far each true neighbour position may be from the nominal shape.', 0.0, 100.0),
    _spec('target_side', INTEGER, 1, '',
          'n = 2 only: which of the two mirror targets, +1 left of the line from neighbour 1 '
          'to neighbour 2, -1 right of it (eq. 17).', -1, 1),
    _spec('parameter_set', STRING, 'heading_cover', '',
          'How the set P of candidate matrices is built: heading_cover (from the shape and '
          'the heading interval), balls (ball_centers/ball_radii), or unconstrained (the '
          'paper\'s "ignore singularity"; unsafe under noise, for study only).'),
    _spec('ball_centers', DOUBLE_ARRAY, [], '',
          'parameter_set = balls: centres of the Frobenius balls, each an (n_e x 2) matrix '
          'row-major, concatenated.'),
    _spec('ball_radii', DOUBLE_ARRAY, [], '',
          'parameter_set = balls: one radius per ball; each must be below sigma_min of its '
          'centre.'),
    _spec('ball_margin', DOUBLE, 0.5, '',
          'heading_cover: each ball radius is at most this fraction of sigma_min of its '
          'centre (smaller = more balls, better-conditioned candidates).', 0.05, 0.95),
    _spec('max_speed', DOUBLE, 2.0, 'm/s', 'Speed limit of the command (0 = none).',
          0.0, 100.0),
    _spec('estimator_margin', DOUBLE, 0.6, '1/s',
          'lambda: stability margin of the multi-estimator and of the controller poles '
          '(eqs. 25-27; both double poles at -1.5 lambda).', 1e-3, 100.0),
    _spec('convergence_rate', DOUBLE, 0.2, '1/s',
          'lambda_0 in (0, lambda): forgetting rate of the monitor (eq. 28) and the '
          'guaranteed closed-loop rate.', 1e-4, 100.0),
    _spec('fine_estimator_margin', DOUBLE, 0.12, '1/s',
          'lambda of the fine mode (gain schedule, beyond the paper): used near the target, '
          'where it lets less range noise through; 0 = no fine mode.', 0.0, 100.0),
    _spec('fine_convergence_rate', DOUBLE, 0.04, '1/s',
          'lambda_0 of the fine mode, below fine_estimator_margin.', 1e-4, 100.0),
    _spec('fine_enter_radius', DOUBLE, 0.2, 'm',
          'The fine mode starts once the low-passed offset estimate |G-hat^+ e| has stayed '
          'below this for fine_hold_time.', 0.0, 100.0),
    _spec('fine_exit_radius', DOUBLE, 0.6, 'm',
          "The paper's gains return as soon as the offset estimate exceeds this.",
          0.0, 1000.0),
    _spec('fine_hold_time', DOUBLE, 2.0, 's',
          'How long the offset estimate must stay inside fine_enter_radius.', 0.0, 1000.0),
    _spec('fine_filter_time', DOUBLE, 1.0, 's',
          'Time constant of the low-pass filter on the offset estimate.', 1e-3, 1000.0),
    _spec('fine_ladder_steps', INTEGER, 2, '',
          "Intermediate designs between the paper's gains and the fine ones (geometric in "
          'lambda and lambda_0), walked down one by one on the way into the fine mode: a jump '
          "to the slow gains leaves the approach's residual velocity to a slow loop. 0 = the "
          'jump.', 0, 20),
    _spec('fine_ladder_time', DOUBLE, 4.0, 's',
          'How long the offset estimate must stay inside fine_enter_radius on each rung of '
          'the fine ladder before the next.', 0.0, 1000.0),
    _spec('fine_noise_floor', DOUBLE, 1e-4, 'm',
          'The fine mode (and each rung of its ladder) is entered only while the predicted '
          'noise (standard deviation) of the low-passed offset estimate is at least this: '
          'slow gains buy noise rejection, worth nothing with noiseless ranges (about 0.6 mm '
          'of range noise on the default triangle). 0 = always.', 0.0, 100.0),
    _spec('track_estimator_margin', DOUBLE, 2.5, '1/s',
          'lambda of the tracking mode (the station gain schedule, beyond the paper): fast '
          'gains that follow a formation that turns, stops or changes heading, used from '
          'track_enter_radius on the way in and whenever a manoeuvre is detected on station, '
          'walked down to the fine gains when calm (docs/algorithm.md Sec. 10.1). 0 = off: '
          'the fine mode alone (and no acceleration member).', 0.0, 100.0),
    _spec('track_convergence_rate', DOUBLE, 0.2, '1/s',
          "lambda_0 of the tracking mode, below track_estimator_margin: the monitor's "
          'forgetting (eq. 28) while tracking, geometric down the ladder to '
          "fine_convergence_rate; the paper's convergence_rate, so that the monitor forgets "
          "the tracking gains' noisy residuals as fast as the paper's design does.",
          1e-4, 100.0),
    _spec('track_enter_radius', DOUBLE, 1.0, 'm',
          'On the way in, the tracking mode starts once the low-passed offset estimate '
          '|G-hat^+ e| has stayed below this for track_hold_time.', 0.0, 100.0),
    _spec('track_exit_radius', DOUBLE, 2.0, 'm',
          "The paper's gains return from the tracking mode when the offset estimate exceeds "
          'this.', 0.0, 1000.0),
    _spec('track_hold_time', DOUBLE, 0.5, 's',
          'How long the offset estimate must stay inside track_enter_radius.', 0.0, 1000.0),
    _spec('track_calm_time', DOUBLE, 0.6, 's',
          'Calm time of the tracking rung: the gains go one rung down towards the fine mode '
          'once the offset estimate has stayed inside half the drift limit this long, times '
          'track_estimator_margin / lambda of the rung, times the manoeuvre memory.',
          0.0, 1000.0),
    _spec('track_ladder_steps', INTEGER, 3, '',
          'Intermediate designs between the tracking and the fine gains (geometric in lambda '
          'and lambda_0), walked down one by one when calm.', 0, 20),
    _spec('track_drift_radius', DOUBLE, 0.05, 'm',
          'On a rung below the tracking one, a low-passed offset estimate above this (a bias the '
          'slower gains cannot hold, e.g. on an arc) sends the gains back up the ladder; going '
          'down needs it below half of this (4 sigma of its noise if larger).', 1e-3, 100.0),
    _spec('track_drift_time', DOUBLE, 1.0, 's',
          'How long the offset estimate must stay above the drift limit before the gains go '
          'back up the ladder: a bias persists, a noise excursion of the low-passed estimate '
          '(time constant fine_filter_time) does not. 0 = at once.', 0.0, 1000.0),
    _spec('sprint_estimator_margin', DOUBLE, 5.0, '1/s',
          'lambda of the sprint design (the station gain schedule, beyond the paper): gains '
          'faster than the tracking ones, in charge for sprint_time after each manoeuvre '
          'detected on station (on the tracking rung too, once calm since the last), while S '
          'holds its estimate: they shorten the transient of a stop, a start or a turn '
          '(docs/algorithm.md Sec. 10.1). Not while the command saturates; capped as the '
          'tracking gains are (base lag, unicycle, link sampling), off when the cap leaves '
          'them no faster. 0 = off; otherwise above track_estimator_margin.', 0.0, 100.0),
    _spec('sprint_time', DOUBLE, 1.5, 's',
          'How long the sprint gains stay in charge after a detected manoeuvre before the '
          'tracking gains return. 0 = no sprint.', 0.0, 100.0),
    _spec('manoeuvre_filter_time', DOUBLE, 0.2, 's',
          'Time constant of the fast low-pass filter on the offset estimate that detects a '
          'manoeuvre on the rungs below the tracking one; below fine_filter_time.', 1e-3, 100.0),
    _spec('manoeuvre_sigmas', DOUBLE, 4.0, '',
          'A manoeuvre is detected when the lag-compensated fast offset estimate exceeds this '
          "many times its noise (predicted from the links' range noise, at most doubled by the "
          'variance it shows) and manoeuvre_radius.', 0.0, 100.0),
    _spec('manoeuvre_radius', DOUBLE, 0.07, 'm',
          'Smallest fast offset estimate that counts as a manoeuvre.', 0.0, 100.0),
    _spec('accel_estimator_margin', DOUBLE, 0.7, '1/s',
          'lambda of the acceleration member (beyond the paper): an estimator and controller '
          "whose model adds the formation velocity's rate (a second-order internal model, "
          'docs/algorithm.md Sec. 10.2), run beside E and put in charge on station while its '
          'acceleration estimate stands out of its noise (an arc). Needs the tracking mode. '
          '0 = off.', 0.0, 100.0),
    _spec('accel_detect_margin', DOUBLE, 0.35, '1/s',
          'lambda of the design the acceleration member runs while it is not in charge (and '
          'in charge while accel_turn_offset allows): slower than accel_estimator_margin, its '
          'acceleration estimate is less noisy, so smaller accelerations (slow arcs) stand out '
          'of it. 0 = the same design as accel_estimator_margin.', 0.0, 100.0),
    _spec('accel_turn_offset', DOUBLE, 0.02, 'm',
          'In charge, the acceleration member changes to its accel_estimator_margin design '
          'when the offset the detecting design would leave on an arc, 10 omega |a| / p^3 '
          '(omega the turn rate of its acceleration estimate), exceeds this.', 1e-6, 100.0),
    _spec('accel_filter_time', DOUBLE, 1.0, 's',
          "Time constant of the low-pass filter on the acceleration member's estimate.",
          1e-3, 1000.0),
    _spec('accel_sigmas', DOUBLE, 4.0, '',
          'The acceleration member takes charge when its filtered acceleration estimate exceeds '
          'this many times its predicted noise (and accel_floor).', 0.0, 100.0),
    _spec('accel_floor', DOUBLE, 0.002, 'm/s^2',
          'Smallest filtered acceleration estimate that puts the acceleration member in '
          'charge.', 0.0, 100.0),
    _spec('accel_hold_time', DOUBLE, 3.0, 's',
          'How long the acceleration estimate must stay above its limit and steady (near its '
          'long mean) before the acceleration member takes charge.', 0.0, 1000.0),
    _spec('accel_calm_time', DOUBLE, 5.0, 's',
          'The acceleration member hands back to the constant-velocity model once its '
          'estimate has stayed below 0.6 times its take-over limit this long.', 0.0, 1000.0),
    _spec('dwell_time', DOUBLE, 1.0, 's',
          'tau_D: minimum time between switches of the estimate G-hat.', 1e-3, 1000.0),
    _spec('computation_time', DOUBLE, 0.1, 's',
          'tau_C <= tau_D: time allowed for the argmin over P before a switch.', 0.0, 1000.0),
    _spec('switch_hysteresis', DOUBLE, 0.0, '',
          "Switch only if the candidate's monitoring signal is below (1 - h) times the "
          "current one (0 = the paper's logic).", 0.0, 0.5),
    _spec('saturation_guard_time', DOUBLE, 2.0, 's',
          'Brake when the command has been saturated this long while the range error grows '
          '(a constant saturated velocity gives the estimator no excitation); 0 = off.',
          0.0, 1000.0),
    _spec('saturation_guard_factor', DOUBLE, 0.2, '',
          'The guard scales the command by this factor in one step.', 0.0, 0.95),
    _spec('error_hold', STRING, 'latest', '',
          'Which range error e drives the step [t_prev, t] of a tick: latest (the e of the '
          'ranges held at t: the command of the tick that takes a sample in depends on it) or '
          'previous (the e of the ranges held at the previous tick, the zero-order hold of the '
          'paper: a sample acts from the tick after the one that takes it in). Chosen by '
          '1000-trial sweeps (docs/algorithm.md Sec. 9.1, docs/benchmarks.md Sec. 3).'),
    _spec('control_rate', DOUBLE, 50.0, 'Hz', 'Rate of the control loop.', 1.0, 1000.0),
    _spec('min_range', DOUBLE, 0.05, 'm', 'Ranges below this are discarded.', 0.0, 1e4),
    _spec('max_range', DOUBLE, 200.0, 'm', 'Ranges above this are discarded.', 0.0, 1e5),
    _spec('range_offsets', DOUBLE_ARRAY, [], 'm',
          "Calibration, one per link in neighbor_names order: the link's constant bias (what "
          'it reads at zero distance), subtracted first: range = (raw - offset) * scale; '
          'min_range and max_range apply to the corrected range. Empty = none.'),
    _spec('range_scales', DOUBLE_ARRAY, [], '',
          'Calibration, one per link: true metres per metre read, applied after '
          'range_offsets (1 / (1 + k) for a link that reads (1 + k) times the distance); '
          'positive. Empty = none.'),
    _spec('stale_timeout', DOUBLE, 0.5, 's',
          'A link silent for longer stops the robot (zero command, integrators frozen) until '
          'it returns.', 0.01, 60.0),
    _spec('gate_enabled', BOOL, True, '',
          'Reject range outliers (UWB non-line-of-sight) with a per-link innovation gate.'),
    _spec('gate_floor', DOUBLE, 0.3, 'm',
          'Smallest innovation gate: residuals beyond it (plus the terms below) are outliers.',
          0.0, 100.0),
    _spec('gate_sigmas', DOUBLE, 5.0, '',
          "Gate width in units of the link's running residual scale.", 0.0, 100.0),
    _spec('gate_rate', DOUBLE, 2.0, 'm/s',
          "Gate growth per second since the link's last accepted sample.", 0.0, 100.0),
    _spec('gate_reset_count', INTEGER, 10, '',
          "After this many consecutive rejections the link's tracker restarts at their "
          'median (a real jump is not an outlier).', 2, 10000),
    _spec('base_type', STRING, 'holonomic', '',
          'The base agent 0 drives: holonomic (cmd_vel linear.x and linear.y, the paper) or '
          'unicycle (a differential drive: linear.x and angular.z only, every other field 0; '
          'docs/algorithm.md Sec. 11).'),
    _spec('max_angular_speed', DOUBLE, 1.5, 'rad/s',
          'unicycle: limit of angular.z; a faster command is scaled down with linear.x, so the '
          "tag's direction of motion is kept.", 1e-3, 100.0),
    _spec('max_acceleration', DOUBLE, 0.0, 'm/s^2',
          "Limit of the rate of change of the command (the tag's velocity, and linear.x of a "
          'unicycle); the estimator is driven by the limited command. 0 = none.', 0.0, 1000.0),
    _spec('tag_offset', DOUBLE_ARRAY, [0.0, 0.0], 'm',
          'Where the UWB tag sits in the base frame, [x, y] (x forward): ranges are measured '
          'from it, and it is the point the supervisor steers.'),
    _spec('velocity_source', STRING, 'command', '',
          'What drives the estimator: command (the velocity commanded, as the paper assumes) '
          'or odom (the velocity the base reports on odom: honest when the base lags, limits '
          'or is stopped). A stale odom then stops the robot like a stale range.'),
    _spec('heading_source', STRING, 'odom', '',
          "unicycle: where agent 0's own heading comes from: odom (the yaw relative to the "
          'first odom message) or command (the integral of its own angular commands).'),
    _spec('base_time_constant', DOUBLE, 0.0, 's',
          "The base's lag (first-order time constant from command to motion), if known: "
          'the command leads by it, u_0 + T du_0/dt, so that the base moves at u_0 '
          '(docs/algorithm.md Sec. 11). 0 = none.', 0.0, 10.0),
    _spec('unicycle_lever', DOUBLE, 0.2, 'm',
          'unicycle: when the tag is closer to the axle than this (|tag_offset x| < lever), '
          'the point steered is this far ahead of the axle instead of the tag (heading '
          'tracking, docs/algorithm.md Sec. 11).', 1e-3, 100.0),
    _spec('unicycle_track_margin', DOUBLE, 1.0, '1/s',
          'unicycle steered at that point ahead (its tag within unicycle_lever of the axle): '
          'the largest lambda of the tracking mode; faster designs ask more of the heading '
          'tracking than it gives, and the station never calms (docs/algorithm.md Sec. 11).',
          1e-3, 100.0),
)

SCENARIO_PARAMETERS: tuple[ParameterSpec, ...] = (
    _spec('neighbor_names', STRING_ARRAY, ['n1', 'n2', 'n3'], '',
          'Neighbour names; ranges are published on range/<name>.'),
    _spec('neighbor_positions', DOUBLE_ARRAY, [], 'm',
          'True neighbour positions at t = 0, world frame, flat [x1, y1, x2, y2, ...].'),
    _spec('formation_velocity', DOUBLE_ARRAY, [0.0, 0.0], 'm/s',
          'Common neighbour velocity v, world frame (eq. 1); with path_segments only its '
          'direction is used: the heading the path starts at (0 if v = 0).'),
    _spec('path_segments', DOUBLE_ARRAY, [], 's, m/s, rad/s',
          'Formation path, flat [duration_s, speed_mps, turn_rate_radps, ...]: during each '
          'segment the formation moves at speed along its heading while the heading turns at '
          'turn_rate; after the last segment its motion continues (empty = constant '
          'formation_velocity, the paper).'),
    _spec('path_repeat', BOOL, False, '',
          'Start path_segments again after the last one; the heading keeps what it has '
          'accumulated, so each period moves the formation by the same rigid motion.'),
    _spec('formation_rotates', BOOL, False, '',
          "The shape turns with the path heading about the neighbours' centroid at t = 0, as "
          'a convoy does; false: it translates with a fixed orientation (the paper).'),
    _spec('agent0_position', DOUBLE_ARRAY, [0.0, 0.0], 'm', 'Agent 0 position at t = 0.'),
    _spec('agent0_heading', DOUBLE, 0.0, 'rad',
          "Heading of agent 0's command frame in the world (unknown to the supervisor).",
          -2 * math.pi, 2 * math.pi),
    _spec('range_rate', DOUBLE, 50.0, 'Hz', 'Range samples per second per link.', 0.1, 1000.0),
    _spec('noise_std', DOUBLE, 0.05, 'm', 'Gaussian range noise (standard deviation).',
          0.0, 100.0),
    _spec('noise_bound', DOUBLE, 0.0, 'm',
          "Bounded uniform noise in [-b, b] (the paper's assumption), added to the "
          'Gaussian.', 0.0, 100.0),
    _spec('outlier_rate', DOUBLE, 0.0, '', 'Probability that a sample is an NLOS outlier.',
          0.0, 1.0),
    _spec('outlier_min', DOUBLE, 0.5, 'm', 'Smallest NLOS excess range.', 0.0, 100.0),
    _spec('outlier_max', DOUBLE, 3.0, 'm', 'Largest NLOS excess range.', 0.0, 100.0),
    _spec('dropout_rate', DOUBLE, 0.0, '', 'Probability that a sample is lost.', 0.0, 1.0),
    _spec('range_bias', DOUBLE_ARRAY, [], 'm', 'Constant bias per link (empty = none).'),
    _spec('seed', INTEGER, 1, '', 'Seed of the noise generator (runs are deterministic).',
          0, 2**31 - 1),
    _spec('transport_delay', DOUBLE, 0.0, 's',
          'Headless simulate only (a live stack has its own): every range reaches the '
          'supervisor, and every command the base, this long after it was sent.', 0.0, 1.0),
    _spec('tick_jitter', DOUBLE, 0.0, 's',
          'Headless simulate only: each control tick runs late by a uniform draw in '
          '[0, tick_jitter] (an executor busy with other callbacks).', 0.0, 1.0),
    _spec('tick_on_range', BOOL, False, '',
          'Headless simulate only: the supervisor also ticks at the arrival of each range, as '
          'the node does with its tick_on_range (the default there), and on the control '
          'timer only after a control period without a tick; false: at control_rate only.'),
    _spec('agent0_model', STRING, 'holonomic', '',
          'The body of agent 0: holonomic (moves at the commanded linear.x, linear.y) or '
          'unicycle (linear.x along its heading, turning at angular.z).'),
    _spec('base_time_constant', DOUBLE, 0.0, 's',
          "First-order lag from agent 0's command to its motion (0 = none).", 0.0, 100.0),
    _spec('max_acceleration', DOUBLE, 0.0, 'm/s^2',
          "Limit of agent 0's linear acceleration (0 = none).", 0.0, 1000.0),
    _spec('tag_offset', DOUBLE_ARRAY, [0.0, 0.0], 'm',
          'Where the UWB tag sits on agent 0, [x, y] in its base frame: ranges are measured '
          'from it.'),
    _spec('odom_yaw_drift', DOUBLE, 0.0, 'rad/s',
          "Drift rate of the yaw in agent 0's odometry.", -10.0, 10.0),
    _spec('odom_noise_std', DOUBLE, 0.0, '',
          "Gaussian noise (standard deviation) on each velocity of agent 0's odometry twist "
          '(m/s, rad/s) and on its yaw (rad).', 0.0, 100.0),
)


def spec_defaults(specs: Sequence[ParameterSpec]) -> dict[str, Any]:
    """Return ``{name: default}`` for a parameter table."""
    return {s.name: s.default for s in specs}


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """
    Read a ROS 2 parameters file into ``{node_name: {parameter: value}}``.

    Accepts ``node: {ros__parameters: {...}}`` sections (with an optional namespace level or
    the ``/**`` wildcard). Raises :class:`FormationKeeperError` with the path on any problem.
    Sections of one node name in several namespaces are merged (in file order);
    :func:`load_params_sections` keeps them apart.
    """
    out: dict[str, dict[str, Any]] = {}
    for key, params in load_params_sections(path):
        out.setdefault(key.strip('/').split('/')[-1], {}).update(params)
    return out


def load_params_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """
    Every ``ros__parameters`` section of a ROS 2 parameters file, with its node path.

    The path joins the keys above the section with ``/`` as written (``/f1/supervisor``,
    ``/**/neighbor_sim``, ``f1/supervisor`` for a nested ``f1: {supervisor: ...}``), in file
    order. Raises :class:`FormationKeeperError` with the path on any problem.
    """
    import yaml

    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise FormationKeeperError(f'{p}: no such parameters file') from None
    except yaml.YAMLError as exc:
        raise FormationKeeperError(f'{p}: not valid YAML ({exc})') from None
    if not isinstance(raw, dict):
        raise FormationKeeperError(f'{p}: expected a mapping of node names to sections')
    out: list[tuple[str, dict[str, Any]]] = []

    def walk(prefix: str, node: Mapping[str, Any]) -> None:
        for key, value in node.items():
            if not isinstance(value, dict):
                continue
            if 'ros__parameters' in value:
                params = value['ros__parameters'] or {}
                if not isinstance(params, dict):
                    raise FormationKeeperError(f'{p}: {key}.ros__parameters is not a mapping')
                out.append((f'{prefix}/{key}' if prefix else str(key), params))
            else:
                walk(f'{prefix}/{key}' if prefix else str(key), value)

    walk('', raw)
    if not out:
        raise FormationKeeperError(f'{p}: no "ros__parameters" section found')
    return out


def _check_known(section: str, params: Mapping[str, Any],
                 specs: Sequence[ParameterSpec]) -> None:
    known = {s.name for s in specs} | {'use_sim_time'}
    for name in params:
        if name not in known and not name.startswith('qos_overrides'):
            raise ConfigError(name, f'unknown parameter in section {section!r}; valid: '
                              + ', '.join(sorted(known)))


def _float(params: Mapping[str, Any], spec: ParameterSpec) -> float:
    value = params.get(spec.name, spec.default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(spec.name, f'expected a number ({spec.unit or "no unit"}), '
                          f'got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(spec.name, f'must be finite, got {value}')
    return _in_bounds(spec, value)


def _in_bounds(spec: ParameterSpec, value: Any,
               show: Callable[[float], Any] = lambda bound: bound) -> Any:
    """``value`` if within the spec's bounds (shown as ``show(bound)``), else ConfigError."""
    if spec.minimum is not None and value < spec.minimum:
        raise ConfigError(spec.name, f'{value} is below the minimum {show(spec.minimum)}')
    if spec.maximum is not None and value > spec.maximum:
        raise ConfigError(spec.name, f'{value} is above the maximum {show(spec.maximum)}')
    return value


def _int(params: Mapping[str, Any], spec: ParameterSpec) -> int:
    value = params.get(spec.name, spec.default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(spec.name, f'expected an integer, got {value!r}')
    return int(_in_bounds(spec, value, int))


def _bool(params: Mapping[str, Any], spec: ParameterSpec) -> bool:
    value = params.get(spec.name, spec.default)
    if not isinstance(value, bool):
        raise ConfigError(spec.name, f'expected true or false, got {value!r}')
    return value


def _array(params: Mapping[str, Any], spec: ParameterSpec) -> tuple[float, ...]:
    value = params.get(spec.name, spec.default)
    if not isinstance(value, (list, tuple)):
        raise ConfigError(spec.name, f'expected a flat list of numbers, got {value!r}')
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise ConfigError(spec.name, f'expected a flat list of numbers, found {item!r}')
        if not math.isfinite(float(item)):
            raise ConfigError(spec.name, f'values must be finite, found {item}')
        out.append(float(item))
    return tuple(out)


def _names(params: Mapping[str, Any], spec: ParameterSpec) -> tuple[str, ...]:
    value = params.get(spec.name, spec.default)
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(spec.name, f'expected a list of strings, got {value!r}')
    names = tuple(value)
    if len(names) < 2:
        raise ConfigError(spec.name, f'at least two neighbours are needed, got {len(names)}')
    if len(set(names)) != len(names):
        raise ConfigError(spec.name, f'names must be unique, got {list(names)}')
    for n in names:
        if not n or not all(c.isalnum() or c == '_' for c in n) or n[0].isdigit():
            raise ConfigError(spec.name, f'{n!r} is not a valid topic name token (letters, '
                              'digits and _, not starting with a digit)')
    return names


def _points(spec: ParameterSpec, flat: tuple[float, ...], count: int) -> tuple[
        tuple[float, float], ...]:
    if len(flat) != 2 * count:
        raise ConfigError(spec.name, f'expected {2 * count} numbers (x, y for each of '
                          f'{count} neighbours), got {len(flat)}')
    return tuple((flat[2 * i], flat[2 * i + 1]) for i in range(count))


def _read(params: Mapping[str, Any], specs: Sequence[ParameterSpec]) -> dict[str, Any]:
    readers = {DOUBLE: _float, INTEGER: _int, BOOL: _bool, DOUBLE_ARRAY: _array,
               STRING_ARRAY: _names}
    out: dict[str, Any] = {}
    for spec in specs:
        if spec.type == STRING:
            value = params.get(spec.name, spec.default)
            if not isinstance(value, str):
                raise ConfigError(spec.name, f'expected a string, got {value!r}')
            out[spec.name] = value
        else:
            out[spec.name] = readers[spec.type](params, spec)
    return out


SPECS_BY_NAME = {s.name: s for s in SUPERVISOR_PARAMETERS}
SCENARIO_SPECS_BY_NAME = {s.name: s for s in SCENARIO_PARAMETERS}
PARAMETER_SET_MODES = ('heading_cover', 'balls', 'unconstrained')
BASE_TYPES = ('holonomic', 'unicycle')
# Which e drives a tick's step (docs/algorithm.md Sec. 9.1).
ERROR_HOLDS = ('previous', 'latest')
VELOCITY_SOURCES = ('command', 'odom')
HEADING_SOURCES = ('odom', 'command')


def _choice(name: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ConfigError(name, f'{value!r} is not one of ' + ', '.join(choices))


def _pair(name: str, values: tuple[float, ...]) -> tuple[float, float]:
    if len(values) != 2:
        raise ConfigError(name, f'expected [x, y] (2 numbers), got {len(values)} values')
    return (values[0], values[1])


@dataclass(frozen=True)
class SupervisorConfig:
    """What agent 0 knows, and the design constants (validated; see ``from_params``)."""

    neighbor_names: tuple[str, ...]
    desired_distances: tuple[float, ...]
    nominal_neighbor_positions: tuple[tuple[float, float], ...]
    nominal_heading: float = 0.0
    heading_uncertainty: float = math.pi
    geometry_tolerance: float = 0.05
    target_side: int = 1
    parameter_set: str = 'heading_cover'
    ball_centers: tuple[float, ...] = ()
    ball_radii: tuple[float, ...] = ()
    ball_margin: float = 0.5
    max_speed: float = 2.0
    estimator_margin: float = 0.6
    convergence_rate: float = 0.2
    fine_estimator_margin: float = 0.12
    fine_convergence_rate: float = 0.04
    fine_enter_radius: float = 0.2
    fine_exit_radius: float = 0.6
    fine_hold_time: float = 2.0
    fine_filter_time: float = 1.0
    fine_ladder_steps: int = 2
    fine_ladder_time: float = 4.0
    fine_noise_floor: float = 1e-4
    track_estimator_margin: float = 2.5
    track_convergence_rate: float = 0.2
    track_enter_radius: float = 1.0
    track_exit_radius: float = 2.0
    track_hold_time: float = 0.5
    track_calm_time: float = 0.6
    track_ladder_steps: int = 3
    track_drift_radius: float = 0.05
    track_drift_time: float = 1.0
    sprint_estimator_margin: float = 5.0
    sprint_time: float = 1.5
    manoeuvre_filter_time: float = 0.2
    manoeuvre_sigmas: float = 4.0
    manoeuvre_radius: float = 0.07
    accel_estimator_margin: float = 0.7
    accel_detect_margin: float = 0.35
    accel_turn_offset: float = 0.02
    accel_filter_time: float = 1.0
    accel_sigmas: float = 4.0
    accel_floor: float = 0.002
    accel_hold_time: float = 3.0
    accel_calm_time: float = 5.0
    dwell_time: float = 1.0
    computation_time: float = 0.1
    switch_hysteresis: float = 0.0
    saturation_guard_time: float = 2.0
    saturation_guard_factor: float = 0.2
    error_hold: str = 'latest'
    control_rate: float = 50.0
    min_range: float = 0.05
    max_range: float = 200.0
    range_offsets: tuple[float, ...] = ()
    range_scales: tuple[float, ...] = ()
    stale_timeout: float = 0.5
    gate_enabled: bool = True
    gate_floor: float = 0.3
    gate_sigmas: float = 5.0
    gate_rate: float = 2.0
    gate_reset_count: int = 10
    base_type: str = 'holonomic'
    max_angular_speed: float = 1.5
    max_acceleration: float = 0.0
    tag_offset: tuple[float, float] = (0.0, 0.0)
    velocity_source: str = 'command'
    heading_source: str = 'odom'
    base_time_constant: float = 0.0
    unicycle_lever: float = 0.2
    unicycle_track_margin: float = 1.0

    @property
    def n(self) -> int:
        """Number of neighbours."""
        return len(self.neighbor_names)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> 'SupervisorConfig':
        """Validate a ``supervisor`` parameter section; raise :class:`ConfigError` by name."""
        _check_known('supervisor', params, SUPERVISOR_PARAMETERS)
        v = _read(params, SUPERVISOR_PARAMETERS)
        names = v['neighbor_names']
        d = v['desired_distances']
        if len(d) != len(names):
            raise ConfigError('desired_distances', f'expected {len(names)} values (one per '
                              f'neighbour in neighbor_names), got {len(d)}')
        for di in d:
            if di <= 0.0:
                raise ConfigError('desired_distances', f'distances must be positive, got {di}')
        v['nominal_neighbor_positions'] = _points(
            SPECS_BY_NAME['nominal_neighbor_positions'], v['nominal_neighbor_positions'],
            len(names))
        if v['parameter_set'] not in PARAMETER_SET_MODES:
            raise ConfigError('parameter_set', f'{v["parameter_set"]!r} is not one of '
                              + ', '.join(PARAMETER_SET_MODES))
        if v['target_side'] not in (-1, 1):
            raise ConfigError('target_side', f'must be +1 or -1, got {v["target_side"]}')
        _choice('error_hold', v['error_hold'], ERROR_HOLDS)
        if v['convergence_rate'] >= v['estimator_margin']:
            raise ConfigError('convergence_rate', f'lambda_0 = {v["convergence_rate"]} must be '
                              f'below estimator_margin lambda = {v["estimator_margin"]}')
        if v['fine_estimator_margin'] > 0.0:
            if v['fine_convergence_rate'] >= v['fine_estimator_margin']:
                raise ConfigError('fine_convergence_rate', f'lambda_0 of the fine mode = '
                                  f'{v["fine_convergence_rate"]} must be below '
                                  f'fine_estimator_margin = {v["fine_estimator_margin"]} '
                                  '(or set fine_estimator_margin to 0: no fine mode)')
        if (v['fine_estimator_margin'] > 0.0 or v['track_estimator_margin'] > 0.0) and \
                v['fine_exit_radius'] <= v['fine_enter_radius']:
            raise ConfigError('fine_exit_radius', f'must exceed fine_enter_radius '
                              f'({v["fine_enter_radius"]} m), or the modes would chatter')
        if v['track_estimator_margin'] > 0.0:
            _check_tracking(v)
        if v['computation_time'] > v['dwell_time']:
            raise ConfigError('computation_time', f'tau_C = {v["computation_time"]} s must not '
                              f'exceed dwell_time tau_D = {v["dwell_time"]} s')
        if v['computation_time'] * v['control_rate'] < 0.0:
            raise ConfigError('computation_time', 'must be non-negative')
        if v['min_range'] >= v['max_range']:
            raise ConfigError('max_range', f'must exceed min_range ({v["min_range"]} m)')
        _check_calibration(v, len(names))
        for key, choices in (('base_type', BASE_TYPES), ('velocity_source', VELOCITY_SOURCES),
                             ('heading_source', HEADING_SOURCES)):
            _choice(key, v[key], choices)
        v['tag_offset'] = _pair('tag_offset', v['tag_offset'])
        if v['stale_timeout'] < 1.0 / v['control_rate']:
            raise ConfigError('stale_timeout', f'must be at least one control period '
                              f'({1.0 / v["control_rate"]:.4g} s)')
        # The geometry checks (a co-linear shape, n = 2 circles that do not meet, balls
        # touching the singular set) need the geometry, which this leaf module does not know:
        # core.design.parameter_set_for makes them when the parameter set is built.
        return cls(**v)


def _check_calibration(v: Mapping[str, Any], n: int) -> None:
    """``range_offsets`` and ``range_scales``: one per link or none; scales positive."""
    for key in ('range_offsets', 'range_scales'):
        if v[key] and len(v[key]) != n:
            raise ConfigError(key, f'expected {n} values (one per neighbour in neighbor_names, '
                              f'in that order) or none, got {len(v[key])}')
    for scale in v['range_scales']:
        if scale <= 0.0:
            raise ConfigError('range_scales', f'scales must be positive, got {scale}')


def _check_tracking(v: Mapping[str, Any]) -> None:
    """The relations of the station schedule's parameters (with tracking gains configured)."""
    if v['track_convergence_rate'] >= v['track_estimator_margin']:
        raise ConfigError('track_convergence_rate', f'lambda_0 of the tracking mode = '
                          f'{v["track_convergence_rate"]} must be below '
                          f'track_estimator_margin = {v["track_estimator_margin"]} (or set '
                          'track_estimator_margin to 0: no tracking mode)')
    if v['fine_estimator_margin'] > 0.0 and \
            v['track_estimator_margin'] <= v['fine_estimator_margin']:
        raise ConfigError('track_estimator_margin', f'the tracking gains must be faster than '
                          f'the fine ones (fine_estimator_margin = '
                          f'{v["fine_estimator_margin"]}), got {v["track_estimator_margin"]}')
    if v['base_type'] == 'unicycle' and not \
            v['unicycle_track_margin'] > max(v['track_convergence_rate'],
                                             v['fine_estimator_margin']):
        raise ConfigError('unicycle_track_margin', f'must exceed track_convergence_rate '
                          f'({v["track_convergence_rate"]}) and fine_estimator_margin '
                          f'({v["fine_estimator_margin"]}): it caps the tracking gains, which '
                          f'must stay faster than both, got {v["unicycle_track_margin"]}')
    if 0.0 < v['sprint_estimator_margin'] <= v['track_estimator_margin']:
        raise ConfigError('sprint_estimator_margin', f'must exceed track_estimator_margin '
                          f'({v["track_estimator_margin"]}): the sprint gains are the faster '
                          f'ones, got {v["sprint_estimator_margin"]} (0 = no sprint)')
    if v['accel_estimator_margin'] > 0.0 and \
            v['accel_detect_margin'] > v['accel_estimator_margin']:
        raise ConfigError('accel_detect_margin', f'must not exceed accel_estimator_margin '
                          f'({v["accel_estimator_margin"]}): the detecting design is the slow '
                          f'one, got {v["accel_detect_margin"]} (0 = the same design)')
    if v['manoeuvre_filter_time'] >= v['fine_filter_time']:
        raise ConfigError('manoeuvre_filter_time', f'must be below fine_filter_time '
                          f'({v["fine_filter_time"]} s): the detector compares the two filters')
    if v['manoeuvre_sigmas'] <= 0.0 and v['manoeuvre_radius'] <= 0.0:
        raise ConfigError('manoeuvre_radius', 'with manoeuvre_sigmas 0 it must be positive, '
                          'or every tick would count as a manoeuvre')
    if v['track_exit_radius'] <= v['track_enter_radius']:
        raise ConfigError('track_exit_radius', f'must exceed track_enter_radius '
                          f'({v["track_enter_radius"]} m), or the modes would chatter')


@dataclass(frozen=True)
class ScenarioConfig:
    """The truth of a simulated scenario (validated; see ``from_params``)."""

    neighbor_names: tuple[str, ...]
    neighbor_positions: tuple[tuple[float, float], ...]
    formation_velocity: tuple[float, float] = (0.0, 0.0)
    path_segments: tuple[tuple[float, float, float], ...] = ()
    path_repeat: bool = False
    formation_rotates: bool = False
    agent0_position: tuple[float, float] = (0.0, 0.0)
    agent0_heading: float = 0.0
    range_rate: float = 50.0
    noise_std: float = 0.05
    noise_bound: float = 0.0
    outlier_rate: float = 0.0
    outlier_min: float = 0.5
    outlier_max: float = 3.0
    dropout_rate: float = 0.0
    range_bias: tuple[float, ...] = ()
    seed: int = 1
    transport_delay: float = 0.0
    tick_jitter: float = 0.0
    tick_on_range: bool = False
    agent0_model: str = 'holonomic'
    base_time_constant: float = 0.0
    max_acceleration: float = 0.0
    tag_offset: tuple[float, float] = (0.0, 0.0)
    odom_yaw_drift: float = 0.0
    odom_noise_std: float = 0.0

    @property
    def n(self) -> int:
        """Number of neighbours."""
        return len(self.neighbor_names)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> 'ScenarioConfig':
        """Validate a ``neighbor_sim`` parameter section; raise :class:`ConfigError` by name."""
        _check_known('neighbor_sim', params, SCENARIO_PARAMETERS + _SIM_NODE_EXTRA)
        v = _read(params, SCENARIO_PARAMETERS)
        names = v['neighbor_names']
        v['neighbor_positions'] = _points(SCENARIO_SPECS_BY_NAME['neighbor_positions'],
                                          v['neighbor_positions'], len(names))
        for key in ('formation_velocity', 'agent0_position'):
            if len(v[key]) != 2:
                raise ConfigError(key, f'expected [x, y], got {len(v[key])} values')
            v[key] = (v[key][0], v[key][1])
        v['path_segments'] = path_segments(v['path_segments'], v['path_repeat'])
        _choice('agent0_model', v['agent0_model'], BASE_TYPES)
        v['tag_offset'] = _pair('tag_offset', v['tag_offset'])
        if v['range_bias'] and len(v['range_bias']) != len(names):
            raise ConfigError('range_bias', f'expected {len(names)} values (one per neighbour) '
                              f'or none, got {len(v["range_bias"])}')
        if v['outlier_max'] < v['outlier_min']:
            raise ConfigError('outlier_max', f'must be at least outlier_min '
                              f'({v["outlier_min"]} m)')
        return cls(**v)


def path_segments(flat: Sequence[float], repeat: bool = False
                  ) -> tuple[tuple[float, float, float], ...]:
    """
    Validate a formation path: ``(duration, speed, turn_rate)`` triples from the flat list.

    Durations and speeds must be finite and non-negative, turn rates finite; with ``repeat``
    the segments must last a positive time in total (a period of the repetition). Raises
    :class:`ConfigError` naming ``path_segments`` (or ``path_repeat``).
    """
    name = 'path_segments'
    values = [float(x) for x in flat]
    if len(values) % 3:
        raise ConfigError(name, f'expected a multiple of 3 numbers ([duration_s, speed_mps, '
                          f'turn_rate_radps] per segment), got {len(values)}')
    segments = tuple((values[i], values[i + 1], values[i + 2])
                     for i in range(0, len(values), 3))
    for k, (duration, speed, turn_rate) in enumerate(segments):
        for what, value in (('duration', duration), ('speed', speed),
                            ('turn rate', turn_rate)):
            if not math.isfinite(value):
                raise ConfigError(name, f'segment {k + 1}: the {what} must be finite, got '
                                  f'{value}')
        if duration < 0.0:
            raise ConfigError(name, f'segment {k + 1}: the duration must be non-negative, '
                              f'got {duration} s')
        if speed < 0.0:
            raise ConfigError(name, f'segment {k + 1}: the speed must be non-negative (turn '
                              f'the heading to go back), got {speed} m/s')
    total = sum(s[0] for s in segments)
    if not math.isfinite(total):
        raise ConfigError(name, f'the total duration must be finite, got {total} s')
    if repeat and not total > 0.0:
        raise ConfigError('path_repeat', 'needs path_segments lasting a positive time in '
                          f'total (a period), got {total} s')
    return segments


# Parameters only the neighbor_sim node has (not part of the headless truth).
_SIM_NODE_EXTRA: tuple[ParameterSpec, ...] = (
    _spec('time_scale', DOUBLE, 1.0, '', 'Simulated seconds per wall-clock second (with '
          'publish_clock).', 0.01, 1000.0),
    _spec('publish_clock', BOOL, False, '', 'Publish /clock (for stacks using sim time).'),
    _spec('sim_rate', DOUBLE, 200.0, 'Hz', 'Integration rate of the truth.', 1.0, 10000.0),
    _spec('world_frame', STRING, 'world', '', 'Frame of truth poses and markers.'),
    _spec('range_min', DOUBLE, 0.05, 'm', 'min_range written into each Range message.',
          0.0, 1e4),
    _spec('range_max', DOUBLE, 200.0, 'm', 'max_range written into each Range message.',
          0.0, 1e5),
    _spec('odom_rate', DOUBLE, 50.0, 'Hz', "Rate of agent 0's odometry on odom.",
          0.1, 1000.0),
    _spec('desired_distances', DOUBLE_ARRAY, [], 'm',
          "For truth/range_error only (the launcher passes the supervisor's); empty = not "
          'published.'),
)
NEIGHBOR_SIM_NODE_PARAMETERS = SCENARIO_PARAMETERS + _SIM_NODE_EXTRA


@dataclass(frozen=True)
class ScenarioFile:
    """Both sections of a scenario parameters file."""

    scenario: ScenarioConfig
    supervisor: SupervisorConfig
    raw: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path, overrides: Mapping[str, Mapping[str, Any]] | None = None
             ) -> 'ScenarioFile':
        """Load and validate both sections of ``path`` (``overrides`` per section win)."""
        raw = load_params_file(path)
        for section in ('neighbor_sim', 'supervisor'):
            if section not in raw:
                raise FormationKeeperError(f'{path}: no {section!r} section')
            raw[section] = {**raw[section], **((overrides or {}).get(section, {}))}
        if 'follower_names' in raw['neighbor_sim']:
            raise FormationKeeperError(f'{path}: a formation file (follower_names): '
                                       '`formation-keeper simulate` runs it; this tool takes '
                                       'a single-agent file')
        return cls(ScenarioConfig.from_params(raw['neighbor_sim']),
                   SupervisorConfig.from_params(raw['supervisor']), raw)
