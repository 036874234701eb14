"""Benchmark the recorder: JointState at 1 kHz for 5 s into a recorder process.

Reports per run: messages sent, received and written by the recorder, loss, recorder CPU (% of
one core, from /proc/<pid>/stat while publishing), achieved publish rate; then the medians.

    .venv/bin/python bench/bench_recorder.py [--runs 3] [--rate 1000] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

import capture_msgs_py as cm  # noqa: E402
from capture_msgs_py import diagnostics as diag  # noqa: E402
from capture_planner.bag import BagReader  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def wait_for(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def run_once(domain: int, rate_hz: float, seconds: float, bag: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([sys.executable, "-m", "capture_planner.nodes.recorder", "--bag",
                             str(bag), "--topics", cm.JOINT_STATES], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_publisher", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin_loop() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spin = threading.Thread(target=spin_loop, daemon=True)
    status: dict = {}

    def on_diag(msg) -> None:
        for name, st in diag.parse_array(msg).items():
            if name.endswith(": recorder"):
                status.update(st["values"])

    node.create_subscription(cm.topic_type(cm.DIAGNOSTICS), cm.DIAGNOSTICS, on_diag,
                             cm.topic_qos(cm.DIAGNOSTICS))
    pub = node.create_publisher(cm.topic_type(cm.JOINT_STATES), cm.JOINT_STATES,
                                cm.topic_qos(cm.JOINT_STATES))
    spin.start()
    try:
        if not wait_for(lambda: pub.get_subscription_count() > 0
                        and status.get(f"publishers{cm.JOINT_STATES}", 0) > 0, 30.0):
            raise RuntimeError("recorder did not match the publisher within 30 s")
        names = [f"joint_{i}" for i in range(7)]
        n = int(rate_hz * seconds)
        cpu0, t0 = cpu_seconds(proc.pid), time.perf_counter()
        for i in range(n):
            while (dt := t0 + i / rate_hz - time.perf_counter()) > 0:
                time.sleep(dt)
            pub.publish(cm.joint_state_to_msg(i / rate_hz, names, [0.001 * i] * 7, [0.1] * 7,
                                              [0.0] * 7))
        t1 = time.perf_counter()
        wait_for(lambda: status.get("messages_written", 0) >= n, 10.0)
        cpu1, t2 = cpu_seconds(proc.pid), time.perf_counter()
        received = status.get("messages_received", 0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        stop.set()
        spin.join(5)
        node.destroy_node()
        ex.shutdown(timeout_sec=2)
        rclpy.try_shutdown(context=ctx)
    written = BagReader(bag).message_counts.get(cm.JOINT_STATES, 0)
    return {"sent": n, "received": received, "written": written, "loss": n - written,
            "cpu_percent": 100.0 * (cpu1 - cpu0) / (t2 - t0),
            "publish_rate_hz": n / (t1 - t0), "bag_bytes": bag.stat().st_size}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--rate", type=float, default=1000.0, help="publish rate (Hz)")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--domain", type=int, default=int(os.environ.get("BENCH_DOMAIN_ID", 139)))
    args = p.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            r = run_once(args.domain, args.rate, args.seconds, Path(tmp) / f"bench_{k}.mcap")
            results.append(r)
            print(f"run {k}: " + ", ".join(f"{key}={val:.1f}" if isinstance(val, float)
                                          else f"{key}={val}" for key, val in r.items()))
    print("median: " + ", ".join(f"{key}={statistics.median(r[key] for r in results):.1f}"
                                 for key in results[0]))
    return 0 if all(r["loss"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
