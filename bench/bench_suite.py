"""Suite benchmark (run by hand; prints medians and ratios to the goals, no assertions).

    .venv/bin/python bench/bench_suite.py [--config config/paper_table1.yaml] [--repeats 12]
                                          [--domain 185]

(a) Latency from a new target estimate to a published JointTrajectory (the stochastic
    sigma-point plan of config/paper_table1.yaml): one process with a ``capture_time`` and a
    ``planner`` node on a MultiThreadedExecutor; the bench publishes /clock and a converged
    /target/state (the truth state propagated to the stamp, twist in the target frame, small
    covariances) and times until /planner/trajectory arrives, the clock running at real time
    meanwhile (up to the next estimate's stamp).  Then every estimate is shifted by
    2 cm alternately (each one moves the grasp point beyond ``planner.replan_tolerance``, so it
    triggers a new prediction and a replan).  Goal: planning bound 0.5 s (the planner's
    best-estimator goal) + 50 ms = 0.55 s.  The estimate -> /capture/prediction share is printed
    too.  With a free-floating base (``--config config/servicer_7dof.yaml``): the nominal spatial
    plan, the shift 2 cm towards the base, goal 1.5 s; its first reachable opportunity is
    searched from 36 s on (``--start 36 --end 44``).
(b) The simulator's real-time factor on the paper scenario: ``core.world.CaptureWorld`` stepped
    for 40 s of sim time tracking the paper plan (pure stepping), and the ``dynamics_sim`` node
    publishing at its default rate with ``sim.real_time_factor`` 1000 and ``sim.max_duty`` 1 (alone
    in its process it need not rest for other nodes; so it never waits for
    the wall clock), measured as sim
    seconds per wall second from its /clock.  Goal >= 20x.
(c) The recorder's 1 kHz figure is bench/bench_recorder.py's (not repeated here).

The machine is shared: figures scatter, compare medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
from pathlib import Path
from typing import Any

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from capture_msgs_py import (
    TOPICS,
    clock_from_msg,
    clock_to_msg,
    joint_state_to_msg,
    odometry_to_msg,
    time_to_seconds,
    yaw_to_quaternion,
)
from capture_msgs_py.topics import (
    BASE_ODOM,
    CAPTURE_PREDICTION,
    CLOCK,
    JOINT_STATES,
    PLANNER_TRAJECTORY,
    TARGET_STATE,
)
from capture_planner.core.config import load_scenario
from capture_planner.core.planning import CapturePlanner, PlanRequest
from capture_planner.core.target import TargetProperties, TargetState, predict, quat_to_rot
from capture_planner.core.world import CaptureWorld, JointTrajectoryCommand
from capture_planner.nodes.capture_time import CaptureTime
from capture_planner.nodes.dynamics_sim import DynamicsSim
from capture_planner.nodes.planner import Planner

ROOT = Path(__file__).resolve().parents[1]
PLANNING_BOUND_S = 0.5
GOAL_LATENCY_S = PLANNING_BOUND_S + 0.050
#: A free-floating (6-DOF) base: the spatial planner's goal, estimate -> trajectory.
GOAL_LATENCY_SPATIAL_S = 1.5
GOAL_RTF = 20.0


def wait_for(pred: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return bool(pred())
        time.sleep(0.001)
    return True


def ros_args(config: Path, *extra: str) -> list[str]:
    args = ["--ros-args", "--params-file", str(config), "-p", f"config_file:={config}"]
    for e in extra:
        args += ["-p", e]
    return args


class Spinner:
    """A MultiThreadedExecutor on its own context, spun by a thread."""

    def __init__(self, domain: int, threads: int = 4) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = MultiThreadedExecutor(num_threads=threads, context=self.ctx)
        self.nodes: list[Node] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        for node in self.nodes:
            close = getattr(node, "close", None)
            if callable(close):
                close()
        self._stop.set()
        self.executor.wake()
        self._thread.join(5.0)
        for node in self.nodes:
            node.destroy_node()
        self.executor.shutdown(timeout_sec=2)
        rclpy.try_shutdown(context=self.ctx)


def median_line(label: str, values: list[float], goal: float, unit: str, higher_is_better: bool
                ) -> None:
    if not values:
        print(f"   {label:44s} no samples")
        return
    med = statistics.median(values)
    met = (med >= goal) if higher_is_better else (med <= goal)
    print(f"   {label:44s} median {med:8.4f} {unit} (min {min(values):.4f}, max {max(values):.4f}, "
          f"n = {len(values)})  goal {'>=' if higher_is_better else '<='} {goal:g} {unit}: "
          f"{med / goal:5.2f} of goal ({'MET' if met else 'NOT MET'})")


# ================================================================================ (a) latency
def bench_latency(config: Path, domain: int, repeats: int, verbose: bool = False,
                  start: float | None = None, end: float | None = None) -> None:
    print("(a) latency: new /target/state estimate -> /planner/trajectory "
          "(capture_time + planner in one process)")
    s = load_scenario(config)
    props = TargetProperties.from_scenario(s)
    truth_t0 = TargetState.from_scenario(s)
    t0 = float(s["sim.observation_time"])
    period = float(s["capture.prediction_period"])
    theta0 = np.asarray(s["initial.joint_positions"], float)
    sp = Spinner(domain)
    try:
        t_build = time.perf_counter()
        planner = sp.add(Planner(context=sp.ctx, cli_args=ros_args(config, "use_sim_time:=true")))
        capture = sp.add(CaptureTime(context=sp.ctx,
                                     cli_args=ros_args(config, "use_sim_time:=true")))
        io = sp.add(Node("bench_suite_io", context=sp.ctx))
        pubs = {t: io.create_publisher(TOPICS[t].msg_type, t, TOPICS[t].qos)
                for t in (CLOCK, TARGET_STATE, JOINT_STATES, BASE_ODOM)}
        lock = threading.Lock()
        arrivals: dict[str, list[tuple[float, Any]]] = {PLANNER_TRAJECTORY: [],
                                                        CAPTURE_PREDICTION: []}

        def recorder(topic: str) -> Any:
            def cb(msg: Any) -> None:
                now = time.perf_counter()
                with lock:
                    arrivals[topic].append((now, msg))
            return cb

        io.create_subscription(JointTrajectory, PLANNER_TRAJECTORY, recorder(PLANNER_TRAJECTORY),
                               TOPICS[PLANNER_TRAJECTORY].qos)
        io.create_subscription(Odometry, CAPTURE_PREDICTION, recorder(CAPTURE_PREDICTION),
                               TOPICS[CAPTURE_PREDICTION].qos)
        if not wait_for(lambda: planner.planner is not None, 120.0):
            print("   planner never became ready")
            return
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 10.0)
        print(f"   nodes ready in {time.perf_counter() - t_build:.2f} s "
              f"(planner samples {s['planner.samples']}, sampler {s['planner.sampler']}, "
              f"workers {s['planner.workers']})")

        def set_clock(t: float) -> None:
            ns = int(round(t * 1e9))
            for _ in range(5):
                pubs[CLOCK].publish(clock_to_msg(t))
                if wait_for(lambda: planner.get_clock().now().nanoseconds == ns
                            and capture.get_clock().now().nanoseconds == ns, 1.0):
                    return
            raise RuntimeError(f"clock {t} s not received")

        def wait_running(done: Any, t_from: float, t_to: float, timeout_s: float) -> bool:
            """Wait for ``done`` while /clock runs at real time from ``t_from``, held at ``t_to``
            (before the next estimate's stamp): a replan during the approach is started by the
            supervisor's tick, a timer on the sim clock, which a frozen clock never fires."""
            t_wall = time.perf_counter()
            while time.perf_counter() - t_wall < timeout_s:
                if done():
                    return True
                pubs[CLOCK].publish(clock_to_msg(min(t_to, t_from + time.perf_counter() - t_wall)))
                time.sleep(0.05)
            return bool(done())

        stamp = 10.0
        set_clock(stamp)
        n = len(theta0)
        pubs[JOINT_STATES].publish(joint_state_to_msg(stamp, list(planner.joint_names), theta0,
                                                      np.zeros(n), np.zeros(n)))
        spatial = s["scenario.root_joint"] == "free"
        base = np.asarray(s["initial.base_pose"], float)
        if spatial:  # [x, y, z, qx, qy, qz, qw]
            base_position, base_q = base[:3], base[3:]
        else:  # [x, y, yaw] (empty: the origin)
            base = base if base.size else np.zeros(3)
            base_position, base_q = np.r_[base[:2], 0.0], yaw_to_quaternion(float(base[2]))
        pubs[BASE_ODOM].publish(odometry_to_msg(stamp, "world", "base_link", base_position,
                                                base_q, np.zeros(3), np.zeros(3)))
        wait_for(lambda: planner._joints is not None, 5.0)
        if spatial:  # 2 cm towards the base (the servicer's grasp point is reached from it)
            d = base_position - predict(truth_t0, props, 0.0).position
            shift = d / np.linalg.norm(d) * 0.02
        else:  # towards joint 1 (the paper's grasp point is 5 mm inside the reach margin)
            shift = np.array([-0.864, -0.502, 0.0]) * 0.02
        goal = GOAL_LATENCY_SPATIAL_S if spatial else GOAL_LATENCY_S
        first: float | None = None
        latencies: list[float] = []
        to_prediction: list[float] = []
        missed = 0
        # estimates are searched from capture.search_ahead before t0, planned from
        # planner.plan_ahead before it (0: no bound)
        aheads = [a for a in (float(s["capture.search_ahead"]), float(s["planner.plan_ahead"]))
                  if a > 0]
        first_stamp = max(stamp, t0 - min(aheads)) if aheads else stamp
        first_stamp = first_stamp if start is None else float(start)
        last_stamp = t0 - 1.0 if end is None else float(end)
        for i in range(repeats + 1):
            stamp = first_stamp + i * max(period, 0.1) * 1.01  # each estimate is searched
            if stamp > last_stamp:
                print(f"   stopping at {i} estimates: the clock stays before {last_stamp} s "
                      "(--end; default t0 - 1 s)")
                break
            set_clock(stamp)
            truth = predict(truth_t0, props, stamp - t0)
            pos = truth.position + (shift if i % 2 else 0.0)
            r = quat_to_rot(truth.orientation)
            msg = odometry_to_msg(stamp, "world", "target", pos, truth.orientation,
                                  r.T @ truth.velocity, truth.angular_velocity,
                                  np.eye(6) * 1e-6,
                                  # angular std 1e-4 rad/s < estimator.converged_... 5e-4
                                  np.eye(6) * 1e-8)
            with lock:
                n_traj, n_pred = (len(arrivals[PLANNER_TRAJECTORY]),
                                  len(arrivals[CAPTURE_PREDICTION]))
            t_send = time.perf_counter()
            pubs[TARGET_STATE].publish(msg)
            if not wait_running(lambda n=n_traj: len(arrivals[PLANNER_TRAJECTORY]) > n, stamp,
                                stamp + max(period, 0.1), 15.0):
                missed += 1
                print(f"   estimate {i} (stamp {stamp:.2f}): no trajectory within 15 s "
                      f"(capture_time: {capture.last_message!r})")
                continue
            with lock:
                t_traj, traj = arrivals[PLANNER_TRAJECTORY][n_traj]
                preds = arrivals[CAPTURE_PREDICTION][n_pred:]
            lat = t_traj - t_send
            if len(traj.points) < 2:
                print(f"   estimate {i}: hold trajectory (no feasible plan), excluded")
                continue
            if preds:
                to_prediction.append(preds[0][0] - t_send)
            if first is None:
                first = lat
                t_f = time_to_seconds(preds[0][1].header.stamp) if preds else float("nan")
                print(f"   first plan (cold): {lat:.4f} s; t_f = {t_f:.3f} s, start "
                      f"{time_to_seconds(traj.header.stamp):.3f} s")
            else:
                latencies.append(lat)
            if verbose:
                pl = (f"{preds[0][0] - t_send:.4f} s to the prediction, " if preds else "")
                print(f"   estimate {i} (stamp {stamp:.2f}, shift {i % 2 * 2} cm): {pl}"
                      f"{lat:.4f} s to the trajectory")
        median_line("estimate -> trajectory (replans)", latencies, goal, "s", False)
        if to_prediction:
            print(f"   {'of which estimate -> /capture/prediction':44s} median "
                  f"{statistics.median(to_prediction):8.4f} s")
        if missed:
            print(f"   {missed} estimates produced no trajectory")
    finally:
        sp.close()


# ============================================================================= (b) sim speed
def bench_world(config: Path, repeats: int) -> None:
    print("(b) simulator real-time factor (paper scenario)")
    s = load_scenario(config)
    t0 = float(s["sim.observation_time"])
    cp = CapturePlanner(s)
    try:
        plan = cp.plan(PlanRequest(np.asarray(s["initial.joint_positions"], float),
                                   np.array([2.22, 1.0, 0.0]), 4.0, np.zeros(3)))
    finally:
        cp.close()
    if not plan.ok:
        print(f"   paper plan failed: {plan.summary.status}")
        return
    rtf: list[float] = []
    misses: list[float] = []
    for _ in range(repeats):
        world = CaptureWorld(s)
        world.command(JointTrajectoryCommand(start=t0, times=plan.t, positions=plan.theta,
                                             velocities=plan.theta_dot, efforts=plan.tau))
        n = round(40.0 / world.dt)
        w = time.perf_counter()
        for _ in range(n):
            world.step()
        rtf.append(world.t / (time.perf_counter() - w))
        if world.outcome is not None:
            misses.append(world.outcome.miss_distance)
    median_line("CaptureWorld.step, 40 s sim", rtf, GOAL_RTF, "x", True)
    if misses:
        print(f"   (capture miss in these runs: {1e3 * statistics.median(misses):.2f} mm)")


def _dynamics_sim_once(config: Path, domain: int) -> tuple[float, float, str]:
    """One dynamics_sim run to its timeout: (RTF from /clock, RTF from start to finish, note)."""
    sp = Spinner(domain)
    try:
        sim = sp.add(DynamicsSim(context=sp.ctx, cli_args=ros_args(
            config, "sim.real_time_factor:=1000.0", "sim.max_duty:=1.0", "autostart:=false")))
        sim.trigger_configure()  # built, not stepping
        io = sp.add(Node("bench_suite_clock", context=sp.ctx))
        lock = threading.Lock()
        clocks: list[tuple[float, float]] = []

        def on_clock(msg: Clock) -> None:
            now = time.perf_counter()
            with lock:
                clocks.append((now, clock_from_msg(msg)))

        io.create_subscription(Clock, CLOCK, on_clock, TOPICS[CLOCK].qos)
        wait_for(lambda: io.count_publishers(CLOCK) > 0, 10.0)
        w_start = time.perf_counter()
        sim.trigger_activate()  # starts stepping
        if not sim.finished.wait(120.0):
            return float("nan"), float("nan"), "did not finish within 120 s"
        w_end = time.perf_counter()
        assert sim.world is not None
        with lock:
            (w0, s0), (w1, s1) = clocks[0], clocks[-1]
        rate = sim.get_parameter("publish_rate").value
        note = (f"publish_rate {rate:g} Hz (default), {len(clocks)} /clock received, "
                f"{s1 - s0:.1f} s sim in {w1 - w0:.2f} s wall")
        return (s1 - s0) / (w1 - w0), sim.world.t / (w_end - w_start), note
    finally:
        sp.close()


def bench_dynamics_sim(config: Path, domain: int, repeats: int) -> None:
    by_clock: list[float] = []
    by_run: list[float] = []
    for k in range(repeats):
        a, b, note = _dynamics_sim_once(config, domain)
        if k == 0 or not np.isfinite(a):
            print(f"   dynamics_sim run {k}: {note}")
        if np.isfinite(a):
            by_clock.append(a)
            by_run.append(b)
    median_line("dynamics_sim node, rtf 1000 (/clock)", by_clock, GOAL_RTF, "x", True)
    median_line("dynamics_sim node, rtf 1000 (start->finish)", by_run, GOAL_RTF, "x", True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "paper_table1.yaml")
    ap.add_argument("--repeats", type=int, default=12, help="replans timed in (a)")
    ap.add_argument("--sim-repeats", type=int, default=3, help="runs in (b)")
    ap.add_argument("--domain", type=int, default=185)
    ap.add_argument("--skip", default="", help="letters of sections to skip, e.g. 'b'")
    ap.add_argument("--verbose", action="store_true", help="print every timed estimate in (a)")
    ap.add_argument("--start", type=float, default=None,
                    help="(a): sim time of the first estimate [s] (default: when estimates are "
                    "searched and planned, capture.search_ahead / planner.plan_ahead before t0)")
    ap.add_argument("--end", type=float, default=None,
                    help="(a): no estimate after this sim time [s] (default t0 - 1 s)")
    a = ap.parse_args()
    config = a.config.resolve()
    if "a" not in a.skip:
        bench_latency(config, a.domain, a.repeats, a.verbose, a.start, a.end)
    if "b" not in a.skip:
        bench_world(config, a.sim_repeats)
        bench_dynamics_sim(config, a.domain, a.sim_repeats)
    print("(c) recorder, JointState at 1 kHz: see bench/bench_recorder.py "
          "(.venv/bin/python bench/bench_recorder.py; README's table: 5000/5000, no loss); "
          "not repeated here")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
