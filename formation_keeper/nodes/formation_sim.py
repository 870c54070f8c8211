"""
The ``formation_sim`` node: the truth of a whole formation, every follower in its namespace.

What ``neighbor_sim`` is for one agent, for a formation file (README, "Formations of many
robots"): it loads the file named by ``formation_file`` with the validation of the headless
``simulate`` (:func:`formation_keeper.core.formation.load_formation`), moves the leaders along
the path (:class:`~formation_keeper.core.scenario.Truth`) and each follower's body
(:class:`~formation_keeper.core.body.Body`, from its ``follower_*`` entries) with the command
its own supervisor sends, and measures every follower's ranges from the true positions at each
sample's time: a leader's in closed form, a follower's from the command it holds (both bodies
are advanced to the sample time). Follower ``k`` (file order) draws its samples' phases and
noise from ``default_rng(seed)`` for ``k = 0`` and ``default_rng([seed, 1, k])`` otherwise, as
the headless loop does (the sample times differ: here they follow the wall clock).

Topics (relative names; ``<f>`` a follower, ``<a>`` any agent):

* subscribes ``<f>/cmd_vel`` (``geometry_msgs/Twist``) and ``<f>/cmd_vel_stamped``
  (``TwistStamped``); a command older than 0.5 s (``sim_clock.COMMAND_TIMEOUT``) counts as
  zero, as a base's watchdog does, counted on the time the simulator ran: when the process
  itself was starved (no step for more than :data:`STARVED_GAP`), the commands sent meanwhile
  are still in its queue, and the gap does not count (on a loaded machine the followers
  stopped, the formation moving on, while their supervisors were sending commands);
* publishes ``<f>/range/<neighbour>`` (``sensor_msgs/Range``, sensor-data QoS) at the file's
  ``range_rate`` per link, for the neighbours in ``/<f>/supervisor``'s ``neighbor_names``;
* ``<f>/odom`` (``nav_msgs/Odometry``, REP 105) at ``odom_rate``, only for a follower whose
  supervisor needs odometry (``velocity_source: odom``, or a unicycle with
  ``heading_source: odom``);
* ``truth/<a>`` (``geometry_msgs/PoseStamped``: a leader's position, a follower's tag and base
  yaw), ``<f>/truth/range_error`` (``std_msgs/Float64``, the follower's norm over its own
  neighbours) and ``truth/range_error`` (the worst follower's, the formation's error) at
  20 Hz (``sim_clock.POSE_RATE``);
* ``/clock`` every step when ``publish_clock`` is true (as ``neighbor_sim``).

The node's own parameters (``sim_rate``, ``publish_clock``, ``time_scale``, ``world_frame``,
``range_min``, ``range_max``, ``odom_rate``) default to the values of the file's truth section
and may be overridden with ``-p``.
"""

from __future__ import annotations

from dataclasses import replace
import math
import sys
from typing import Any

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from numpy.typing import NDArray
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Range
from std_msgs.msg import Float64

from formation_keeper.core.body import Body
from formation_keeper.core.config import (
    BOOL,
    NEIGHBOR_SIM_NODE_PARAMETERS,
    ParameterSpec,
    SCENARIO_PARAMETERS,
    STRING,
)
from formation_keeper.core.drive import Drive
from formation_keeper.core.errors import ConfigError, FormationKeeperError
from formation_keeper.core.formation import Follower, Formation, load_formation, TRUTH_SECTION
from formation_keeper.core.noise import NoiseModel
from formation_keeper.core.scenario import range_error_norm, Truth
from formation_keeper.core.simulate import noise_model
from formation_keeper.nodes import conversions as conv
from formation_keeper.nodes import sim_clock as sim
from formation_keeper.nodes.params import (
    declare_parameters,
    EXECUTOR_SPEC,
    refuse_read_only,
    run_node,
    unknown_overrides,
)
from formation_keeper.nodes.timers import create_periodic_timer

FloatArray = NDArray[np.float64]
Twist3 = tuple[float, float, float]

NODE_NAME = 'formation_sim'
# A gap between two advances of the truth longer than this (s; a step is 5 ms at sim_rate 200)
# means the simulator did not run: the command watchdog does not count it.
STARVED_GAP = 0.05
ZERO: Twist3 = (0.0, 0.0, 0.0)

#: The simulator node's own keys (those of neighbor_sim that are not the headless truth), but
#: desired_distances: every follower's come from its supervisor section.
NODE_KEYS: tuple[ParameterSpec, ...] = tuple(
    s for s in NEIGHBOR_SIM_NODE_PARAMETERS[len(SCENARIO_PARAMETERS):]
    if s.name != 'desired_distances')
FORMATION_FILE_SPEC = ParameterSpec(
    'formation_file', STRING, '', '',
    'The formation file to simulate (required): its neighbor_sim section is the truth (leaders, '
    "path, noise, follower_* arrays), its /<f>/supervisor sections give each follower's links. "
    "The other parameters default to the truth section's values.")
ALL_PARAMETERS: tuple[ParameterSpec, ...] = (FORMATION_FILE_SPEC,) + NODE_KEYS + (EXECUTOR_SPEC,)


class _SimFollower:
    """One follower's body, command, sample schedule, noise and publishers."""

    def __init__(self, node: Node, formation: Formation, k: int, seed: int) -> None:
        f: Follower = formation.followers[k]
        self.name = f.name
        self.links = formation.links(k)
        self.desired = np.array(f.supervisor.desired_distances, dtype=float)
        self.body = Body(f.truth)
        self.base0 = (self.body.x, self.body.y)
        self.noise: NoiseModel = noise_model(f.truth)
        self.rng = np.random.default_rng(seed if k == 0 else [seed, 1, k])
        self.odom_rng = np.random.default_rng([seed, 105] if k == 0 else [seed, 105, k])
        self.samples = sim.SampleSchedule(len(self.links), 1.0 / f.truth.range_rate, self.rng)
        self.variance = f.truth.noise_std ** 2
        self.command: Twist3 = ZERO
        self.expiry = -math.inf
        ns = f.name
        self.range_pubs = [node.create_publisher(Range, f'{ns}/range/{n}',
                                                 qos_profile_sensor_data)
                           for n in f.supervisor.neighbor_names]
        self.truth_pub = node.create_publisher(PoseStamped, f'truth/{ns}', 10)
        self.error_pub = node.create_publisher(Float64, f'{ns}/truth/range_error', 10)
        self.odom_pub = (node.create_publisher(Odometry, f'{ns}/odom', 10)
                         if Drive(f.supervisor).needs_odom else None)

    def move(self, t: float) -> None:
        """Move the body to ``t`` with the command held (zero after its expiry)."""
        body = self.body
        if t <= body.t:
            return
        if self.expiry < t and self.command != ZERO:
            if self.expiry > body.t:
                body.advance(self.expiry, self.command)
            self.command = ZERO
        body.advance(t, self.command)


class FormationSimNode(Node):
    """Truth and noisy ranges of a formation, driven by every follower's commands."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        path = str(declare_parameters(self, (FORMATION_FILE_SPEC,))['formation_file'])
        if not path:
            raise ConfigError('formation_file', 'required: the formation file to simulate '
                              '(e.g. -p formation_file:=config/six_robots.yaml)')
        try:
            self.formation = load_formation(path)
        except ConfigError:
            raise
        except FormationKeeperError as exc:
            raise ConfigError('formation_file', str(exc)) from None
        specs = (FORMATION_FILE_SPEC,) + _file_defaults(path, NODE_KEYS) + (EXECUTOR_SPEC,)
        values = declare_parameters(self, specs[1:])
        for name in unknown_overrides(self, specs):
            self.get_logger().warning(f'ignoring unknown parameter {name!r}')
        self.add_on_set_parameters_callback(refuse_read_only(specs))
        self.clock = sim.SimClock(self, values)
        formation = self.formation
        self.leaders = Truth(formation.leaders)
        seed = formation.leaders.seed
        self.followers = [_SimFollower(self, formation, k, seed)
                          for k in range(len(formation.followers))]
        self.t = 0.0
        self.samples_published = 0
        self.samples_dropped = 0
        self.commands_received = 0
        self.starved_s = 0.0
        self._odom_every = sim.Every(1.0 / float(values['odom_rate']))
        self._pose_every = sim.Every(1.0 / sim.POSE_RATE)
        self._leader_pubs = [self.create_publisher(PoseStamped, f'truth/{n}', 10)
                             for n in formation.leader_names]
        self._error_pub = self.create_publisher(Float64, 'truth/range_error', 10)
        for k, f in enumerate(self.followers):
            self.create_subscription(Twist, f'{f.name}/cmd_vel',
                                     lambda msg, k=k: self._on_command(k, msg), sim.COMMAND_QOS)
            self.create_subscription(TwistStamped, f'{f.name}/cmd_vel_stamped',
                                     lambda msg, k=k: self._on_command(k, msg.twist),
                                     sim.COMMAND_QOS)
        create_periodic_timer(self, 1.0 / float(values['sim_rate']), self._on_step)
        links = sum(len(f.links) for f in self.followers)
        self.get_logger().info(
            f'{len(formation.leader_names)} leaders ({", ".join(formation.leader_names)}), '
            f'{len(self.followers)} followers ({", ".join(f.name for f in self.followers)}), '
            f'{links} links at {formation.leaders.range_rate:g} Hz each, '
            f'{float(values["sim_rate"]):g} steps/s '
            + self.clock.describe())

    # ------------------------------------------------------------------------ callbacks
    def _on_command(self, k: int, msg: Twist) -> None:
        self.commands_received += 1
        velocity = conv.twist_to_base_twist(msg)
        if not all(math.isfinite(v) for v in velocity):
            self.get_logger().warning(f'non-finite velocity command of {self.followers[k].name}'
                                      ' treated as zero', throttle_duration_sec=1.0)
            velocity = ZERO
        t = self.clock.sim_time()
        if t is None:
            return
        self._advance_to(t)
        self.followers[k].command = velocity
        self.followers[k].expiry = t + sim.COMMAND_TIMEOUT

    def _on_step(self) -> None:
        step = self.clock.step(self.t)
        if step is not None:
            self._advance_to(step[1])
            self._publish_due(*step)

    def _publish_due(self, own: float, t: float) -> None:
        """The truth and odometry due at ``own`` (the node's clock), for simulated ``t``."""
        for every, publish in ((self._odom_every, self._publish_odometry),
                               (self._pose_every, self._publish_truth)):
            if every.due(own):
                publish(t)

    # ---------------------------------------------------------------------------- truth
    def _advance_to(self, t: float) -> None:
        """Publish every range due up to ``t`` (measured at its time), move everyone to ``t``."""
        if t <= self.t:
            return
        gap = t - self.t
        if gap > STARVED_GAP:
            # The simulator itself did not run (a starved process): the commands sent meanwhile
            # wait in its queue, so the watchdog counts only the time it ran.
            self.starved_s += gap
            for f in self.followers:
                if f.expiry > self.t:
                    f.expiry += gap
        times: list[float] = []
        owners: list[int] = []
        links: list[int] = []
        for k, f in enumerate(self.followers):
            ts, ls, dropped = f.samples.due(t)
            self.samples_dropped += dropped
            times += ts
            links += ls
            owners += [k] * len(ts)
        if times:
            self._measure(np.array(times), np.array(owners), np.array(links, dtype=np.int64))
        for f in self.followers:
            f.move(t)
        self.t = t

    def _measure(self, times: FloatArray, owners: NDArray[np.int64],
                 links: NDArray[np.int64]) -> None:
        """The samples (any order) measured at their times and published, in time order."""
        order = np.argsort(times, kind='stable')
        times, owners, links = times[order], owners[order], links[order]
        true = np.empty(times.shape[0])
        for j, (ts, k, link) in enumerate(zip(times.tolist(), owners.tolist(), links.tolist())):
            f = self.followers[k]
            f.move(ts)
            is_leader, index = f.links[link]
            if is_leader:
                xi, yi = self.leaders.sample_positions(np.array([ts]),
                                                       np.array([index], dtype=np.int64))[0]
            else:
                other = self.followers[index]
                other.move(ts)
                xi, yi = other.body.tag_position()
            ox, oy = f.body.tag_position()
            true[j] = math.hypot(xi - ox, yi - oy)
        measured = np.empty_like(true)
        for k, f in enumerate(self.followers):
            mine = owners == k
            if np.any(mine):
                measured[mine] = f.noise.corrupt(true[mine], links[mine], f.rng)
        for ts, k, link, y in zip(times.tolist(), owners.tolist(), links.tolist(),
                                  measured.tolist()):
            if math.isnan(y):
                continue   # a dropout: nothing is sent
            f = self.followers[k]
            clock = self.clock
            f.range_pubs[link].publish(conv.range_message(
                y, clock.epoch + ts, sim.RANGE_FRAME, clock.range_min, clock.range_max,
                f.variance))
            self.samples_published += 1

    def positions(self, t: float) -> dict[str, FloatArray]:
        """Every agent's position (a follower's tag) now; ``t`` is the time of the leaders."""
        out = dict(zip(self.formation.leader_names, self.leaders.neighbors(t)))
        for f in self.followers:
            out[f.name] = np.array(f.body.tag_position())
        return out

    def follower_errors(self, t: float) -> list[float]:
        """Each follower's truth range-error norm over its own neighbours (file order)."""
        where = self.positions(t)
        names = self.formation.follower_names
        leaders = self.formation.leader_names
        return [range_error_norm(
            np.array([where[leaders[i] if lead else names[i]] for lead, i in f.links]),
            where[f.name], f.desired) for f in self.followers]

    def _publish_truth(self, t: float) -> None:
        stamp = self.clock.epoch + t
        frame = self.clock.world_frame
        yaw = self.leaders.formation_heading(t) if self.leaders.rotates else 0.0
        for pub, p in zip(self._leader_pubs, self.leaders.neighbors(t)):
            pub.publish(conv.pose_stamped(p, yaw, stamp, frame))
        errors = self.follower_errors(t)
        for f, error in zip(self.followers, errors):
            f.truth_pub.publish(conv.pose_stamped(np.array(f.body.tag_position()), f.body.psi,
                                                  stamp, frame))
            f.error_pub.publish(conv.float64(error))
        self._error_pub.publish(conv.float64(max(errors)))

    def _publish_odometry(self, t: float) -> None:
        """Odometry (REP 105) of each follower whose supervisor reads it."""
        for f in self.followers:
            if f.odom_pub is None:
                continue
            f.odom_pub.publish(sim.odometry(f.body, f.base0, f.odom_rng, self.clock.epoch + t))


def _file_defaults(path: str, specs: tuple[ParameterSpec, ...]) -> tuple[ParameterSpec, ...]:
    """``specs`` with the defaults the file's truth section sets (checked against bounds)."""
    from formation_keeper.core.formation import formation_sections
    sections = formation_sections(path) or []
    truth: dict[str, Any] = {}
    for key, params in sections:
        if key.strip('/').split('/')[-1] == TRUTH_SECTION:
            truth = params
    out = []
    for spec in specs:
        if spec.name not in truth:
            out.append(spec)
            continue
        value = truth[spec.name]
        low = -math.inf if spec.minimum is None else spec.minimum
        high = math.inf if spec.maximum is None else spec.maximum
        if spec.type == STRING:
            ok = isinstance(value, str)
        elif isinstance(value, bool) or spec.type == BOOL:
            ok = isinstance(value, bool) and spec.type == BOOL
        else:
            ok = isinstance(value, (int, float)) and low <= float(value) <= high
        if not ok:
            raise ConfigError(spec.name, f'{value!r} in the {TRUTH_SECTION} section of {path} '
                              f'is not valid for this parameter ({spec.description})')
        out.append(replace(spec, default=value))
    return tuple(out)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run formation_keeper formation_sim``."""
    return run_node(FormationSimNode, NODE_NAME, args, before_destroy=_report)


def _report(node: FormationSimNode) -> None:
    """The simulator's counts at the end (samples sent and dropped, time it was starved)."""
    node.get_logger().info(
        f'{node.samples_published} range samples published, {node.samples_dropped} dropped '
        f'(due more than {sim.MAX_CATCH_UP:g} s before a step ran), {node.commands_received} '
        f'commands received; starved (no step for over {STARVED_GAP:g} s) for '
        f'{node.starved_s:.2f} s in all')


if __name__ == '__main__':
    sys.exit(main())
