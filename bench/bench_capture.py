"""Benchmark: one capture-time search (Eq. 8) over a 60 s horizon for a 3D tumbling target.

Run by hand: ``.venv/bin/python bench/bench_capture.py [--repeat N]``.  Prints the median, min and
p90 wall time of ``find_capture_time`` and the ratio of the median to the 5 ms goal.  The first
call (CasADi function construction) is excluded as warm-up.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from capture_planner.core.capture import CaptureSettings, find_capture_time
from capture_planner.core.target import (
    TargetProperties,
    TargetState,
    quat_normalize,
)

GOAL_MS = 5.0


def scenario() -> tuple[TargetState, TargetProperties, CaptureSettings, np.ndarray]:
    """Asymmetric tumbling target (full inertia tensor, non-principal w ~0.8 rad/s) 2.5 m away."""
    inertia = np.array([[18.0, 1.5, -0.8], [1.5, 24.0, 0.6], [-0.8, 0.6, 30.0]])
    props = TargetProperties(225.0, inertia, [0.5, 0.1, -0.2])
    state = TargetState(position=[2.0, 1.4, 0.3], orientation=quat_normalize([0.1, -0.2, 0.3, 0.9]),
                        velocity=[-0.002, 0.001, 0.0], angular_velocity=[0.35, -0.5, 0.55])
    settings = CaptureSettings(lead_time=1.0, horizon=61.0, coarse_step=0.05)
    return state, props, settings, np.array([0.05, 0.03, 0.0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    state, props, settings, rc = scenario()

    def reachable(p: np.ndarray) -> np.ndarray:  # an annulus-like ball workspace
        d = np.linalg.norm(p - [0.5, 0.0, 0.0], axis=1)
        return (d > 0.3) & (d < 2.5)

    for label, reach in (("no reachability", None), ("ball reachability", reachable)):
        find_capture_time(state, props, settings, rc, reachable=reach)  # warm-up
        ts = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            pred = find_capture_time(state, props, settings, rc, reachable=reach)
            ts.append(time.perf_counter() - t0)
        ms = np.array(ts) * 1e3
        med = float(np.median(ms))
        print(f"{label}: 60 s horizon, {args.repeat} runs: median {med:.3f} ms, "
              f"min {ms.min():.3f} ms, p90 {np.percentile(ms, 90):.3f} ms; "
              f"median / {GOAL_MS:g} ms goal = {med / GOAL_MS:.2f}")
        print(f"    status {pred.status.value}, t_f {pred.t_f:.6f} s, cos beta {pred.cos_beta:.9f}, "
              f"{len(pred.runner_ups)} runner-ups")


if __name__ == "__main__":
    main()
