"""Clearance between the planned arm and the tumbling target (a check on the plan's rows).

The arm is represented by points along its links (the segments between consecutive joint frame
origins and to the end-effector, every ``spacing`` metres); the target by its box (a cube of half
side ``target.half_size`` about its COM, oriented as predicted).  A plan is refused when a point
comes closer than ``clearance`` to the box at a row time earlier than ``t_f - contact_window``.
What is guaranteed: the clearance at the plan's rows (the knots: interval ends and midpoints) and
at the link points; between rows and for link thickness the check is only as good as the row
spacing and ``clearance`` (choose ``clearance`` >= link radius + the distance a link moves
between two rows).  The base is not checked (it is not part of the arm's path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import FreeFloatingDynamics
from .rotations import quat_to_rot
from .target import TargetProperties, TargetState, propagate


@dataclass(frozen=True)
class ClearanceResult:
    """Least distance [m] between arm points and the box outside the contact window, when
    (s from t0) and at which arm body index; ``ok`` if not below the clearance."""

    ok: bool
    min_distance: float
    time: float
    body: int


def box_distance(points: np.ndarray, center: np.ndarray, rotation: np.ndarray,
                 half_size: float) -> np.ndarray:
    """Euclidean distance [m] of world points (k, 3) to a cube (half side ``half_size``) with
    centre ``center`` and body-to-world ``rotation``; 0 inside."""
    local = (np.asarray(points, float) - center) @ rotation
    outside = np.maximum(np.abs(local) - half_size, 0.0)
    return np.linalg.norm(outside, axis=-1)


def _quat_rot(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def target_pose_at(path: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Target COM [m] and rotation at time t from a path with rows [t, x, y, z, qx, qy, qz, qw]
    (linear position, normalised linear quaternion interpolation between rows)."""
    path = np.asarray(path, float)
    ts = path[:, 0]
    k = int(np.clip(np.searchsorted(ts, t) - 1, 0, len(ts) - 2)) if len(ts) > 1 else 0
    if len(ts) == 1:
        return path[0, 1:4], _quat_rot(path[0, 4:8])
    a = float(np.clip((t - ts[k]) / (ts[k + 1] - ts[k]), 0.0, 1.0))
    p = (1 - a) * path[k, 1:4] + a * path[k + 1, 1:4]
    q0, q1 = path[k, 4:8], path[k + 1, 4:8]
    q1 = q1 if np.dot(q0, q1) >= 0 else -q1
    return p, _quat_rot((1 - a) * q0 + a * q1)


def arm_points(dyn: FreeFloatingDynamics, q: np.ndarray, spacing: float = 0.1
               ) -> tuple[np.ndarray, np.ndarray]:
    """Points [m] along the arm's links at configuration q (world) and the body index of each."""
    origins = np.asarray(dyn.f_body_poses(q)[0])  # 3 x bodies
    _, r_e, _, _ = dyn.f_end_effector(q, np.zeros(dyn.nv))
    pts, owner = [], []
    bodies = dyn.model.bodies
    segments = [(b.parent, i) for i, b in enumerate(bodies) if i > 0 and b.parent > 0]
    ends = [(i, origins[:, i]) for i in range(1, len(bodies))]
    for parent, child in segments:
        a, b = origins[:, parent], origins[:, child]
        m = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        for s in np.linspace(0.0, 1.0, m + 1):
            pts.append(a + s * (b - a))
            owner.append(parent)
    ee_body = dyn.model.ee_body
    a, b = origins[:, ee_body], np.asarray(r_e).ravel()
    m = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
    for s in np.linspace(0.0, 1.0, m + 1):
        pts.append(a + s * (b - a))
        owner.append(ee_body)
    for i, o in ends:
        pts.append(o)
        owner.append(i)
    return np.array(pts), np.array(owner)


def check_clearance(dyn: FreeFloatingDynamics, t: np.ndarray, q: np.ndarray,
                    target_path: np.ndarray, half_size: float, clearance: float,
                    contact_window: float) -> ClearanceResult:
    """Least distance between the arm (rows ``q`` at times ``t`` [s from t0]) and the target box
    over t < t_f - ``contact_window``; ok when it is at least ``clearance``."""
    t = np.asarray(t, float)
    t_end = float(t[-1]) - contact_window
    best = (np.inf, float("nan"), -1)
    for k in range(len(t)):
        if t[k] >= t_end:
            break
        pts, owner = arm_points(dyn, q[k])
        c, R = target_pose_at(target_path, float(t[k]))
        dist = box_distance(pts, c, R, half_size)
        j = int(np.argmin(dist))
        if dist[j] < best[0]:
            best = (float(dist[j]), float(t[k]), int(owner[j]))
    return ClearanceResult(bool(best[0] >= clearance), best[0], best[1], best[2])


def target_path_before_capture(props: TargetProperties, t_f: float, grasp_position: np.ndarray,
                               grasp_velocity: np.ndarray, orientation: np.ndarray,
                               angular_velocity: np.ndarray, start: float,
                               rows: int = 41) -> np.ndarray:
    """The target over [start, t_f] from its predicted state at t_f, as the rows
    [t (s from start), x, y, z, qx, qy, qz, qw] that ``check_clearance`` takes.

    At t_f the grasp point a (``props.grasp_point``, body frame) is at ``grasp_position`` with
    ``grasp_velocity`` (world, m and m/s), the target attitude is ``orientation`` (Ft -> F0) and
    its angular velocity ``angular_velocity`` (world, rad/s); so the COM is r_g - R a, its
    velocity v_g - w x (R a), and the torque-free motion (Eq. 7) is propagated back to ``start``."""
    R = quat_to_rot(np.asarray(orientation, float))
    w_world = np.asarray(angular_velocity, float)
    arm = R @ np.asarray(props.grasp_point, float)
    state = TargetState(np.asarray(grasp_position, float) - arm, np.asarray(orientation, float),
                        np.asarray(grasp_velocity, float) - np.cross(w_world, arm), R.T @ w_world)
    horizon = max(float(t_f) - float(start), 0.0)
    back = np.linspace(-horizon, 0.0, max(int(rows), 2))
    traj = propagate(state, props, back)
    return np.column_stack([back + horizon, traj.position, traj.orientation])
