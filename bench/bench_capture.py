"""Benchmark: one capture-time search (Eq. 8) over a 60 s horizon for a 3D tumbling target.

Run by hand: ``.venv/bin/python bench/bench_capture.py [--repeat N]``.  Prints the median, min and
p90 wall time of ``find_capture_time`` and the ratio of the median to the 5 ms goal.  The first
call (CasADi function construction) is excluded as warm-up.

Then the workspace predicate the search uses when the free optimum is out of reach: the 7-joint
servicer's fixed-COM reach test of 400 points around its workspace, without and with the 2 cm
margin (six displaced points each), against the brute-force definition (every seed, 30 Newton
steps) on the same points: median wall time and the speed-up (no goal; the search calls it on
every coarse sample and every refinement round).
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


def bench_reach(repeat: int = 3) -> None:
    from capture_planner.core.config import load_scenario
    from capture_planner.core.dynamics import dynamics_from_scenario
    from capture_planner.core.kinematics import reachable_predicate, shared_kinematics

    root = Path(__file__).resolve().parents[1]
    s = load_scenario(root / "config" / "servicer_7dof.yaml")
    d = dynamics_from_scenario(s)
    kin = shared_kinematics(d)
    q0 = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, s["initial.joint_positions"]]
    com = np.asarray(d.f_com(q0)).ravel()
    pts = com + np.random.default_rng(0).normal(size=(400, 3)) + np.array([1.5, 0.0, 1.0])
    seeds = np.vstack([q0[7:], kin.seeds])

    def brute(points: np.ndarray) -> np.ndarray:
        fmap = kin._step_com.map(len(points) * len(seeds))
        th = np.tile(seeds.T, (1, len(points)))
        tgt = np.repeat(points.T, len(seeds), axis=1)
        att = np.repeat(q0[3:7, None], th.shape[1], 1)
        c = np.repeat(com[:, None], th.shape[1], 1)
        for _ in range(30):
            th = np.asarray(fmap(th, tgt, att, c)[0])
        res = np.asarray(fmap(th, tgt, att, c)[1]).ravel()
        tw = (th + np.pi) % (2 * np.pi) - np.pi
        inside = np.all((tw >= kin.lower[:, None] - 1e-9) & (tw <= kin.upper[:, None] + 1e-9), 0)
        return ((res < 1e-7) & inside).reshape(len(points), len(seeds)).any(axis=1)

    t0 = time.perf_counter()
    ref = brute(pts)
    t_brute = time.perf_counter() - t0
    for margin in (0.0, 0.02):
        reach = reachable_predicate(d, q0, margin, kin)
        reach(pts[:4])  # warm-up: mapped functions
        ts = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            got = reach(pts)
            ts.append(time.perf_counter() - t0)
        med = float(np.median(ts))
        same = "" if margin else f", verdicts equal to brute force: {bool(np.all(got == ref))}"
        print(f"servicer reach test, 400 points, margin {margin * 100:g} cm: median {med:.3f} s"
              f" (brute force without margin {t_brute:.2f} s, x{7 if margin else 1} with it: "
              f"{t_brute * (7 if margin else 1) / med:.0f}x faster){same}; "
              f"{int(got.sum())} reachable")


if __name__ == "__main__":
    main()
    bench_reach()
