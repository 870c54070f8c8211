"""
QoS profiles as rosbag2 records them, and how a recorder or a player matches them.

A profile is a plain dataclass (`QosProfile`, rmw policy names) so that bags can be written and
read without rclpy; `dump_qos_profiles` and `load_qos_profiles` convert a publisher list to and
from the YAML text rosbag2 stores as ``offered_qos_profiles`` (names since metadata version 9,
integers before).  `adapt_request_to_offers` and `adapt_offer_to_recorded_offers` follow
``Rosbag2QoS`` in ``rosbag2_storage/src/rosbag2_storage/qos.cpp`` (https://github.com/ros2/rosbag2,
Jazzy).  The conversions to and from rclpy's ``QoSProfile`` live in `formation_keeper.nodes.qos`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from formation_keeper.bag.rosbag2_yaml import dump_yaml
from formation_keeper.core.errors import FormationKeeperError

#: Policy values in rmw enum order, so that version-8 integers map to version-9 names.
HISTORY_POLICIES = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY_POLICIES = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY_POLICIES = (
    'system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS_POLICIES = (
    'system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
    'best_available')
#: Depth of the history rosbag2 requests when it subscribes (rmw default profile).
DEFAULT_HISTORY_DEPTH = 10
#: Subscription depth for topics whose publishers all keep a transient-local history.
TRANSIENT_LOCAL_DEPTH = 10_000


@dataclass(frozen=True)
class QosDuration:
    """A QoS duration as rmw stores it: seconds and nanoseconds."""

    sec: int = 0
    nsec: int = 0

    @classmethod
    def from_nanoseconds(cls, nanoseconds: int) -> QosDuration:
        """Split a duration in nanoseconds into seconds and nanoseconds."""
        sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
        return cls(sec, nsec)

    @property
    def nanoseconds(self) -> int:
        """Return the duration in nanoseconds."""
        return self.sec * 1_000_000_000 + self.nsec

    @property
    def is_default(self) -> bool:
        """Return True for the 'unspecified' (0) and 'infinite' durations."""
        return self.nanoseconds in (DURATION_UNSPECIFIED.nanoseconds,
                                    DURATION_INFINITE.nanoseconds)


#: rmw's unspecified duration (use the middleware default).
DURATION_UNSPECIFIED = QosDuration(0, 0)
#: rmw's infinite duration, as Fast DDS reports it for publishers.
DURATION_INFINITE = QosDuration(9223372036, 854775807)


@dataclass(frozen=True)
class QosProfile:
    """
    A QoS profile in the form rosbag2 records it for a publisher.

    Policy values are the rmw names (``keep_last``, ``reliable``, ``best_effort``,
    ``transient_local``, ``volatile``, ``automatic``, ...).
    """

    history: str = 'keep_last'
    depth: int = DEFAULT_HISTORY_DEPTH
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: QosDuration = DURATION_UNSPECIFIED
    lifespan: QosDuration = DURATION_UNSPECIFIED
    liveliness: str = 'system_default'
    liveliness_lease_duration: QosDuration = DURATION_UNSPECIFIED
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (('history', HISTORY_POLICIES),
                              ('reliability', RELIABILITY_POLICIES),
                              ('durability', DURABILITY_POLICIES),
                              ('liveliness', LIVELINESS_POLICIES)):
            if getattr(self, name) not in allowed:
                raise FormationKeeperError(
                    f'QoS {name} {getattr(self, name)!r} is not one of {", ".join(allowed)}')
        if self.depth < 0:
            raise FormationKeeperError(f'QoS depth must be >= 0, got {self.depth}')

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 writes for this profile (metadata version 9)."""
        def duration(value: QosDuration) -> dict[str, int]:
            return {'sec': value.sec, 'nsec': value.nsec}
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QosProfile:
        """
        Build a profile from a rosbag2 mapping.

        Accepts version-9 policy names and the integers of metadata version 8 and older.
        """
        def policy(key: str, names: tuple[str, ...]) -> str:
            value = data[key]
            if isinstance(value, bool):
                raise FormationKeeperError(f'QoS {key} must be a name or an integer')
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else 'unknown'
            name = str(value).lower()
            return name if name in names else 'unknown'

        def duration(key: str) -> QosDuration:
            value = data.get(key) or {}
            return QosDuration(int(value.get('sec', 0)), int(value.get('nsec', 0)))

        try:
            return cls(
                history=policy('history', HISTORY_POLICIES),
                depth=int(data.get('depth', 0)),
                reliability=policy('reliability', RELIABILITY_POLICIES),
                durability=policy('durability', DURABILITY_POLICIES),
                deadline=duration('deadline'),
                lifespan=duration('lifespan'),
                liveliness=policy('liveliness', LIVELINESS_POLICIES),
                liveliness_lease_duration=duration('liveliness_lease_duration'),
                avoid_ros_namespace_conventions=bool(
                    data.get('avoid_ros_namespace_conventions', False)),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            if isinstance(exc, FormationKeeperError):
                raise
            raise FormationKeeperError(f'invalid QoS profile {dict(data)!r}: {exc}') from None


def dump_qos_profiles(profiles: Iterable[QosProfile]) -> str:
    """
    Serialise offered QoS profiles to the YAML text rosbag2 stores in MCAP channel metadata.

    An empty sequence gives ``[]``, as rosbag2 writes for a topic without known publishers.
    """
    items = [profile.to_dict() for profile in profiles]
    if not items:
        return '[]'
    return dump_yaml(items).rstrip('\n')


def load_qos_profiles(text: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """
    Parse offered QoS profiles from rosbag2 YAML text or from an already parsed sequence.

    :raises FormationKeeperError: if the text is not a YAML sequence of QoS mappings.
    """
    if text is None or (isinstance(text, str) and not text.strip()):
        return []
    if isinstance(text, str):
        try:
            items = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise FormationKeeperError(f'offered_qos_profiles is not valid YAML: {exc}') from None
    else:
        items = text
    if items is None:
        return []
    if not isinstance(items, list) or not all(isinstance(item, Mapping) for item in items):
        raise FormationKeeperError(
            f'offered_qos_profiles must be a YAML sequence of mappings, got {items!r}')
    return [QosProfile.from_dict(item) for item in items]


def adapt_request_to_offers(
        offers: Sequence[QosProfile], depth: int = DEFAULT_HISTORY_DEPTH) -> QosProfile:
    """
    Return a subscription profile that can receive from every one of the offered profiles.

    Follows rosbag2's recorder: history ``keep_last(depth)`` (history does not affect matching;
    at least `TRANSIENT_LOCAL_DEPTH` for transient-local topics, whose history arrives at once);
    ``reliable`` only if every publisher is reliable, else ``best_effort``; ``transient_local``
    only if every publisher is, else ``volatile``; deadline, lifespan and liveliness left
    unspecified, which is compatible with any publisher.  Without offers the request is
    ``reliable``/``volatile``.
    """
    reliable = all(offer.reliability == 'reliable' for offer in offers)
    transient_local = bool(offers) and all(
        offer.durability == 'transient_local' for offer in offers)
    return QosProfile(
        history='keep_last',
        # A latched topic's history is delivered on matching: take all of it (a recorder that
        # joins late still gets e.g. the supervisor's input log from its first tick).
        depth=max(depth, TRANSIENT_LOCAL_DEPTH) if transient_local else depth,
        reliability='reliable' if reliable else 'best_effort',
        durability='transient_local' if transient_local else 'volatile',
    )


def adapt_offer_to_recorded_offers(recorded: Sequence[QosProfile]) -> QosProfile:
    """
    Return the profile a player should offer for a topic recorded with these offers.

    If every recorded offer agrees on the policies that affect matching (reliability,
    durability, deadline, liveliness and its lease), that profile is offered again, with a
    ``keep_last`` history at least `DEFAULT_HISTORY_DEPTH` deep; otherwise, or for policies
    the middleware reported as ``unknown``, rosbag2's default (reliable, volatile) is used.
    """
    default = QosProfile()
    if not recorded:
        return default
    first = recorded[0]
    matching = ('reliability', 'durability', 'deadline', 'liveliness',
                'liveliness_lease_duration')
    if any(getattr(offer, name) != getattr(first, name)
           for offer in recorded[1:] for name in matching):
        return default
    depth = max([DEFAULT_HISTORY_DEPTH] + [offer.depth for offer in recorded])
    return QosProfile(
        history='keep_last',
        depth=depth,
        reliability=(first.reliability if first.reliability in ('reliable', 'best_effort')
                     else default.reliability),
        durability=(first.durability if first.durability in ('volatile', 'transient_local')
                    else default.durability),
        deadline=DURATION_UNSPECIFIED if first.deadline.is_default else first.deadline,
        lifespan=DURATION_UNSPECIFIED if first.lifespan.is_default else first.lifespan,
        liveliness=(first.liveliness if first.liveliness in ('automatic', 'manual_by_topic')
                    else default.liveliness),
        liveliness_lease_duration=(
            DURATION_UNSPECIFIED if first.liveliness_lease_duration.is_default
            else first.liveliness_lease_duration),
    )


__all__ = [
    'DEFAULT_HISTORY_DEPTH', 'DURABILITY_POLICIES', 'DURATION_INFINITE', 'DURATION_UNSPECIFIED',
    'HISTORY_POLICIES', 'LIVELINESS_POLICIES', 'QosDuration', 'QosProfile',
    'RELIABILITY_POLICIES', 'TRANSIENT_LOCAL_DEPTH', 'adapt_offer_to_recorded_offers',
    'adapt_request_to_offers', 'dump_qos_profiles', 'load_qos_profiles',
]
