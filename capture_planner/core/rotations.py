"""The one quaternion helper of the project (numeric; CasADi symbolic rotations stay in
``dynamics.py``, where they must be symbolic).

Convention everywhere: ``[x, y, z, w]`` (ROS and scipy order), Hamilton product, a unit
quaternion maps body-frame vectors to the parent (world) frame: ``v_world = R(q) @ v_body``.

``scipy.spatial.transform.Rotation`` does the work where it is as fast as hand-written numpy
(quaternion -> matrix, rotating vectors); ``bench/bench_rotations.py`` measures both.  Four
functions stay hand-written because scipy is slower for them at the sizes used here (a single
quaternion per call in the estimator and the simulator, batches in the target propagation):
matrix -> quaternion (Shepperd's method, one matrix per call), the Hamilton product (scipy
composes Rotation objects, about 10x slower on batches), and the exponential/logarithm maps of
the estimator's error state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) along the last axis."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p (x) q`` (broadcast over leading axes).  Hand-written: scipy's
    ``Rotation.__mul__`` is about 10x slower on batches."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw,
                     pw * qw - px * qx - py * qy - pz * qz], axis=-1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix/matrices (..., 3, 3) of quaternion(s) (..., 4), normalised first."""
    q = np.asarray(q, dtype=float)
    if q.ndim <= 2:
        return Rotation.from_quat(q).as_matrix()
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def rot_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix (3, 3) (Shepperd's method;
    hand-written: scipy's ``from_matrix`` costs 3x more for one matrix)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    diag = np.diag(r)
    k = int(np.argmax(np.r_[tr, diag]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s,
                      0.25 * s])
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[m, m])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[m] = (r[m, i] + r[i, m]) / s
        q[3] = (r[m, j] - r[j, m]) / s
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vector(s) ``v`` (..., 3) to world with quaternion(s) ``q`` (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    if q.ndim <= 2 and v.ndim <= 2:
        return Rotation.from_quat(q).apply(v)
    return np.einsum("...ij,...j->...i", quat_to_rot(q), v)


def quat_from_axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` [rad] about ``axis`` (normalised here)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return np.r_[a * math.sin(0.5 * angle), math.cos(0.5 * angle)]


def quat_exp(dtheta: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``dtheta`` [rad] (hand-written: 2x faster than
    ``Rotation.from_rotvec`` for one vector, and exact near zero)."""
    dtheta = np.asarray(dtheta, dtype=float)
    angle = float(np.linalg.norm(dtheta))
    if angle < 1e-12:
        q = np.r_[0.5 * dtheta, 1.0]
        return q / np.linalg.norm(q)
    return np.r_[math.sin(0.5 * angle) * dtheta / angle, math.cos(0.5 * angle)]


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of a unit quaternion (the shorter rotation: sign chosen w >= 0)."""
    q = np.asarray(q, dtype=float)
    if q[3] < 0.0:
        q = -q
    s = float(np.linalg.norm(q[:3]))
    if s < 1e-12:
        return 2.0 * q[:3]
    return 2.0 * math.atan2(s, q[3]) * q[:3] / s


def yaw_to_quat(yaw: float) -> np.ndarray:
    """Planar yaw [rad, about +z] -> quaternion."""
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])


def quat_to_yaw(q: np.ndarray) -> float:
    """Yaw [rad, in (-pi, pi]] of the z-y-x Euler angles of a quaternion."""
    x, y, z, w = np.asarray(q, dtype=float).reshape(4)
    return float(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


__all__ = ["quat_conjugate", "quat_exp", "quat_from_axis_angle", "quat_log", "quat_multiply",
           "quat_normalize", "quat_rotate", "quat_to_rot", "quat_to_yaw", "rot_to_quat",
           "yaw_to_quat"]
