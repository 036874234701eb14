"""Scene primitives (``capture_planner.viz.scene``) <-> ``visualization_msgs/MarkerArray``.

Every marker is in frame ``world``, action ADD, lifetime 0 (kept until replaced), with the
primitive's namespace and id, so RViz and Foxglove update it in place.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from capture_msgs_py.convert import to_time_msg
from capture_msgs_py.frames import WORLD

# Points of the tip trail repeat from one scene to the next: reuse their (never modified) Point
# messages instead of building hundreds per scene (a Point costs ~8 us to construct in Python).
_POINTS: dict[tuple[float, float, float], Point] = {}
_POINTS_MAX = 20000


def _point(xyz: tuple[float, float, float]) -> Point:
    pt = _POINTS.get(xyz)
    if pt is None:
        if len(_POINTS) >= _POINTS_MAX:
            _POINTS.clear()
        pt = _POINTS[xyz] = Point(x=xyz[0], y=xyz[1], z=xyz[2], check_fields=False)
    return pt


def primitive_to_marker(p: Any, stamp: float, frame_id: str = WORLD) -> Marker:
    """One primitive (``viz.scene.Primitive``) as a Marker stamped ``stamp`` [s].

    The fields are floats from numpy arrays, so the generated classes' per-field type checks are
    skipped (``check_fields=False``): they cost more than the rest of the scene (a 500-point
    trail: 500 checked Point constructions per message; its points are reused, ``_point``)."""
    m = Marker(check_fields=False)
    m.header.stamp = to_time_msg(stamp)
    m.header.frame_id = frame_id
    m.ns = p.ns
    m.id = int(p.id)
    m.type = int(p.shape)
    m.action = Marker.ADD
    pos = np.asarray(p.position, float)
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in pos)
    q = np.asarray(p.orientation, float)
    (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
     m.pose.orientation.w) = (float(x) for x in q)
    m.scale.x, m.scale.y, m.scale.z = (float(x) for x in np.asarray(p.scale, float))
    m.color = ColorRGBA(r=float(p.color[0]), g=float(p.color[1]), b=float(p.color[2]),
                        a=float(p.color[3]))
    if p.points is not None:
        m.points = [_point(xyz) for xyz in map(tuple, np.asarray(p.points, float).tolist())]
    return m


def scene_to_msg(primitives: Iterable[Any], stamp: float, frame_id: str = WORLD) -> MarkerArray:
    """A MarkerArray of the primitives, all stamped ``stamp`` [s] in ``frame_id``."""
    return MarkerArray(markers=[primitive_to_marker(p, stamp, frame_id) for p in primitives])


class SceneMessages:
    """``scene_to_msg`` for one publisher that sends the same markers again and again (the
    simulator's scene at ``viz.scene_rate``): each (namespace, id) keeps its Marker, whose fixed
    fields (frame, namespace, id, type, action, colour) are set once; a new scene only writes
    stamp, pose, scale and points.  About a third of ``scene_to_msg``'s cost, and the same
    message.  The returned MarkerArray is only valid until the next ``build`` (publish it
    first: rclpy serializes it in ``publish``)."""

    def __init__(self, frame_id: str = WORLD) -> None:
        self.frame_id = frame_id
        self._markers: dict[tuple[str, int], tuple[Marker, int, tuple[float, ...]]] = {}

    def build(self, primitives: Iterable[Any], stamp: float) -> MarkerArray:
        time_msg = to_time_msg(stamp)
        out = []
        for p in primitives:
            key = (p.ns, int(p.id))
            kept = self._markers.get(key)
            look = (int(p.shape), tuple(p.color))
            if kept is None or kept[1:] != look:  # new, or drawn differently: a fresh Marker
                m = primitive_to_marker(p, stamp, self.frame_id)
                self._markers[key] = (m, *look)
                out.append(m)
                continue
            m = kept[0]
            m.header.stamp = time_msg
            pos = m.pose.position
            pos.x, pos.y, pos.z = np.asarray(p.position, float).tolist()
            q = m.pose.orientation
            q.x, q.y, q.z, q.w = np.asarray(p.orientation, float).tolist()
            sc = m.scale
            sc.x, sc.y, sc.z = np.asarray(p.scale, float).tolist()
            if p.points is not None:
                m.points = [_point(xyz) for xyz in map(tuple, np.asarray(p.points, float).tolist())]
            out.append(m)
        return MarkerArray(markers=out)


def markers_by_key(msg: MarkerArray) -> dict[tuple[str, int], Marker]:
    """The markers of an array by (namespace, id)."""
    return {(m.ns, m.id): m for m in msg.markers}


def marker_points(m: Marker) -> np.ndarray:
    """The marker's points as an (k, 3) array [m]."""
    return np.array([[p.x, p.y, p.z] for p in m.points], float).reshape(-1, 3)


def marker_position(m: Marker) -> np.ndarray:
    p = m.pose.position
    return np.array([p.x, p.y, p.z])


def marker_orientation(m: Marker) -> np.ndarray:
    q = m.pose.orientation
    return np.array([q.x, q.y, q.z, q.w])


__all__ = ["primitive_to_marker", "scene_to_msg", "SceneMessages", "markers_by_key", "marker_points",
           "marker_position", "marker_orientation"]
