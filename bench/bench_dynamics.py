"""Benchmark of the free-floating dynamics and simulator (run by hand; no timing in the tests).

    PYTHONPATH=. .venv/bin/python bench/bench_dynamics.py [--repeat N] [--jit]

Prints medians and the ratio to each goal (ratio <= 1: goal met):

* planar forward dynamics from Python through FastFunction: <= 20 us per call
  (the plain Function.__call__ cost is printed for comparison);
* 20 s of planar simulation, Simulator.rollout with a smooth CasADi torque policy, and repeated
  Simulator.step at 200 Hz: <= 0.2 s wall;
* spatial 7-joint forward dynamics through FastFunction: <= 100 us per call.

Prototypes (not used by the package), printed after the shipped code paths: the rollout interval
expanded to SX before mapaccum, and with ``--jit`` the forward dynamics / rollout compiled with
CasADi's JIT (needs a C compiler).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from capture_planner.core.config import load_scenario
from capture_planner.core.dynamics import FreeFloatingDynamics, dynamics_from_scenario
from capture_planner.core.numeric import FastFunction
from capture_planner.core.simulate import Simulator

ROOT = Path(__file__).resolve().parents[1]
PLANAR = ROOT / "config" / "paper_table1.yaml"
SPATIAL = ROOT / "config" / "servicer_7dof.yaml"
GOAL_PLANAR_FD = 20e-6
GOAL_SIM_20S = 0.2
GOAL_SPATIAL_FD = 100e-6
SIM_DURATION = 20.0


def per_call(fn: Callable[[], object], calls: int, repeat: int) -> float:
    """Median over ``repeat`` batches of the mean time of one call [s]."""
    for _ in range(min(calls, 200)):  # warm-up
        fn()
    batches = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        batches.append((time.perf_counter() - t0) / calls)
    return statistics.median(batches)


CPU: list[float] = []  # CPU time of the last wall() median, printed next to it by report()


def wall(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(first call, median of the following ``repeat`` calls) wall time [s]; the median process CPU
    time goes to CPU[0] (on a shared, loaded machine wall > CPU)."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU[:] = [statistics.median(cpu)]
    return first, statistics.median(times)


def report(label: str, value: float, goal: float | None, unit: str) -> None:
    scale = {"us": 1e6, "s": 1.0, "ms": 1e3}[unit]
    line = f"  {label:<58s} {value * scale:10.3f} {unit}"
    if goal is not None:
        ratio = value / goal
        line += f"   goal {goal * scale:g} {unit}  ratio {ratio:5.2f}  {'OK' if ratio <= 1 else 'MISSED'}"
        if unit == "s" and CPU:
            line += f"  (CPU {CPU[0]:.3f} s)"
    print(line)


def sample_state(d: FreeFloatingDynamics, cfg: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = load_scenario(cfg)
    rng = np.random.default_rng(0)
    h = rng.normal(0, 1.0, d.nb)
    x = d.state(np.asarray(s["initial.joint_positions"]), rng.normal(0, 0.2, d.n), None, h)
    q, v = d.split(x)
    return q, v, rng.uniform(-0.5, 0.5, d.n)


def smooth_policy(d: FreeFloatingDynamics) -> ca.Function:
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", d.nq + d.nv)
    tau = [1.5 / (j + 1) * (ca.sin(0.7 * (j + 1) * t + j) + 0.5 * ca.cos(1.3 * t)) for j in range(d.n)]
    return ca.Function("policy", [t, x], [ca.vertcat(*tau)])


def step_loop(sim: Simulator, x0: np.ndarray, rate: float, duration: float) -> np.ndarray:
    x = x0
    dt = 1.0 / rate
    for k in range(round(duration * rate)):
        t = k * dt
        tau = np.array([1.5 * np.sin(0.7 * t), 0.75 * (np.sin(1.4 * t + 1) + 0.5 * np.cos(1.3 * t))])
        x, _ = sim.step(x, tau, dt)
    return x


def expanded_rollout(sim: Simulator, policy: ca.Function, substeps: int, n_out: int,
                     opts: dict | None = None) -> ca.Function:
    """Prototype: the shipped rollout's interval function expanded to SX (and optionally JIT
    compiled) before mapaccum."""
    h = sim.max_step
    xa = ca.MX.sym("xa", sim.nx + 2)
    x, w, t = xa[:sim.nx], xa[sim.nx], xa[sim.nx + 1]
    for k in range(substeps):
        x, w = sim._rk4(x, w, lambda tt, xx: policy(tt, xx), t + k * h, h)
    F = ca.Function("interval", [xa], [ca.vertcat(x, w, t + substeps * h)]).expand()
    if opts:
        xs = ca.SX.sym("xa", sim.nx + 2)
        F = ca.Function("interval_jit", [xs], [F(xs)], opts)
    return F.mapaccum("rollout", n_out)


def jit_options() -> dict:
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="batches / repetitions per figure")
    ap.add_argument("--jit", action="store_true", help="also time CasADi-JIT prototypes")
    args = ap.parse_args()
    print(f"casadi {ca.__version__}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())} (a loaded machine inflates the figures)")

    # --------------------------------------------------------------- planar forward dynamics
    d = dynamics_from_scenario(load_scenario(PLANAR))
    q, v, tau = sample_state(d, PLANAR)
    print("\nplanar 2-link forward dynamics (q, v, tau) -> dv")
    fast = FastFunction(d.f_forward_dynamics)
    report("FastFunction call", per_call(lambda: fast(q, v, tau), 2000, args.repeat), GOAL_PLANAR_FD, "us")
    f = d.f_forward_dynamics
    report("Function.__call__ (numpy in, DM out)", per_call(lambda: f(q, v, tau), 500, args.repeat),
           None, "us")
    if args.jit:
        fj = FastFunction(ca.Function("fd_jit", [d.q, d.v, d.tau], [d.forward_dynamics_expr], jit_options()))
        report("prototype: JIT-compiled, FastFunction", per_call(lambda: fj(q, v, tau), 2000, args.repeat),
               GOAL_PLANAR_FD, "us")

    # ----------------------------------------------------------------- planar 20 s simulation
    print(f"\nplanar {SIM_DURATION:g} s simulation (RK4, max_step 1 ms)")
    sim = Simulator(d, max_step=1e-3)
    x0 = np.concatenate([q, v])
    policy = smooth_policy(d)
    reps = max(3, args.repeat // 2)
    for label, out_step in [("rollout, smooth policy, output every 1 ms (default)", None),
                            ("rollout, smooth policy, output at 200 Hz", 0.005),
                            ("rollout, smooth policy, output at 10 Hz", 0.1)]:
        first, med = wall(lambda s=out_step: sim.rollout(x0, 0.0, SIM_DURATION, policy=policy,
                                                         output_step=s), reps)
        report(label + " (median)", med, GOAL_SIM_20S, "s")
        report("  first call", first, None, "s")
        # rollout rebuilds its MX graph on every call: a rollout of a single output interval costs
        # the graph building (the unrolled RK4 substeps and mapaccum) and almost no integration
        one = out_step if out_step is not None else sim.max_step
        _, build = wall(lambda s=out_step, one=one: sim.rollout(x0, 0.0, one, policy=policy, output_step=s),
                        reps)
        report("  of which graph building (rollout of one output interval)", build, None, "s")
    first, med = wall(lambda: step_loop(sim, x0, 200.0, SIM_DURATION), reps)
    report("Simulator.step at 200 Hz, 4000 calls (median)", med, GOAL_SIM_20S, "s")
    report("  first call (builds the 5-substep step function)", first, None, "s")
    init = np.concatenate([x0, [0.0, 0.0]])
    acc = expanded_rollout(sim, policy, 5, round(SIM_DURATION / 0.005))
    ref = sim.rollout(x0, 0.0, SIM_DURATION, policy=policy, output_step=0.005)[1][-1]
    assert np.allclose(np.asarray(acc(init))[:sim.nx, -1], ref, rtol=1e-10, atol=1e-12)
    _, med = wall(lambda: acc(init), reps)
    report("prototype: interval expanded to SX, 200 Hz output (eval only)", med, GOAL_SIM_20S, "s")
    if args.jit:
        t0 = time.perf_counter()
        accj = expanded_rollout(sim, policy, 5, round(SIM_DURATION / 0.005), jit_options())
        accj(init)
        report("prototype: expanded + JIT, first call (compiles)", time.perf_counter() - t0, None, "s")
        _, med = wall(lambda: accj(init), reps)
        report("prototype: expanded + JIT, 200 Hz output (eval only)", med, GOAL_SIM_20S, "s")

    # ---------------------------------------------------------------- spatial forward dynamics
    d7 = dynamics_from_scenario(load_scenario(SPATIAL))
    q7, v7, tau7 = sample_state(d7, SPATIAL)
    print("\nspatial 7-joint forward dynamics (6-DOF base, nv = 13)")
    t0 = time.perf_counter()
    fast7 = FastFunction(d7.f_forward_dynamics)
    report("FastFunction construction (builds M, c expressions)", time.perf_counter() - t0, None, "s")
    report("FastFunction call", per_call(lambda: fast7(q7, v7, tau7), 1000, args.repeat), GOAL_SPATIAL_FD,
           "us")
    f7 = d7.f_forward_dynamics
    report("Function.__call__", per_call(lambda: f7(q7, v7, tau7), 300, args.repeat), None, "us")
    if args.jit:
        fj7 = ca.Function("fd7_jit", [d7.q, d7.v, d7.tau],
                          [ca.solve(d7.mass_matrix_expr,
                                    ca.vertcat(ca.SX.zeros(d7.nb), d7.tau) - d7.bias_expr)], jit_options())
        fj7 = FastFunction(fj7)
        assert np.allclose(fj7(q7, v7, tau7)[0], fast7(q7, v7, tau7)[0], rtol=1e-9, atol=1e-12)
        report("prototype: SX solve, JIT-compiled, FastFunction",
               per_call(lambda: fj7(q7, v7, tau7), 1000, args.repeat), GOAL_SPATIAL_FD, "us")


if __name__ == "__main__":
    main()
