"""QoS profiles of the capture suite, and conversions QoSProfile <-> plain dicts (rosbag2 v9 form).

* ``SENSOR_QOS``: measurements, best effort, keep last 10 (a lost measurement is superseded).
* ``STATE_QOS``: state streams (odometry, joint states, poses, wrenches), reliable, keep last 100
  (deep enough for a 1 kHz stream and a subscriber that is briefly busy).
* ``LATCHED_QOS``: /capture/prediction and /planner/trajectory, reliable + transient local, keep
  last 1: a late joiner immediately gets the latest prediction / plan.
* ``CLOCK_QOS``: /clock, as rclpy's own time source subscribes (best effort, keep last 1).
* ``DIAGNOSTICS_QOS``: /diagnostics, reliable, keep last 10.
"""

from __future__ import annotations

from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Subscription depth the recorder uses at least (keeps a 1 kHz burst while the writer is busy).
RECORDER_MIN_DEPTH: int = 1000

# rmw's "infinite" duration as rosbag2 writes it.
_INF_SEC = 9223372036
_INF_NSEC = 854775807


def _duration_to_dict(d: Duration) -> dict[str, int]:
    ns = d.nanoseconds
    if ns == 0 or ns >= _INF_SEC * 10**9 + _INF_NSEC:
        # 0 means "unspecified"/infinite for rmw; rosbag2 writes the rmw infinite constant.
        return {"sec": _INF_SEC, "nsec": _INF_NSEC}
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _dict_to_duration(d: dict[str, int] | None) -> Duration:
    if not d:
        return Duration()
    sec, nsec = int(d.get("sec", 0)), int(d.get("nsec", 0))
    if (sec, nsec) == (_INF_SEC, _INF_NSEC) or sec >= 2**31:
        return Duration()
    return Duration(seconds=sec, nanoseconds=nsec)


def _enum_name(v: Any) -> str:
    return v.name.lower()


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """Return ``profile`` as rosbag2 (metadata version 9) writes an offered QoS profile."""
    return {
        "history": _enum_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _enum_name(profile.reliability),
        "durability": _enum_name(profile.durability),
        "deadline": _duration_to_dict(profile.deadline),
        "lifespan": _duration_to_dict(profile.lifespan),
        "liveliness": _enum_name(profile.liveliness),
        "liveliness_lease_duration": _duration_to_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _policy(enum: Any, value: Any, default: Any) -> Any:
    if value is None:
        return default
    if isinstance(value, int):
        return enum(value)
    try:
        return enum[str(value).upper()]
    except KeyError:
        return default


def qos_from_dict(d: dict[str, Any]) -> QoSProfile:
    """Inverse of :func:`qos_to_dict`; accepts enum names (v9) or integers (v8 and older).

    ``unknown``/``system_default`` policies fall back to keep_last / reliable / volatile and
    depth 0 becomes 10, so the result can be used to create a publisher.
    """
    history = _policy(HistoryPolicy, d.get("history"), HistoryPolicy.KEEP_LAST)
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    reliability = _policy(ReliabilityPolicy, d.get("reliability"), ReliabilityPolicy.RELIABLE)
    if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        reliability = ReliabilityPolicy.RELIABLE
    durability = _policy(DurabilityPolicy, d.get("durability"), DurabilityPolicy.VOLATILE)
    if durability not in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        durability = DurabilityPolicy.VOLATILE
    liveliness = _policy(LivelinessPolicy, d.get("liveliness"), LivelinessPolicy.AUTOMATIC)
    if liveliness not in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        liveliness = LivelinessPolicy.AUTOMATIC
    depth = int(d.get("depth", 0) or 0)
    return QoSProfile(
        history=history,
        depth=depth if depth > 0 else 10,
        reliability=reliability,
        durability=durability,
        deadline=_dict_to_duration(d.get("deadline")),
        lifespan=_dict_to_duration(d.get("lifespan")),
        liveliness=liveliness,
        liveliness_lease_duration=_dict_to_duration(d.get("liveliness_lease_duration")),
        avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
    )


def recorder_qos(profile: QoSProfile, min_depth: int = RECORDER_MIN_DEPTH) -> QoSProfile:
    """Subscription profile for recording a topic offered with ``profile``.

    Same reliability and durability (so it matches the publishers and, for transient local,
    receives the latched sample), keep last with depth at least ``min_depth``.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(profile.depth), int(min_depth)),
        reliability=profile.reliability,
        durability=profile.durability,
    )


__all__ = [
    "SENSOR_QOS",
    "STATE_QOS",
    "LATCHED_QOS",
    "CLOCK_QOS",
    "DIAGNOSTICS_QOS",
    "RECORDER_MIN_DEPTH",
    "qos_to_dict",
    "qos_from_dict",
    "recorder_qos",
]
