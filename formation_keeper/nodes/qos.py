"""
Conversions between rclpy's ``QoSProfile`` and the plain `QosProfile` that bags record.

`formation_keeper.bag.qos` keeps QoS profiles ROS-free (rmw policy names, as rosbag2 stores
them); the recorder reads its publishers' offers through `qos_from_rclpy` and both the recorder
and the player (`formation_keeper.nodes.player`) create their endpoints through `qos_to_rclpy`.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from formation_keeper.bag.qos import DURATION_UNSPECIFIED, QosDuration, QosProfile


def _duration_to_rclpy(value: QosDuration) -> Duration:
    return Duration(nanoseconds=value.nanoseconds)


def qos_to_rclpy(profile: QosProfile) -> QoSProfile:
    """Return the rclpy ``QoSProfile`` for a `QosProfile` (unknown policies: system default)."""
    def policy(enum: type[IntEnum], name: str) -> Any:
        return enum.__members__.get(name.upper(), enum['SYSTEM_DEFAULT'])

    history = policy(HistoryPolicy, profile.history)
    if history == HistoryPolicy.UNKNOWN:
        history = HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history,
        depth=max(profile.depth, 1),
        reliability=policy(ReliabilityPolicy, profile.reliability),
        durability=policy(DurabilityPolicy, profile.durability),
        deadline=_duration_to_rclpy(profile.deadline),
        lifespan=_duration_to_rclpy(profile.lifespan),
        liveliness=policy(LivelinessPolicy, profile.liveliness),
        liveliness_lease_duration=_duration_to_rclpy(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def qos_from_rclpy(qos: QoSProfile) -> QosProfile:
    """Return the `QosProfile` (rmw policy names) of an rclpy ``QoSProfile``."""
    def duration(value: Duration | None) -> QosDuration:
        if value is None:
            return DURATION_UNSPECIFIED
        return QosDuration.from_nanoseconds(value.nanoseconds)

    return QosProfile(
        history=qos.history.name.lower(),
        depth=int(qos.depth),
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        deadline=duration(qos.deadline),
        lifespan=duration(qos.lifespan),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration=duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


__all__ = ['qos_from_rclpy', 'qos_to_rclpy']
