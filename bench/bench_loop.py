"""Closed-loop accuracy with and without replanning, headless (core.loop.HeadlessRunner).

For each sensing level (sensor noise, observation time) and each mode (open loop: the plan
committed at t0 is flown with PD tracking; replan: shrinking-horizon replans during the approach)
it runs ``--seeds`` seeds and prints the median and worst miss, the capture rate and, next to them,
what the sensing allows: the estimator's own RMS uncertainty of the grasp point at t_f when the last
plan was requested (``RunResult.grasp_sigma``).  Goals (printed with their ratio): median miss
<= 2 mm at 2 cm / 40 s; >= 95 % captured at 5 cm / 15 s with replanning; with replanning the
median miss within 1.5x the sensing bound; one paper run (44 s sim) <= 10 s wall.

    .venv/bin/python bench/bench_loop.py [--config F] [--seeds 20] [--jobs 2] [--levels 0.02:40,...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from capture_planner.core.config import load_scenario  # noqa: E402
from capture_planner.core.loop import HeadlessRunner, RunResult  # noqa: E402

_RUNNER: dict[str, HeadlessRunner] = {}


def level_scenario(config: str, noise: float, observation: float):
    return load_scenario(config).with_overrides(**{
        "sim.sensor_noise": noise, "estimator.position_noise": noise,
        "sim.observation_time": observation})


def run_one(args: tuple[str, float, float, bool, int]) -> RunResult:
    config, noise, observation, replan, seed = args
    if config not in _RUNNER:
        _RUNNER[config] = HeadlessRunner(load_scenario(config))
    return _RUNNER[config].run(seed, scenario=level_scenario(config, noise, observation),
                               replan=replan)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "config" / "paper_table1.yaml"))
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1, help="processes (one runner each)")
    p.add_argument("--levels", default="0.02:40,0.05:15,0.10:8",
                   help="sensor noise [m]:observation time [s], comma separated")
    a = p.parse_args()
    levels = [tuple(float(x) for x in item.split(":")) for item in a.levels.split(",")]
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    jobs = [(a.config, n, o, r, s) for n, o in levels for r in (False, True) for s in seeds]
    t = time.perf_counter()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as pool:
            results = list(pool.map(run_one, jobs, chunksize=max(1, a.seeds // 2)))
    else:
        results = [run_one(j) for j in jobs]
    total = time.perf_counter() - t
    print(f"{len(results)} runs, {total:.0f} s wall ({a.jobs} process(es); the machine may be "
          "loaded by others)\n")
    print("| sensor noise / observation | mode | median miss [mm] | worst miss [mm] | captured | "
          "sensing bound sigma [mm] | median miss / bound | median wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    summary = {}
    for n, o in levels:
        for r in (False, True):
            rs = [x for (c, nn, oo, rr, s), x in zip(jobs, results, strict=True)
                  if (nn, oo, rr) == (n, o, r)]
            misses = [x.miss_distance for x in rs if x.miss_distance == x.miss_distance]
            med = statistics.median(misses) if misses else float("nan")
            worst = max(misses) if misses else float("nan")
            rate = sum(x.captured for x in rs) / len(rs)
            sig = statistics.median([x.grasp_sigma for x in rs if x.grasp_sigma == x.grasp_sigma]
                                    or [float("nan")])
            wall = statistics.median([x.wall_s for x in rs])
            summary[(n, o, r)] = (med, rate, sig)
            print(f"| {n * 100:.0f} cm / {o:.0f} s | {'replan' if r else 'open loop'} | "
                  f"{med * 1e3:.2f} | {worst * 1e3:.2f} | {rate * 100:.0f} % ({len(rs)}) | "
                  f"{sig * 1e3:.2f} | {med / sig:.2f} | {wall:.1f} |")
            others = {x.status for x in rs if not x.captured}
            if others:
                print(f"|  | not captured: {', '.join(sorted(others))} |  |  |  |  |  |  |")
    print("\nGoals:")
    key = (0.02, 40.0, True)
    if key in summary:
        med = summary[key][0]
        print(f"  median miss at 2 cm / 40 s (replan): {med * 1e3:.2f} mm, goal <= 2 mm "
              f"(ratio {med / 0.002:.2f})")
    key = (0.05, 15.0, True)
    if key in summary:
        print(f"  captured at 5 cm / 15 s with replanning: {summary[key][1] * 100:.0f} %, goal >= 95 %")
    for n, o in levels:
        if (n, o, True) in summary:
            med, _, sig = summary[(n, o, True)]
            print(f"  {n * 100:.0f} cm / {o:.0f} s replan: median miss / sensing bound = "
                  f"{med / sig:.2f}, goal <= 1.5")
    paper = [x.wall_s for (c, nn, oo, rr, s), x in zip(jobs, results, strict=True)
             if (nn, oo) == (0.02, 40.0)]
    if paper:
        med = statistics.median(paper)
        print(f"  paper run (44 s sim) wall: median {med:.1f} s, goal <= 10 s (ratio {med / 10:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
