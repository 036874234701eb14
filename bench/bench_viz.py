"""Visualisation benchmark (run by hand; prints medians and ratios to the goals, no assertions).

    .venv/bin/python bench/bench_viz.py [--config config/paper_table1.yaml] [--repeats 2]

(a) What the scene and the live view cost the closed loop: the suite's real-time factor (sim
    seconds per wall second over the run's /clock in the bag: message stamps against the
    recorder's receive times) in three variants, alternating: ``viz.scene_rate`` 0 and no live
    view (baseline), the scene alone, the scene with ``--live`` and a WebSocket client subscribed
    to every channel (what Foxglove does).  The simulator is unpaced (``sim.real_time_factor``
    1000; ``sim.max_duty`` as configured), so the factor is what the machine allows.
    Goal: each variant within 10 % of the baseline.
(a') What a scene would add to the simulator's stepping thread, in thread CPU time (robust to
    the load of other processes): one publishing tick (0.1 s sim of stepping plus its state
    messages built and serialized) against one scene (built, converted, serialized), during the
    approach.  The simulator builds the scene on a worker thread, so this work no longer adds to
    the stepping thread's busy time (which sets its rest, ``sim.max_duty``).
(b) The animation of the paper run (``capture-report --animate``: read the bag, build the
    frames, write the GIF/MP4), timed on the bag of a paced run (the configured factor).  Goal <= 30 s.

The machine is shared: figures scatter, compare medians.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from capture_planner.bag import BagReader
from capture_planner.core.config import load_scenario
from capture_planner.suite.run import run_suite

RTF_COST_GOAL = 0.10
ANIMATION_GOAL_S = 30.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def achieved_rtf(bag: Path) -> float:
    """Sim seconds per wall second over the bag's /clock (stamp vs receive time)."""
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    sim, wall = [], []
    for m in BagReader(bag).messages(topics=["/clock"]):
        c = deserialize_message(m.data, Clock).clock
        sim.append(c.sec + c.nanosec * 1e-9)
        wall.append(m.log_time_ns * 1e-9)
    return (sim[-1] - sim[0]) / (wall[-1] - wall[0])


class _Client:
    """A Foxglove WebSocket client on its own thread, subscribed to every advertised channel."""

    def __init__(self, port: int) -> None:
        self.port, self.received, self.stop = port, 0, threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()

    async def _run(self) -> None:
        import websockets

        while not self.stop.is_set():
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}",
                                              subprotocols=["foxglove.sdk.v1"], max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.2)
        else:
            return
        async with ws:
            next_id = 1
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op.get("op") == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.received += 1


def _client_main(port: int) -> None:
    """``--client PORT``: a subscribing client in a process of its own (a viewer does not share
    the suite's GIL); runs until stdin closes, then prints the number of messages received."""
    client = _Client(port)
    sys.stdin.read()
    client.stop.set()
    client.thread.join(5.0)
    print(client.received, flush=True)


def _suite_cpu() -> tuple[float, float]:
    """CPU seconds so far of this process (the suite) and of its live-view child process."""
    import psutil

    me = psutil.Process()
    t = me.cpu_times()
    live = 0.0
    for c in me.children(recursive=True):
        try:
            if "capture_planner.nodes.live_view" in " ".join(c.cmdline()):
                ct = c.cpu_times()
                live += ct.user + ct.system
        except psutil.Error:
            pass
    return t.user + t.system, live


def one_run(config: str, folder: Path, variant: str, domain: int, paced: bool
            ) -> tuple[float, Path, int, float, float, float]:
    """(real-time factor, bag, messages the client received, suite process CPU [ms per sim s],
    live-view process CPU [ms per sim s], the client process's CPU [ms per sim s of the run:
    a viewer on this machine competes for its two cores])."""
    import subprocess

    bag = folder / f"{variant}-{time.monotonic_ns()}.mcap"
    extra = [] if paced else ["-p", "sim.real_time_factor:=1000.0"]
    if variant == "baseline":
        extra += ["-p", "viz.scene_rate:=0.0"]
    live = variant == "scene+live"
    port = _free_port()
    client = subprocess.Popen([sys.executable, __file__, "--client", str(port)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) \
        if live else None
    # CPU while sim time runs (start-up excluded: it builds every node's model, the same in
    # every variant): from the first progress line (sim time 0) to the outcome's.
    marks: list[tuple[float, float, float]] = []  # (sim time, suite CPU, live-view CPU)

    def progress(line: str) -> None:
        sim_t = float(line.split("sim time")[1].split("s")[0])
        marks.append((sim_t, *_suite_cpu()))

    result = run_suite(config, bag, domain_id=domain, timeout=240.0, quiet=True,
                       extra_ros_args=extra, live=live, live_port=port, progress=progress)
    received, client_cpu = 0, 0.0
    if client is not None:
        import psutil

        try:
            ct = psutil.Process(client.pid).cpu_times()
            client_cpu = ct.user + ct.system
        except psutil.Error:
            pass
        out, _ = client.communicate("", timeout=20)
        received = int(out.strip() or 0)
    if result.error:
        print(f"  ({variant}: {result.error})")
    (s0, c0, l0), (s1, c1, l1) = marks[0], marks[-1]
    sim = max(s1 - s0, 1e-9)
    return (achieved_rtf(bag), bag, received, (c1 - c0) * 1e3 / sim, (l1 - l0) * 1e3 / sim,
            client_cpu * 1e3 / max(achieved_sim_span(bag), 1e-9))


def achieved_sim_span(bag: Path) -> float:
    """Sim seconds over the bag's /clock."""
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    last = 0.0
    for m in BagReader(bag).messages(topics=["/clock"]):
        c = deserialize_message(m.data, Clock).clock
        last = c.sec + c.nanosec * 1e-9
    return last


def scene_share_of_a_tick(config: str, ticks: int = 400) -> tuple[float, float]:
    """CPU time [ms, thread time] of one simulator publishing tick (0.1 s sim: the world's steps and
    its seven state messages built and serialized) and of one scene (built, converted, serialized;
    sent every ``10 / viz.scene_rate`` ticks), tracking the paper plan in the approach."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from capture_msgs_py import (
        clock_to_msg,
        joint_state_to_msg,
        odometry_to_msg,
        pose_stamped_to_msg,
        wrench_stamped_to_msg,
    )
    from capture_msgs_py.scene import SceneMessages
    from capture_planner.core.config import load_scenario
    from capture_planner.core.planning import CapturePlanner, PlanRequest
    from capture_planner.core.target import rot_to_quat
    from capture_planner.core.world import CaptureWorld, JointTrajectoryCommand
    from capture_planner.viz.scene import TruthScene

    s = load_scenario(config).with_overrides(**{"sim.observation_time": 0.0})
    world = CaptureWorld(s)
    planner = CapturePlanner(s)
    plan = planner.plan(PlanRequest(theta0=world.theta, grasp_position=np.array([2.22, 1.0, 0.0]),
                                    horizon=4.0))
    world.command(JointTrajectoryCommand(start=0.0, times=plan.t, positions=plan.theta,
                                         velocities=plan.theta_dot, efforts=plan.tau))
    scene = TruthScene(s, world.dyn)
    messages = SceneMessages()  # as the simulator's scene publisher converts
    steps = round(0.1 / world.dt)
    tick = scene_t = 0.0
    for _ in range(ticks):
        t0 = time.thread_time()
        for _ in range(steps):
            world.step()
        t, q, v = world.t, world.q, world.v
        msgs = [clock_to_msg(t), joint_state_to_msg(t, ["j1", "j2"], world.theta, world.dtheta,
                                                    world.tau),
                odometry_to_msg(t, "world", "base_link", np.r_[q[:2], 0.0], [0, 0, 0, 1.0],
                                np.r_[v[:2], 0.0], np.r_[0.0, 0.0, v[2]])]
        R_e, r_e, _, _ = world.end_effector()
        msgs += [pose_stamped_to_msg(t, "world", r_e, rot_to_quat(R_e)),
                 wrench_stamped_to_msg(t, "base_link", np.zeros(3), np.zeros(3)),
                 odometry_to_msg(t, "world", "target", world.target.position,
                                 world.target.orientation, np.zeros(3), np.zeros(3))]
        for m in msgs:
            serialize_message(m)
        t1 = time.thread_time()
        serialize_message(messages.build(scene.build(q[:3], world.theta, world.target.position,
                                                     world.target.orientation), t))
        t2 = time.thread_time()
        tick += t1 - t0
        scene_t += t2 - t1
        if world.t >= 4.0:  # keep the approach (the trail grows): restart the plan
            world = CaptureWorld(s)
            world.command(JointTrajectoryCommand(start=0.0, times=plan.t, positions=plan.theta,
                                                 velocities=plan.theta_dot, efforts=plan.tau))
            scene = TruthScene(s, world.dyn)
    return tick / ticks * 1e3, scene_t / ticks * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="config/paper_table1.yaml")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--domain", type=int, default=187)
    p.add_argument("--client", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.client is not None:
        _client_main(args.client)
        return
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    variants = ("baseline", "scene", "scene+live")
    rtf: dict[str, list[float]] = {v: [] for v in variants}
    cpu: dict[str, list[float]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print(f"(a) suite real-time factor, unpaced simulator, {args.repeats} run(s) per variant "
              "(alternating)")
        for r in range(args.repeats):
            for v in variants:
                f, _, received, suite_ms, live_ms, client_ms = one_run(
                    args.config, folder, v, args.domain, paced=False)
                rtf[v].append(f)
                cpu[v].append(suite_ms)
                extra = (f", client received {received} messages, live-view process "
                         f"{live_ms:.0f} ms CPU per sim s, client process {client_ms:.0f}"
                         ) if v == "scene+live" else ""
                print(f"  run {r + 1} {v:11s}: {f:6.2f}x, suite process {suite_ms:.0f} ms CPU per "
                      f"sim s{extra}  (load {os.getloadavg()[0]:.2f})")
        base = statistics.median(rtf["baseline"])
        base_cpu = statistics.median(cpu["baseline"])
        for v in variants:
            med = statistics.median(rtf[v])
            cost = 1.0 - med / base
            cpu_cost = statistics.median(cpu[v]) / base_cpu - 1.0
            print(f"  {v:11s}: median {med:6.2f}x, cost vs baseline {cost * 100:+5.1f} % "
                  f"(goal <= {RTF_COST_GOAL * 100:.0f} %: ratio {cost / RTF_COST_GOAL:+.2f}); "
                  f"suite process CPU per sim s {cpu_cost * 100:+5.1f} % (ratio "
                  f"{cpu_cost / RTF_COST_GOAL:+.2f})")
        tick_ms, scene_ms = scene_share_of_a_tick(args.config)
        rate = load_scenario(args.config)["viz.scene_rate"]
        per_tick = scene_ms * min(1.0, rate / 10.0)
        print(f"(a') simulator thread CPU per 0.1 s sim tick: {tick_ms:.2f} ms; one scene "
              f"{scene_ms:.2f} ms, at viz.scene_rate {rate:g} Hz {per_tick:.2f} ms per tick "
              f"(+{per_tick / tick_ms * 100:.0f} % of the stepping thread's work if it were built "
              f"there; it is built on a worker thread)")
        print("(b) animation of the paper run (paced, configured factor)")
        _, bag, *_ = one_run(args.config, folder, "scene", args.domain, paced=True)
        from capture_planner.viz.animate import animate_bag, load_animation

        times = []
        for _ in range(2):
            t = time.perf_counter()
            out = animate_bag(bag, folder / "capture.mp4")
            times.append(time.perf_counter() - t)
        n = len(load_animation(bag).frames)
        med = statistics.median(times)
        print(f"  {n} frames -> {out.suffix}: median {med:.1f} s (goal <= {ANIMATION_GOAL_S:.0f} s: "
              f"ratio {med / ANIMATION_GOAL_S:.2f})")


if __name__ == "__main__":
    main()
