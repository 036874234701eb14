"""planner: the minimum-reaction-torque capture trajectory (paper Sec. 4-5) as a ROS 2 node.

Inputs: ``/capture/prediction`` (header.stamp = t_f, pose = grasp point), ``/joint_states`` and
``/base/odom`` (the robot's state for the initial boundary).  Output: ``/planner/trajectory``
(``header.stamp`` = start time t0; points with time_from_start, positions, velocities,
accelerations and efforts = the planned torques tau*).

The solve runs in a planning process of its own (``core.planning_process.PlannerProcess``: the
OCP and its sample workers are built once, at start-up; a process that dies is restarted and the
request re-planned, or answered with a hold), driven from a worker thread, so the node stays
responsive and planning does not compete with the node's threads for the GIL.  Latency is accounted for: the
plan starts at ``max(t0, now + latency)`` in sim time, where t0 = ``sim.observation_time`` is the
paper's t0 and the latency allowance is the larger of ``planner.start_delay`` and 1.5x the last
measured planning time (sim time); a plan that would be published after its own start is solved
again with a later start.  The simulator holds the arm until the start.  Replans when the
prediction moves by more than ``planner.replan_tolerance`` before the plan has started; once it
has started the plan is committed.  When no feasible plan exists it publishes a one-point hold
trajectory (the arm keeps its position) and an ERROR status with the reason.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from capture_msgs_py import (
    TOPICS,
    all_finite,
    diagnostics,
    joint_state_from_msg,
    odometry_from_msg,
    quaternion_norm_ok,
    quaternion_to_yaw,
    time_to_seconds,
    trajectory_to_msg,
)
from capture_msgs_py.frames import GRASP_POINT, WORLD
from capture_msgs_py.topics import BASE_ODOM, CAPTURE_PREDICTION, JOINT_STATES, PLANNER_TRAJECTORY
from capture_planner.core.dynamics import dynamics_from_scenario
from capture_planner.core.plan import Plan
from capture_planner.core.planning import PlanRequest
from capture_planner.core.planning_process import (
    PlannerProcess,
    PlannerProcessStatus,
    PlannerUnavailable,
    PlanningError,
)
from capture_planner.nodes.common import (
    DiagnosticsPublisher,
    create_topic_publisher,
    load_node_scenario,
    msg_topic,
    node_time_policy,
    report_stamp,
    spin_node,
)
from capture_planner.viz.publishers import PlanScenePublisher

#: A prediction that moves its capture time by more than this counts as new [s].
TF_TOLERANCE = 0.02
#: Shortest approach the planner accepts [s].
MIN_HORIZON = 0.5


@dataclass
class _Prediction:
    t_f: float
    grasp_position: np.ndarray
    grasp_velocity: np.ndarray


class Planner(Node):
    """The planner node (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner", **kwargs)
        self.diag = DiagnosticsPublisher(self, "planner")
        self.scenario = load_node_scenario(self, self.diag)
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner-solve")
        self._job: Future | None = None
        self._pending: _Prediction | None = None
        self.plans_published = 0
        self._planned_for: _Prediction | None = None
        self.published: list[Any] = []  # (start, end) of published plans, for tests
        self.last_result: Plan | None = None
        self._joints: tuple[float, np.ndarray, np.ndarray] | None = None
        self._base_pose: np.ndarray | None = None
        self._committed_start: float | None = None
        self._latency = 0.0
        self.planner: PlannerProcess | None = None
        self._starting: PlannerProcess | None = None
        self.time_policy = node_time_policy(self.scenario)
        if self.scenario is None:
            return
        s = self.scenario
        self.t0 = float(s["sim.observation_time"])
        self.dyn = dynamics_from_scenario(s)
        self.joint_names = self.dyn.model.joint_names
        self.pub = create_topic_publisher(self, PLANNER_TRAJECTORY)
        self.scene = PlanScenePublisher(self, s, self.dyn.model.planar)  # predicted pose, path
        for topic, cb in ((CAPTURE_PREDICTION, self._on_prediction), (JOINT_STATES, self._on_joints),
                          (BASE_ODOM, self._on_base)):
            spec = TOPICS[topic]
            self.create_subscription(spec.msg_type, spec.name, cb, spec.qos)
        self.diag.publish(diagnostics.WARN, "building the optimal control problem")
        # Build (and warm up) the solver off the executor so start-up stays responsive.
        self._ready = self._pool.submit(self._build)

    def _build(self) -> None:
        assert self.scenario is not None
        t = time.perf_counter()
        # Kept apart until ready: close() can stop a start in progress (Ctrl-C during start-up).
        self._starting = PlannerProcess(self.scenario, on_status=self._on_planner_status,
                                        start=False)
        self._starting.start()
        self.planner, self._starting = self._starting, None
        self.diag.publish(diagnostics.OK, "ready, waiting for a capture prediction",
                          build_time_s=time.perf_counter() - t)

    def _on_planner_status(self, status: PlannerProcessStatus, detail: str) -> None:
        """The supervised planning process changed state: say so on /diagnostics."""
        restarts = self.planner.restarts if self.planner is not None else 0
        if status is PlannerProcessStatus.RESTARTING:
            self.get_logger().warning(f"planning process: {detail}")
            self.diag.publish(diagnostics.WARN, f"planning process restarting: {detail}",
                              planner_process=status.value, restarts=restarts)
        elif status is PlannerProcessStatus.FAILED:
            self.get_logger().error(f"planning process: {detail}")
            self.diag.publish(diagnostics.ERROR, f"planning process failed: {detail}",
                              planner_process=status.value, restarts=restarts)
        elif status is PlannerProcessStatus.READY and self.planner is not None:
            self.diag.publish(diagnostics.OK, "planning process restarted (a request in "
                              "flight is planned again)", planner_process=status.value,
                              restarts=restarts + 1)

    def close(self) -> None:
        for process in (self.planner, self._starting):
            if process is not None:
                process.on_status = None
                process.close()
        self._pool.shutdown(wait=False, cancel_futures=True)

    # -- inputs ---------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joints(self, msg: JointState) -> None:
        """The robot's joint state for the initial boundary: exactly one finite position per joint
        inside the joint limits (velocities: none or one per joint), time never going back."""
        data = joint_state_from_msg(msg)
        if not self._stamp_ok(JOINT_STATES, data.stamp):
            return
        n = len(self.joint_names)
        if list(data.names) != list(self.joint_names):
            self.diag.publish(diagnostics.ERROR, f"joint_states: expected joints {self.joint_names}")
            return
        pos = np.asarray(data.positions if data.positions is not None else [], float).ravel()
        vel = np.asarray(data.velocities if data.velocities is not None else [], float).ravel()
        if pos.size != n or vel.size not in (0, n):
            self.diag.publish(diagnostics.ERROR, f"joint_states: {pos.size} positions and "
                              f"{vel.size} velocities for {n} joints; ignored")
            return
        vel = np.zeros(n) if vel.size == 0 else vel
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self.diag.publish(diagnostics.ERROR, "joint_states: NaN or inf ignored")
            return
        m = self.dyn.model
        if np.any(pos < m.lower - 1e-6) or np.any(pos > m.upper + 1e-6):
            self.diag.publish(diagnostics.ERROR, f"joint_states: positions {pos.tolist()} outside "
                              "the joint limits; ignored")
            return
        start = False
        with self._lock:
            if self._joints is not None and data.stamp < self._joints[0]:
                self.diag.publish(diagnostics.ERROR, "joint_states: time went backwards; ignored")
                return
            first = self._joints is None
            self._joints = (data.stamp, pos, vel)
            # A prediction that came before any joint state waits for this one.
            if first and self._pending is not None and (self._job is None or self._job.done()):
                self._job = self._pool.submit(self._solve_loop)
                start = True
        if start:
            self.diag.publish(diagnostics.OK, "joint state received: planning the waiting request")

    def _on_base(self, msg: Odometry) -> None:
        if not all_finite(msg):
            self.diag.publish(diagnostics.ERROR, "base/odom: invalid pose ignored (NaN/inf)")
            return
        if not quaternion_norm_ok(msg.pose.pose.orientation):
            self.diag.publish(diagnostics.ERROR, "base/odom: invalid pose ignored (not a unit "
                              "quaternion)")
            return
        od = odometry_from_msg(msg)
        if not self._stamp_ok(BASE_ODOM, od.stamp):
            return
        q = np.asarray(od.quaternion, float)
        pose = np.r_[od.position[:2], quaternion_to_yaw(q)] if self.dyn.model.planar \
            else np.r_[od.position, q]
        with self._lock:
            self._base_pose = pose

    def _on_prediction(self, msg: Odometry) -> None:
        if not all_finite(msg):  # before any arithmetic on it
            self.diag.publish(diagnostics.ERROR, "capture prediction with NaN/inf ignored")
            return
        t_f = time_to_seconds(msg.header.stamp)
        if msg.header.frame_id != WORLD or msg.child_frame_id not in (GRASP_POINT, ""):
            self.diag.publish(diagnostics.ERROR, f"bad input: capture prediction in frame "
                              f"'{msg.header.frame_id[:40]}' -> '{msg.child_frame_id[:40]}', "
                              f"expected '{WORLD}' -> '{GRASP_POINT}'; ignored", topic=msg_topic(
                                  CAPTURE_PREDICTION), input_error="wrong_frame")
            return
        # The stamp is the capture time t_f: at most capture.horizon after max(now, t0).
        now = self._now()
        ahead = max(self.t0 - now, 0.0) + float(self.scenario["capture.horizon"]) + \
            self.time_policy.max_future
        if not self._stamp_ok(CAPTURE_PREDICTION, t_f, max_future=ahead):
            return
        if not quaternion_norm_ok(msg.pose.pose.orientation):
            self.diag.publish(diagnostics.ERROR, "capture prediction: grasp orientation is not a "
                              "unit quaternion; ignored")
            return
        od = odometry_from_msg(msg, twist_in_world=True)
        r, v = np.asarray(od.position, float), np.asarray(od.linear, float)
        pred = _Prediction(t_f, r, v)
        with self._lock:
            if self._committed_start is not None and self._now() >= self._committed_start:
                self.diag.publish(diagnostics.OK, "plan committed: prediction ignored",
                                  prediction_t_f=t_f)
                return
            if self._planned_for is not None and not self._moved(self._planned_for, pred):
                return
            self._pending = pred
            if self._job is None or self._job.done():
                self._job = self._pool.submit(self._solve_loop)

    def _stamp_ok(self, topic: str, stamp: float, **bounds: float) -> bool:
        """The time policy on one input (ERROR naming the topic when rejected)."""
        check = self.time_policy.check(msg_topic(topic), stamp, self._now(), **bounds)
        if not check.ok:
            report_stamp(self.diag, check)
        return check.ok

    def _moved(self, a: _Prediction, b: _Prediction) -> bool:
        assert self.scenario is not None
        return abs(a.t_f - b.t_f) > TF_TOLERANCE or float(np.linalg.norm(
            a.grasp_position - b.grasp_position)) > self.scenario["planner.replan_tolerance"]

    # -- planning (worker thread) ---------------------------------------------------------------
    def _solve_loop(self) -> None:
        try:
            self._ready.result()
        except Exception as exc:
            self.diag.publish(diagnostics.ERROR, f"planner could not start: {exc}")
            return
        while True:
            with self._lock:
                if self._joints is None:  # keep the request; _on_joints restarts the loop
                    waiting = self._pending is not None
                    pred = None
                else:
                    waiting = False
                    pred, self._pending = self._pending, None
            if waiting:
                self.diag.publish(diagnostics.WARN, "waiting for /joint_states before planning")
            if pred is None:
                return
            try:
                self._solve(pred)
            except Exception as exc:
                self.get_logger().error(f"planning failed: {exc}")
                self.diag.publish(diagnostics.ERROR, f"planning failed: {type(exc).__name__}: {exc}")

    def _solve(self, pred: _Prediction) -> None:
        assert self.scenario is not None and self.planner is not None
        s = self.scenario
        for _attempt in range(3):
            with self._lock:
                joints, base = self._joints, self._base_pose
            assert joints is not None  # _solve_loop only calls with a joint state
            now = self._now()
            with self._lock:
                committed = self._committed_start is not None and now >= self._committed_start
            if committed:  # a request that waited while the plan started: the plan stands
                self.diag.publish(diagnostics.OK, "plan committed: late prediction ignored",
                                  prediction_t_f=pred.t_f)
                return
            latency = max(s["planner.start_delay"], 1.5 * self._latency)
            start = max(self.t0, now + latency)
            horizon = pred.t_f - start
            if horizon < MIN_HORIZON:
                self._fail(f"capture time {pred.t_f:.3f} s leaves {horizon:.3f} s after the "
                           f"earliest start {start:.3f} s (needs >= {MIN_HORIZON} s)", joints[1])
                return
            _, theta0, _ = joints
            request = PlanRequest(theta0=theta0, grasp_position=pred.grasp_position,
                                  horizon=horizon, base_pose0=base,
                                  grasp_velocity=pred.grasp_velocity)
            wall = time.perf_counter()
            restarts = self.planner.restarts
            try:
                result = self.planner.plan(request)  # a dead process is restarted, re-planned
            except PlannerUnavailable as exc:  # no planning process: hold, and say so
                self._fail(str(exc), theta0, planner_process=self.planner.status.value)
                return
            except (PlanningError, TimeoutError) as exc:
                self._fail(str(exc), theta0)
                return
            wall = time.perf_counter() - wall
            done = self._now()
            self.last_result = result
            if not result.ok:
                self._fail(result.summary.status, theta0, solve_time_s=wall)
                return
            # Latency of successful plans only (a failed solve may run to its iteration limit),
            # and not of one that waited for a restarted planning process (a one-off).
            if self.planner.restarts == restarts:
                self._latency = max(done - now, 0.0)
            # The plan must reach the simulator before its start: keep a quarter of the
            # allowance (at least 50 ms sim) as margin for delivery.
            if done >= start - max(0.05, 0.25 * latency):
                self.diag.publish(diagnostics.WARN, f"plan late by {done - start:.3f} s (sim); "
                                  "replanning with a later start", latency=self._latency)
                continue
            self._publish_plan(start, result, pred, wall)
            return
        self._fail("planning repeatedly slower than the latency allowance", joints[1])

    def _publish_plan(self, start: float, result: Plan, pred: _Prediction, wall: float) -> None:
        m = self.dyn.model
        tau = np.clip(result.tau, -m.effort, m.effort)
        theta = np.clip(result.theta, m.lower, m.upper)
        if not all(np.all(np.isfinite(a)) for a in (theta, result.theta_dot, result.theta_ddot, tau)):
            self._fail("planner returned non-finite values", self._joints[1] if self._joints else None)
            return
        msg = trajectory_to_msg(self.joint_names, start, result.t, theta, result.theta_dot,
                                result.theta_ddot, tau)
        self.pub.publish(msg)
        self.scene.plan(start, result)
        with self._lock:
            self._planned_for = pred
            self._committed_start = start
            self.published.append((start, start + float(result.t[-1])))
        self.plans_published += 1
        sm = result.summary
        self.diag.publish(diagnostics.OK, "trajectory published", start=start,
                          t_f=start + float(result.t[-1]), cost=sm.cost,
                          max_base_attitude_change=sm.max_base_attitude_change,
                          solve_time_s=wall, samples=sm.samples, sampler=sm.sampler,
                          latency_sim_s=self._latency, plans=self.plans_published)

    def _fail(self, reason: str, theta: np.ndarray | None, **values: Any) -> None:
        """No feasible plan: hold the arm where it is and report ERROR."""
        if theta is not None:
            m = self.dyn.model
            theta = np.clip(np.asarray(theta, float), m.lower, m.upper)
            hold = trajectory_to_msg(self.joint_names, self._now(), [0.0], theta[None, :],
                                     np.zeros((1, len(theta))), np.zeros((1, len(theta))),
                                     np.zeros((1, len(theta))))
            self.pub.publish(hold)
        self.get_logger().error(f"no feasible plan: {reason}")
        self.diag.publish(diagnostics.ERROR, f"no feasible plan: {reason}", **values)


def main(args: list[str] | None = None) -> None:
    spin_node(Planner, args)


if __name__ == "__main__":
    main()
