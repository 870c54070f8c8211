r"""
Formations of many robots: leaders on the path, followers each running its own supervisor.

The paper keeps one agent at desired distances from neighbours that move rigidly (eqs. 1-6,
docs/algorithm.md Sec. 1). A formation of many robots chains that problem: the *leaders* follow
the formation's path (:mod:`formation_keeper.core.path`, as the neighbours of a single-agent
scenario do), and each *follower* runs a supervisor of its own that ranges to leaders or to
followers placed before it, a Henneberg-style ordering: every follower is placed from two or
more agents already placed. While a follower converges its own followers' neighbours do not
move rigidly (eq. 1 fails for them); once it is on station they do.

**One parameters file describes the whole formation** (flat arrays, as for one agent):

* the ``/**/neighbor_sim`` section is the truth: its ``neighbor_names`` and
  ``neighbor_positions`` are the *leaders* (at t = 0, world frame); the path
  (``formation_velocity``, ``path_segments``, ``path_repeat``, ``formation_rotates``), the range
  rate and noise model (``range_rate``, ``noise_std``, ``noise_bound``, the outliers, the
  dropouts) and the ``seed`` mean what they mean for one agent. ``follower_names`` makes it a
  formation file, and the ``follower_*`` arrays of :data:`FORMATION_PARAMETERS` give each
  follower what ``agent0_*`` and the base model give agent 0 (its tag's start, its heading, its
  Body, its range noise); the single-agent keys they replace are refused;
* each follower ``f`` has its own supervisor section keyed by its namespace,
  ``/f/supervisor: {ros__parameters: {...}}`` (the ROS parameter-file convention, so that
  ``--ros-args --params-file FILE -r __ns:=/f`` gives the node ``/f/supervisor`` exactly that
  section), whose ``neighbor_names`` name leaders or other followers (ranges arrive on
  ``range/<name>`` in the follower's namespace). A ``/**/supervisor`` section would apply to
  every follower and is refused.

**The shape** of a formation is where every agent belongs at t = 0: the leaders' positions, and
each follower's *target* in placement order, from its desired distances to its neighbours'
places in the shape (``geometry.desired_place``: the least-squares point of eq. 5 for three or
more neighbours; for two, the circle intersection on ``target_side``, eq. 17,
docs/algorithm.md Sec. 7). A follower's targets are formation-fixed points: they move with the
leaders along the path (eq. 6).

**Validation** (:func:`build_formation`; every error a :class:`ConfigError` naming the
parameter, a follower's own as ``/<follower>/supervisor.<parameter>``):

* ``neighbor_names`` of a follower may not name the follower itself, nor anything but a leader
  or another follower;
* the followers must have an order in which each is placed after all its neighbours: no
  follower may depend, directly or not, on itself (a cycle names its members);
* each follower's ``nominal_neighbor_positions`` must be its neighbours' places in the shape up
  to a rotation and a translation (a proper rigid motion: a mirror image is another ``G``,
  docs/algorithm.md Sec. 5.2), every neighbour within ``geometry_tolerance`` after the
  least-squares fit;
* its ``desired_distances`` must be consistent with the shape: with three or more neighbours
  the target's misalignment (eq. 5, the residual ``||x* - x_i|| - d_i``) at most
  ``geometry_tolerance`` on every link, and the nominal geometry must exist (not co-linear,
  circles that meet: :func:`formation_keeper.core.design.parameter_set_for`);
* every follower ticks at one ``control_rate`` (the simulation advances them together).

numpy only: the closed loop of all agents is :mod:`formation_keeper.core.formation_sim`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import (
    DOUBLE_ARRAY,
    load_params_sections,
    ParameterSpec,
    ScenarioConfig,
    STRING_ARRAY,
    SupervisorConfig,
)
from formation_keeper.core.design import parameter_set_for
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.core.geometry import desired_place

FloatArray = NDArray[np.float64]

#: The truth section (the leaders, the path, the noise, the followers' bodies).
TRUTH_SECTION = 'neighbor_sim'
#: The node name of every follower's supervisor section (``/<follower>/supervisor``).
SUPERVISOR_SECTION = 'supervisor'


def _per_follower(name: str, unit: str, what: str, empty: str) -> ParameterSpec:
    return ParameterSpec(name, DOUBLE_ARRAY, [], unit,
                         f'{what}, one per follower in follower_names order; empty = {empty}.')


#: The formation keys of the truth section (README, "Formations of many robots"). Each
#: ``follower_*`` array is one entry per follower (two numbers for a point), in
#: ``follower_names`` order; the single-agent key in brackets is what it stands for.
FORMATION_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec('follower_names', STRING_ARRAY, [], '',
                  'The followers (it makes the file a formation file): each the namespace of '
                  'its supervisor section (/<name>/supervisor) and the name the others range to '
                  'it by. Followers may be listed in any order; they are placed after their '
                  'neighbours.'),
    ParameterSpec('follower_positions', DOUBLE_ARRAY, [], 'm',
                  "Each follower's tag position at t = 0, world frame, flat [x1, y1, x2, y2, "
                  '...] (agent0_position).'),
    _per_follower('follower_headings', 'rad', "Heading of each follower's base (its command "
                  'frame) at t = 0, world frame, unknown to its supervisor (agent0_heading)',
                  'all 0'),
    ParameterSpec('follower_models', STRING_ARRAY, [], '',
                  "Each follower's body, holonomic or unicycle (agent0_model); empty = all "
                  'holonomic.'),
    ParameterSpec('follower_tag_offsets', DOUBLE_ARRAY, [], 'm',
                  "Where each follower's UWB tag sits in its base frame, flat [x1, y1, ...] "
                  '(tag_offset); empty = all [0, 0].'),
    _per_follower('follower_base_time_constants', 's', "First-order lag of each follower's "
                  'base (base_time_constant)', 'all 0 (none)'),
    _per_follower('follower_max_accelerations', 'm/s^2', "Acceleration limit of each "
                  "follower's base (max_acceleration)", 'all 0 (none)'),
    _per_follower('follower_noise_std', 'm', 'Gaussian noise (standard deviation) of every '
                  'range a follower measures, to leaders and followers alike (noise_std)',
                  'noise_std for all'),
    _per_follower('follower_odom_yaw_drift', 'rad/s', "Drift of the yaw in each follower's "
                  'odometry (odom_yaw_drift)', 'all 0'),
    _per_follower('follower_odom_noise_std', '', "Noise of each follower's odometry "
                  '(odom_noise_std)', 'all 0'),
)
FORMATION_SPECS_BY_NAME = {s.name: s for s in FORMATION_PARAMETERS}

#: Follower array -> (the single-agent key of the truth section it stands for, numbers per
#: follower). ``follower_names`` and ``follower_positions`` are required; the others default.
_FOLLOWER_KEYS: dict[str, tuple[str, int]] = {
    'follower_positions': ('agent0_position', 2),
    'follower_headings': ('agent0_heading', 1),
    'follower_models': ('agent0_model', 1),
    'follower_tag_offsets': ('tag_offset', 2),
    'follower_base_time_constants': ('base_time_constant', 1),
    'follower_max_accelerations': ('max_acceleration', 1),
    'follower_noise_std': ('noise_std', 1),
    'follower_odom_yaw_drift': ('odom_yaw_drift', 1),
    'follower_odom_noise_std': ('odom_noise_std', 1),
}
#: Single-agent keys of the truth section that a formation file gives per follower (or, the
#: per-link bias, not at all).
_REFUSED = {key: name for name, (key, _) in _FOLLOWER_KEYS.items() if key != 'noise_std'}
_REFUSED['range_bias'] = ''


@dataclass(frozen=True)
class Follower:
    """
    One follower: its name (namespace), its supervisor, and its truth.

    ``truth`` is the leaders' section with this follower's start, base and noise in the
    ``agent0_*`` fields (:class:`~formation_keeper.core.body.Body` and the noise model read
    them); its neighbours are not the follower's (see :meth:`Formation.scenario_of`).
    """

    name: str
    truth: ScenarioConfig
    supervisor: SupervisorConfig

    @property
    def section(self) -> str:
        """The follower's supervisor section, ``/<name>/supervisor``."""
        return f'/{self.name}/{SUPERVISOR_SECTION}'

    def parameter(self, name: str) -> str:
        """How errors name a parameter of the follower's supervisor section."""
        return follower_parameter(self.name, name)


def follower_parameter(follower: str, name: str) -> str:
    """How errors name parameter ``name`` of a follower's section: ``/f1/supervisor.name``."""
    return f'/{follower}/{SUPERVISOR_SECTION}.{name}'


@dataclass(frozen=True)
class Formation:
    """
    A validated formation (:func:`build_formation`): leaders, followers, order and shape.

    ``order`` lists the followers (indices into ``followers``, which keep the file's order) in
    the order they are placed and updated; ``shape`` maps every agent's name to its place at
    t = 0 (leaders: their positions; followers: their targets).
    """

    leaders: ScenarioConfig
    followers: tuple[Follower, ...]
    order: tuple[int, ...]
    shape: Mapping[str, tuple[float, float]]

    @property
    def leader_names(self) -> tuple[str, ...]:
        """The leaders' names (the truth section's ``neighbor_names``)."""
        return self.leaders.neighbor_names

    @property
    def follower_names(self) -> tuple[str, ...]:
        """The followers' names, in the file's order."""
        return tuple(f.name for f in self.followers)

    def index(self, name: str) -> int:
        """The index of follower ``name`` in :attr:`followers`."""
        return self.follower_names.index(name)

    def links(self, k: int) -> list[tuple[bool, int]]:
        """
        Follower ``k``'s neighbours, in its ``neighbor_names`` order: ``(is_leader, index)``,
        the index into the leaders or into :attr:`followers`.
        """
        leaders = self.leader_names
        followers = self.follower_names
        return [(True, leaders.index(n)) if n in leaders else (False, followers.index(n))
                for n in self.followers[k].supervisor.neighbor_names]

    def target(self, name: str) -> FloatArray:
        """Where follower (or leader) ``name`` belongs at t = 0 (world frame)."""
        return np.array(self.shape[name], dtype=float)

    def scenario_of(self, name: str) -> ScenarioConfig:
        """
        Follower ``name`` as a single-agent scenario: its truth with its own neighbours.

        Leaders are where they are; a follower neighbour stands at its target in the shape
        (where it will be once on station). For a follower that ranges only to leaders this is
        exactly the scenario :func:`formation_keeper.core.simulate.simulate` runs (the
        formation's closed loop reduces to it, with a rotating formation when the follower
        ranges to every leader: the shape turns about the leaders' centroid).
        """
        follower = self.followers[self.index(name)]
        names = follower.supervisor.neighbor_names
        return replace(follower.truth, neighbor_names=names,
                       neighbor_positions=tuple(self.shape[n] for n in names))

    def agents(self) -> Iterator[str]:
        """Every agent's name: the leaders, then the followers (file order)."""
        yield from self.leader_names
        yield from self.follower_names


# ----------------------------------------------------------------------------- the ordering
def placement_order(leader_names: Sequence[str], followers: Sequence[Follower]
                    ) -> tuple[int, ...]:
    """
    An order in which every follower comes after all its neighbours (Henneberg-style).

    Ties are broken by the file's order. Raises :class:`ConfigError` naming the follower's
    ``neighbor_names`` when a follower ranges to itself or to an unknown name, and when the
    remaining followers form a cycle (each depends, directly or not, on itself).
    """
    leaders = set(leader_names)
    names = [f.name for f in followers]
    for f in followers:
        for n in f.supervisor.neighbor_names:
            if n == f.name:
                raise ConfigError(f.parameter('neighbor_names'),
                                  f'{n!r} is this follower itself: a follower ranges to '
                                  'others, never to itself')
            if n not in leaders and n not in names:
                raise ConfigError(f.parameter('neighbor_names'),
                                  f'{n!r} is neither a leader nor a follower; valid: the '
                                  f'leaders {", ".join(leader_names)} (neighbor_names of the '
                                  f'{TRUTH_SECTION} section) and the followers '
                                  f'{", ".join(m for m in names if m != f.name)}')
    placed: set[str] = set()
    order: list[int] = []
    while len(order) < len(followers):
        ready = [k for k, f in enumerate(followers) if f.name not in placed
                 and all(n in leaders or n in placed for n in f.supervisor.neighbor_names)]
        if not ready:
            left = [f for f in followers if f.name not in placed]
            cycle = _cycle(left, leaders | placed)
            raise ConfigError(left[0].parameter('neighbor_names') if not cycle
                              else followers[names.index(cycle[0])].parameter('neighbor_names'),
                              'the followers ' + ' -> '.join(cycle) + ' range to each other in '
                              'a cycle: no follower may depend, directly or not, on itself '
                              '(each must be placed from leaders and followers placed before it)')
        order.append(ready[0])
        placed.add(followers[ready[0]].name)
    return tuple(order)


def _cycle(left: Sequence[Follower], placed: set[str]) -> list[str]:
    """A cycle among followers none of which can be placed (walk unplaced neighbours)."""
    by_name = {f.name: f for f in left}
    path = [left[0].name]
    while True:
        nxt = next(n for n in by_name[path[-1]].supervisor.neighbor_names if n not in placed)
        if nxt in path:
            return path[path.index(nxt):] + [nxt]
        path.append(nxt)


# -------------------------------------------------------------------------------- the shape
def proper_fit(source: FloatArray, target: FloatArray) -> FloatArray:
    """
    ``source`` moved onto ``target`` by the least-squares rotation and translation.

    Kabsch's method restricted to rotations (determinant +1): a mirror image is not fitted.
    """
    a = np.asarray(source, dtype=float)
    b = np.asarray(target, dtype=float)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    flip = np.diag([1.0, float(np.sign(np.linalg.det(u @ vt)) or 1.0)])
    rot = (u @ flip @ vt).T
    result: FloatArray = (a - ca) @ rot.T + cb
    return result


def formation_shape(leaders: ScenarioConfig, followers: Sequence[Follower],
                    order: Sequence[int], check: bool = True) -> dict[str, tuple[float, float]]:
    """
    Every agent's place at t = 0, and (``check``) each follower checked against it.

    The leaders are at their positions; each follower, in ``order``, at the target its
    desired distances give from its neighbours' places (module docstring). Raises
    :class:`ConfigError` naming the follower's ``nominal_neighbor_positions`` (its shape is not
    its neighbours' places up to a rotation and a translation, within ``geometry_tolerance``)
    or ``desired_distances`` (no target, or a misalignment above ``geometry_tolerance``), or
    what :func:`~formation_keeper.core.design.parameter_set_for` names.
    """
    shape = {n: (float(x), float(y))
             for n, (x, y) in zip(leaders.neighbor_names, leaders.neighbor_positions)}
    for k in order:
        f = followers[k]
        sup = f.supervisor
        tol = sup.geometry_tolerance if check else math.inf
        places = np.array([shape[n] for n in sup.neighbor_names])
        if check:
            try:   # the nominal geometry itself (co-linear, circles, P): named by parameter
                parameter_set_for(sup)
            except ConfigError as exc:
                raise _qualified(f.name, exc) from None
            nominal = np.array(sup.nominal_neighbor_positions)
            miss = np.linalg.norm(proper_fit(nominal, places) - places, axis=1)
        else:
            miss = np.zeros(1)
        _check_worst(f, 'nominal_neighbor_positions', miss, tol,
                     "the nominal shape is not the neighbours' places in the formation "
                     "(leaders' positions and followers' targets) up to a rotation and a "
                     'translation: {name} is {value:.4g} m off after the best fit, more than '
                     'geometry_tolerance ({tol} m); a mirror image does not fit')
        desired = np.array(sup.desired_distances)
        try:
            target = desired_place(places, desired, sup.target_side)
        except ConfigError as exc:     # two neighbours whose circles do not meet
            raise _qualified(f.name, exc) from None
        if len(places) > 2:
            residual = np.abs(np.linalg.norm(places - target[None, :], axis=1) - desired)
            _check_worst(f, 'desired_distances', residual, tol,
                         'inconsistent with the shape: no point is at these distances from '
                         "the neighbours' places; the best one misses the distance to {name} "
                         'by {value:.4g} m, more than geometry_tolerance ({tol} m)')
        shape[f.name] = (float(target[0]), float(target[1]))
    return shape


def _check_worst(follower: Follower, parameter: str, errors: FloatArray, tol: float,
                 text: str) -> None:
    """ConfigError naming ``parameter`` if the worst of ``errors`` (one per neighbour) > tol."""
    worst = int(np.argmax(errors))
    if float(errors[worst]) > tol:
        raise ConfigError(follower.parameter(parameter), text.format(
            name=follower.supervisor.neighbor_names[worst], value=float(errors[worst]),
            tol=tol))


def _message(exc: ConfigError) -> str:
    """The message of ``exc`` without the parameter's name."""
    prefix = f'parameter {exc.parameter!r}: '
    text = str(exc)
    return text[len(prefix):] if text.startswith(prefix) else text


def _qualified(follower: str, exc: ConfigError) -> ConfigError:
    """``exc`` with its parameter named as the follower's (``/<name>/supervisor.<param>``)."""
    return ConfigError(follower_parameter(follower, exc.parameter), _message(exc))


def build_formation(leaders: ScenarioConfig, followers: Sequence[Follower],
                    check_shape: bool = True) -> Formation:
    """
    Validate a formation: names, the ordering, one control rate, and (``check_shape``) each
    follower against the shape (module docstring). Raises :class:`ConfigError` by parameter.

    Without ``check_shape`` the followers' targets are still computed (a single-agent file
    whose true formation differs from its nominal shape is a valid study, not a mistake).
    """
    _check_names([f.name for f in followers], leaders.neighbor_names)
    rate = followers[0].supervisor.control_rate
    for f in followers[1:]:
        if f.supervisor.control_rate != rate:
            raise ConfigError(f.parameter('control_rate'), f'every follower must tick at one '
                              f'rate ({followers[0].name}: {rate} Hz), got '
                              f'{f.supervisor.control_rate} Hz')
    order = placement_order(leaders.neighbor_names, followers)
    shape = formation_shape(leaders, followers, order, check_shape)
    return Formation(leaders, tuple(followers), order, shape)


# ------------------------------------------------------------------------------ from files
def single_follower(scenario: ScenarioConfig, supervisor: SupervisorConfig,
                    name: str = 'agent0') -> Formation:
    """
    A single-agent scenario as a formation: its neighbours the leaders, agent 0 the follower.

    The neighbours take the supervisor's names (by position, as the single-agent simulation
    pairs them); the shape is not checked against the nominal one (see
    :func:`build_formation`).
    """
    leaders = replace(scenario, neighbor_names=supervisor.neighbor_names)
    return build_formation(leaders, [Follower(name, leaders, supervisor)], check_shape=False)


def formation_from_sections(sections: Sequence[tuple[str, Mapping[str, Any]]]) -> Formation:
    """
    A formation from the sections of a parameters file (``(node path, parameters)``, as
    :func:`~formation_keeper.core.config.load_params_sections` returns them); see the module
    docstring for the layout. Raises :class:`ConfigError` by parameter and
    :class:`FormationKeeperError` for a missing or misplaced section.
    """
    section, supervisors = _split(sections)
    params = dict(section)
    for key, instead in _REFUSED.items():
        if key in params:
            raise ConfigError(key, 'a formation file (with follower_names) gives every '
                              'follower its own: ' + (instead or 'it has no per-link bias'))
    formation_keys = {k: params.pop(k) for k in list(params) if k in FORMATION_SPECS_BY_NAME}
    leaders = ScenarioConfig.from_params(params)
    names = _follower_names(formation_keys.get('follower_names'), leaders.neighbor_names)
    values = {key: _split_per_follower(key, formation_keys.get(key), len(names))
              for key in _FOLLOWER_KEYS}
    if values['follower_positions'] is None:
        raise ConfigError('follower_positions', f'expected {2 * len(names)} numbers (x, y for '
                          f'each of the {len(names)} followers)')
    unknown = sorted(set(supervisors) - set(names))
    if unknown:
        raise FormationKeeperError(f'supervisor sections of namespaces that are not followers: '
                                   f'{", ".join("/" + n + "/supervisor" for n in unknown)}; '
                                   f'follower_names: {", ".join(names)}')
    followers = []
    for k, name in enumerate(names):
        if name not in supervisors:
            raise FormationKeeperError(f'follower {name!r} has no supervisor section: add '
                                       f'/{name}/supervisor: {{ros__parameters: {{...}}}}')
        try:
            supervisor = SupervisorConfig.from_params(supervisors[name])
        except ConfigError as exc:
            raise _qualified(name, exc) from None
        own = {}
        for key, (single, _) in _FOLLOWER_KEYS.items():
            given = values[key]
            if given is not None:
                own[single] = given[k]
        try:
            truth = ScenarioConfig.from_params({**params, **own})
        except ConfigError as exc:
            key = next((key for key, (single, _) in _FOLLOWER_KEYS.items()
                        if single == exc.parameter), exc.parameter)
            raise ConfigError(key, f'follower {name!r}: {_message(exc)}') from None
        followers.append(Follower(name, truth, supervisor))
    return build_formation(leaders, followers)


def _split(sections: Sequence[tuple[str, Mapping[str, Any]]]
           ) -> tuple[Mapping[str, Any], dict[str, Mapping[str, Any]]]:
    """The truth section and the supervisor sections by namespace (other nodes ignored)."""
    truth: Mapping[str, Any] | None = None
    supervisors: dict[str, Mapping[str, Any]] = {}
    for path, params in sections:
        tokens = [t for t in path.split('/') if t]
        node, namespace = tokens[-1], tokens[:-1]
        if node == TRUTH_SECTION:
            if truth is not None:
                raise FormationKeeperError(f'more than one {TRUTH_SECTION} section ({path}): a '
                                           'formation file has one truth')
            truth = params
        elif node == SUPERVISOR_SECTION:
            if len(namespace) != 1 or namespace[0] == '**':
                raise FormationKeeperError(
                    f"supervisor section {path!r}: a formation file keys each follower's "
                    'supervisor by its namespace, /<follower>/supervisor (a /**/supervisor '
                    'section would apply to every follower)')
            if namespace[0] in supervisors:
                raise FormationKeeperError(f'two supervisor sections for {namespace[0]!r}')
            supervisors[namespace[0]] = params
    if truth is None:
        raise FormationKeeperError(f'no {TRUTH_SECTION!r} section')
    return truth, supervisors


def _follower_names(value: Any, leaders: Sequence[str]) -> list[str]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError('follower_names', f'expected a list of names, got {value!r}')
    for n in value:
        if not n or not all(c.isalnum() or c == '_' for c in n) or n[0].isdigit():
            raise ConfigError('follower_names', f'{n!r} is not a valid namespace token '
                              '(letters, digits and _, not starting with a digit)')
    _check_names(list(value), leaders)
    return list(value)


def _check_names(names: Sequence[str], leaders: Sequence[str]) -> None:
    """At least one follower, unique names, none a leader's."""
    if not names:
        raise ConfigError('follower_names', 'at least one follower is needed')
    if len(set(names)) != len(names):
        raise ConfigError('follower_names', f'names must be unique, got {list(names)}')
    for name in names:
        if name in leaders:
            raise ConfigError('follower_names', f'{name!r} is also a leader (neighbor_names): '
                              'every agent has one name')


def _split_per_follower(key: str, value: Any, count: int) -> list[Any] | None:
    """One entry per follower from a flat array (None if absent or empty)."""
    if value is None or (isinstance(value, (list, tuple)) and not value):
        return None
    width = _FOLLOWER_KEYS[key][1]
    if not isinstance(value, (list, tuple)) or len(value) != width * count:
        what = 'numbers (x, y for each' if width == 2 else 'values (one for each'
        raise ConfigError(key, f'expected {width * count} {what} of the {count} followers in '
                          f'follower_names order) or none, got {value!r}')
    if width == 1:
        return list(value)
    return [list(value[i:i + width]) for i in range(0, len(value), width)]


def formation_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]] | None:
    """The sections of ``path`` if it is a formation file (its truth has follower_names)."""
    sections = load_params_sections(path)
    for key, params in sections:
        if key.strip('/').split('/')[-1] == TRUTH_SECTION and 'follower_names' in params:
            return sections
    return None


def load_formation(path: str | Path) -> Formation:
    """Load and validate a formation file (errors name the file)."""
    sections = formation_sections(path)
    if sections is None:
        raise FormationKeeperError(f'{path}: not a formation file (its {TRUTH_SECTION} section '
                                   'has no follower_names)')
    try:
        return formation_from_sections(sections)
    except ConfigError:
        raise
    except FormationKeeperError as exc:
        raise FormationKeeperError(f'{path}: {exc}') from None
