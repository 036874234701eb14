"""Benchmark of the quaternion helper (run by hand; no timing in the tests).

    PYTHONPATH=. .venv/bin/python bench/bench_rotations.py [--repeat N]

``core.rotations`` uses scipy's ``Rotation`` where it is as fast as hand-written numpy and keeps
the hand-written code where scipy is slower.  For each operation, at the sizes the project uses
(one quaternion per call in the estimator and the simulator; 1000 in a target propagation), this
prints the median time per call of both and the ratio scipy / hand-written (<= 1: scipy is as
fast, so the helper uses it).
"""

from __future__ import annotations

import argparse
import statistics
import timeit
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation


def _hand_quat_to_rot(q: np.ndarray) -> np.ndarray:  # the former hand-written version
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _median_us(f: Callable[[], object], number: int, repeat: int) -> float:
    return statistics.median(timeit.repeat(f, number=number, repeat=repeat)) / number * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=7)
    args = p.parse_args()
    from capture_planner.core import rotations as rot

    rng = np.random.default_rng(0)
    q1 = rot.quat_normalize(rng.normal(size=4))
    qn = rot.quat_normalize(rng.normal(size=(1000, 4)))
    m1, v1, vn = rot.quat_to_rot(q1), rng.normal(size=3), rng.normal(size=(1000, 3))
    cases = [
        ("quat -> matrix, 1", lambda: _hand_quat_to_rot(q1),
         lambda: Rotation.from_quat(q1).as_matrix(), 20000),
        ("quat -> matrix, 1000", lambda: _hand_quat_to_rot(qn),
         lambda: Rotation.from_quat(qn).as_matrix(), 500),
        ("rotate vectors, 1000", lambda: np.einsum("...ij,...j->...i", _hand_quat_to_rot(qn), vn),
         lambda: Rotation.from_quat(qn).apply(vn), 500),
        ("matrix -> quat, 1", lambda: rot.rot_to_quat(m1),
         lambda: Rotation.from_matrix(m1).as_quat(canonical=True), 20000),
        ("Hamilton product, 1000", lambda: rot.quat_multiply(qn, qn),
         lambda: (Rotation.from_quat(qn) * Rotation.from_quat(qn)).as_quat(), 200),
        ("exp map, 1", lambda: rot.quat_exp(v1), lambda: Rotation.from_rotvec(v1).as_quat(), 20000),
        ("log map, 1", lambda: rot.quat_log(q1), lambda: Rotation.from_quat(q1).as_rotvec(), 20000),
    ]
    print(f"{'operation':24s} {'hand [us]':>10s} {'scipy [us]':>11s} {'scipy/hand':>11s}  used")
    for name, hand, sp, number in cases:
        th, ts = _median_us(hand, number, args.repeat), _median_us(sp, number, args.repeat)
        used = "scipy" if name.startswith(("quat -> matrix", "rotate")) else "hand-written"
        print(f"{name:24s} {th:10.2f} {ts:11.2f} {ts / th:11.2f}  {used}")


if __name__ == "__main__":
    main()
