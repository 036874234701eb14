"""Planner benchmark (run by hand; prints medians and ratios, no assertions).

    PYTHONPATH=. .venv/bin/python bench/bench_planner.py [config]

1. Nominal paper OCP (cube base, N = 20 Hermite-Simpson intervals: tip error of the re-simulated
   torques 0.07 mm), median per warm-started solve over boundary perturbations of 2 cm.
2. The paper's 1000-sample Metropolis-Hastings plan on 2 worker processes.
3. Sigma points (9 solves) and scrambled Sobol (16/32) against a 1024-sample QMC reference and
   against the MH plan's own error: RMS difference of theta*(t) [rad].
Every time is also given as the ratio to the paper's 73 min for 1000 samples.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from capture_planner.core.config import load_scenario
from capture_planner.core.dynamics import dynamics_from_scenario
from capture_planner.core.ocp import CaptureOCP, OCPSettings
from capture_planner.core.sampling import BoundaryDistribution, SampleSolver, stochastic_plan

ROOT = Path(__file__).resolve().parents[1]
PAPER_S = 73 * 60.0


def main() -> int:
    cfg = sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "config" / "paper_cube_base.yaml")
    s = load_scenario(cfg)
    d = dynamics_from_scenario(s)
    ocp = CaptureOCP(d, OCPSettings(intervals=s["planner.intervals"], tolerance=s["planner.tolerance"]))
    theta0 = np.asarray(s["initial.joint_positions"], float)
    pose0 = np.zeros(3)
    r_ef = np.array([2.22, 1.0])
    t_f = 4.0
    t = time.perf_counter()
    nominal, _ = ocp.solve_branches(theta0, r_ef, t_f, pose0)
    print(f"nominal (all IK branches, cold): {time.perf_counter() - t:.3f} s, J = {nominal.cost:.4f}")
    rng = np.random.default_rng(0)
    times, iters = [], []
    for _ in range(100):
        th = theta0 + rng.normal(0, 0.01, 2)
        rf = r_ef + rng.normal(0, 0.02, 2)
        r = ocp.solve(th, rf, t_f, pose0, guess=nominal)
        if r.ok:
            times.append(r.solve_time)
            iters.append(r.iterations)
    med = float(np.median(times))
    print(f"1. warm solve (N = {ocp.N}, tol {ocp.settings.tolerance:g}): median {1e3 * med:.1f} ms, "
          f"iterations median {np.median(iters):.0f} max {max(iters)} ({len(times)} feasible of 100)")
    r_e0 = ocp.kin.position_fixed_base(theta0, pose0)
    dist = BoundaryDistribution.create(r_e0, r_ef, s["planner.sigma_initial"], s["planner.sigma_final"])
    with SampleSolver(ocp, workers=2) as solver:
        solver._ensure_pool()
        runs = {}
        for name, sampler, n in [("ref qmc 1024", "qmc", 1024), ("mh 1000", "mh", 1000),
                                 ("sigma", "sigma", 1), ("qmc 16", "qmc", 16), ("qmc 32", "qmc", 32),
                                 ("mc 64", "mc", 64)]:
            res = stochastic_plan(ocp, nominal, dist, theta0, pose0, t_f, sampler, n, seed=1,
                                  solver=solver)
            runs[name] = res
        ref = runs["ref qmc 1024"].expected.theta
        print("2./3. sampled plans (2 worker processes); RMS of theta* - reference (QMC 1024) [rad]:")
        for name, res in runs.items():
            rms = float(np.sqrt(np.mean((res.expected.theta - ref) ** 2)))
            print(f"   {name:13s} wall {res.wall_time:7.3f} s  solves {res.solves:4d}  failed "
                  f"{res.expected.n_failed:4d}  RMS {rms:.2e}  vs paper 73 min: "
                  f"{PAPER_S / res.wall_time:8.0f}x")
        mh = runs["mh 1000"]
        print(f"   MH acceptance {mh.samples.info['acceptance_rate']:.2f}, ESS min "
              f"{mh.samples.info['ess_min']:.0f}, distinct states {mh.samples.info['distinct']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
