"""QoS profiles as rosbag2 v9 records them (``offered_qos_profiles``), and the profile a
player republishes a topic with. rclpy is imported only where a profile is built."""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import suppress
from typing import Any

INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE [ns]

QosDict = dict[str, Any]  # one entry of offered_qos_profiles


def _duration_dict(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: Any) -> QosDict:
    """An rclpy ``QoSProfile`` as one entry of rosbag2 v9 ``offered_qos_profiles``
    (policy names lower case, durations as ``{sec, nsec}``; infinite = 9223372036 s
    854775807 ns, as the RMW reports it).

    :param profile: an rclpy ``QoSProfile`` (durations in ns).
    """
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration_dict(profile.deadline.nanoseconds),
        "lifespan": _duration_dict(profile.lifespan.nanoseconds),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def playback_qos(offered: Sequence[QosDict], depth: int = 10) -> Any:
    """The QoS to republish a topic with (rosbag2's ``adapt_offer_to_recorded_offers``): the
    recorded offer if all publishers offered the same reliability/durability/liveliness,
    with ``KEEP_LAST(depth)``; otherwise the default (reliable, volatile). Infinite
    durations are left unspecified (what an infinite offer means anyway).

    :param offered: the recorded offers of the topic's publishers (:func:`qos_to_dict`).
    :param depth: [messages] the ``KEEP_LAST`` history depth.
    :returns: an rclpy ``QoSProfile`` valid for a publisher.
    """
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    profile = QoSProfile(depth=depth)
    keys = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")
    if not offered or any({k: p.get(k) for k in keys} != {k: offered[0].get(k) for k in keys}
                          for p in offered):
        return profile
    first = offered[0]
    with suppress(KeyError, AttributeError, TypeError):
        profile.reliability = ReliabilityPolicy[str(first["reliability"]).upper()]
    with suppress(KeyError, AttributeError, TypeError):
        profile.durability = DurabilityPolicy[str(first["durability"]).upper()]
    with suppress(KeyError, AttributeError, TypeError):
        profile.liveliness = LivelinessPolicy[str(first["liveliness"]).upper()]
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        with suppress(KeyError, TypeError):
            ns = int(first[name]["sec"]) * 1_000_000_000 + int(first[name]["nsec"])
            if 0 < ns < INFINITE_NS:
                setattr(profile, name, Duration(nanoseconds=ns))
    for name, policy in (("reliability", ReliabilityPolicy), ("durability", DurabilityPolicy),
                         ("liveliness", LivelinessPolicy)):
        if getattr(profile, name) in (policy.UNKNOWN, policy.BEST_AVAILABLE):
            setattr(profile, name, policy.SYSTEM_DEFAULT)  # not valid for a publisher
    return profile
