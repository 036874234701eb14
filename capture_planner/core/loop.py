"""The closed loop without ROS: world, sensor, estimator, capture-time search, supervisor and planner
stepped in sim time in one thread, as fast as the machine allows.

The same pieces as the node suite (``core.world.CaptureWorld`` as ``dynamics_sim``, the EKF of
``core.estimator`` as ``target_estimator``, ``core.supervisor.PredictionGate`` +
``core.capture.find_capture_time`` as ``capture_time``, ``core.supervisor.Supervisor`` +
``core.planning.CapturePlanner`` as ``planner``) with the same timing: the sensor measures at
``sim.sensor_rate`` after each control period exactly as the simulator node does (so the same seed
gives the same measurements), the estimate goes to the search at ``estimator.publish_rate``, and a
plan request is answered ``sim.planning_latency`` (a replan ``sim.replan_latency``) of sim time
later: planning latency is modelled, not measured, so a run is deterministic for its seed.

``HeadlessRunner`` builds the planner once and runs many seeds (a campaign worker);
``run_headless`` is one runner for one run.  A ``RunObserver`` passed to ``run`` sees the run's
core states with their sim stamps as the loop produces them (what the node suite publishes at
that instant); ``capture_planner.headless_bag`` records them as a bag.  Observing never changes
a run: observers only read.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from .capture import CapturePrediction, CaptureSettings, find_capture_time
from .config import Scenario
from .dynamics import FreeFloatingDynamics, dynamics_from_scenario
from .estimator import EstimatorSettings, TargetEstimate, TargetEstimator, quat_exp
from .numeric import FastFunction
from .plan import Plan
from .planning import CapturePlanner
from .rotations import quat_to_rot
from .supervisor import (
    BaseState,
    Hold,
    HoldReason,
    JointState,
    Phase,
    PlanOutcome,
    PlanResult,
    Prediction,
    PredictionGate,
    PublishPrediction,
    PublishTrajectory,
    RequestPlan,
    Status,
    Supervisor,
)
from .target import TargetProperties, TargetState, grasp_kinematics, predict, quat_multiply
from .world import CaptureWorld, JointTrajectoryCommand, TrajectoryError


class RunStatus(StrEnum):
    """Outcome of one closed-loop run."""

    CAPTURED = "captured"        # tip within sim.capture_tolerance of the grasp point at t_f
    MISSED = "missed"            # t_f reached, tip farther than the tolerance
    TIMEOUT = "timeout"          # sim.timeout after t0 without reaching a capture time
    PLAN_FAILED = "plan_failed"  # no feasible plan: the arm held until the timeout
    ERROR = "error"              # the run could not be carried out (bad input, divergence)


@dataclass(frozen=True)
class RunResult:
    """One run: outcome, capture metrics (miss [m], relative speed [m/s], cos beta, t_f [s sim]),
    max base attitude change [rad], peak joint torque [N m], replans during the approach, median
    planning latency [s, sim], wall time [s]; ``grasp_sigma`` [m] is the estimator's own RMS
    uncertainty of the grasp point at t_f when the last plan was requested (what the sensing
    allows), ``reason`` says why a run did not capture."""

    seed: int
    captured: bool
    status: str
    miss_distance: float
    relative_speed: float
    cos_beta: float
    t_f: float
    max_base_attitude_change: float
    peak_torque: float
    replans: int
    plan_latency_s: float
    wall_s: float
    grasp_sigma: float = math.nan
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (NaN/inf as None)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[f.name] = v
        return out


class Component(StrEnum):
    """The part of the loop a status comes from (each is one node of the ROS suite)."""

    ESTIMATOR = "estimator"        # target_estimator
    CAPTURE_TIME = "capture_time"  # capture_time (PredictionGate + find_capture_time)
    PLANNER = "planner"            # planner (Supervisor + CapturePlanner)
    WORLD = "world"                # dynamics_sim (CaptureWorld)


class RunObserver:
    """Watches one headless run (``HeadlessRunner.run(..., observer=...)``).

    Each method receives core states stamped in sim time ``t`` [s] at the instant the loop
    produces them; the defaults do nothing, so an observer overrides what it needs.  Observers
    must only read what they are given (the world above all): a run's numbers are the same with
    and without one.  An exception raised here ends the run (it is not a result of the run)."""

    def on_start(self, world: CaptureWorld, nominal: Scenario, seed: int,
                 replan: bool | None) -> None:
        """Before the first step; ``world`` at t = 0, ``nominal`` the scenario the loop plans
        with (the world may differ: model mismatch)."""

    def on_step(self, world: CaptureWorld) -> None:
        """After every control period (``world.t`` is the new time)."""

    def on_measurement(self, t: float, position: np.ndarray, orientation: np.ndarray,
                       covariance: np.ndarray) -> None:
        """A target pose measurement (world, m; quaternion [x, y, z, w]; 6x6 covariance)."""

    def on_estimate(self, t: float, estimate: TargetEstimate) -> None:
        """The target estimate handed to the capture-time search (at ``estimator.publish_rate``)."""

    def on_prediction(self, t: float, prediction: CapturePrediction) -> None:
        """A capture prediction the gate publishes (new, moved or refined)."""

    def on_trajectory(self, t: float, trajectory: JointTrajectoryCommand, plan: Plan | None,
                      rejected: str | None) -> None:
        """A trajectory the supervisor publishes, the plan it came from, and why the world
        rejected it (None: accepted)."""

    def on_hold(self, t: float, hold: Hold) -> None:
        """The supervisor holds the arm (no feasible plan)."""

    def on_status(self, t: float, component: Component, status: Status, *,
                  phase: Phase | None = None, hold_reason: HoldReason | None = None,
                  prediction: CapturePrediction | None = None) -> None:
        """A status of ``component``; the planner's with the supervisor's phase (and hold
        reason), the capture-time search's with the prediction it is about."""

    def on_finish(self, result: RunResult, world: CaptureWorld | None,
                  error: Exception | None = None) -> None:
        """The run's result (``world`` None when it could not be built; ``error`` what ended a
        run with status ERROR)."""


#: Scenario keys the planner compiles in (or reads at build): a change rebuilds it.
PLANNER_MODEL_PREFIXES = ("scenario.", "base.")
PLANNER_MODEL_KEYS = ("planner.intervals", "planner.tolerance", "planner.max_iterations",
                      "planner.samples", "planner.sampler", "planner.seed", "planner.sigma_initial",
                      "planner.sigma_final", "planner.workers")


def _model_key(s: Scenario) -> tuple:
    items = [(k, repr(v)) for k, v in s.values.items()
             if k.startswith(PLANNER_MODEL_PREFIXES) or k in PLANNER_MODEL_KEYS]
    return (str(s.source), tuple(items))


def grasp_sigma(estimate: TargetEstimate, props: TargetProperties, t_f: float) -> float:
    """RMS uncertainty [m] (sqrt of the covariance trace) of the grasp point at ``t_f`` [s] from
    the estimate's 12x12 error covariance (dp, dv world; dtheta, dw body), propagated through the
    torque-free motion (Eq. 7, 9) by central differences."""
    s = estimate.state
    dt = t_f - estimate.stamp

    def grasp(x: TargetState) -> np.ndarray:
        at = predict(x, props, dt) if dt > 0 else x
        r, _ = grasp_kinematics(at.position[None], at.orientation[None], at.velocity[None],
                                at.angular_velocity[None], props.grasp_point)
        return np.asarray(r[0], float)

    def perturbed(i: int, h: float) -> TargetState:
        e = np.zeros(12)
        e[i] = h
        return TargetState(s.position + e[0:3], quat_multiply(s.orientation, quat_exp(e[6:9])),
                           s.velocity + e[3:6], s.angular_velocity + e[9:12])

    cov = np.asarray(estimate.covariance, float)
    jac = np.zeros((3, 12))
    for i in range(12):
        h = max(1e-6, 1e-3 * math.sqrt(max(cov[i, i], 0.0)))
        jac[:, i] = (grasp(perturbed(i, h)) - grasp(perturbed(i, -h))) / (2 * h)
    return float(math.sqrt(max(np.trace(jac @ cov @ jac.T), 0.0)))


class HeadlessRunner:
    """Builds the planner once (cached per model); ``run`` is then one closed loop per call.

    ``workers`` overrides ``planner.workers`` (default 1: sample solves in this process, one core).
    """

    def __init__(self, scenario: Scenario, *, workers: int | None = 1) -> None:
        self.scenario = scenario
        self.workers = workers
        self._planners: dict[tuple, CapturePlanner] = {}
        self._dynamics: dict[tuple, FreeFloatingDynamics] = {}
        self.events: list[tuple[float, str, str]] = []  # (sim time, status code, message) of the last run
        self._planner_for(scenario)

    # -------------------------------------------------------------------------- caches
    def _planner_scenario(self, s: Scenario) -> Scenario:
        if self.workers is None:
            return s
        return s.with_overrides(**{"planner.workers": int(self.workers)})

    def _planner_for(self, s: Scenario) -> CapturePlanner:
        ps = self._planner_scenario(s)
        key = _model_key(ps)
        if key not in self._planners:
            self._planners[key] = CapturePlanner(ps, self._dynamics_for(ps))
        planner = self._planners[key]
        planner._previous = None  # no warm start from another run: runs are independent
        return planner

    def _dynamics_for(self, s: Scenario) -> FreeFloatingDynamics:
        key = tuple((k, repr(v)) for k, v in s.values.items() if k.startswith(
            PLANNER_MODEL_PREFIXES)) + (str(s.source),)
        if key not in self._dynamics:
            self._dynamics[key] = dynamics_from_scenario(s)
        return self._dynamics[key]

    def close(self) -> None:
        """Stop the planners' worker processes."""
        for p in self._planners.values():
            p.close()
        self._planners.clear()

    def __enter__(self) -> HeadlessRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------- run
    def run(self, seed: int, *, scenario: Scenario | None = None,
            truth_overrides: Mapping[str, Any] | None = None, replan: bool | None = None,
            observer: RunObserver | None = None) -> RunResult:
        """One closed-loop run with sensor-noise seed ``seed``; ``scenario`` (default: the
        runner's), ``truth_overrides`` (scenario keys applied to the simulated world only),
        ``replan`` (default ``planner.replan``), ``observer`` (sees the run as it goes, e.g.
        ``capture_planner.headless_bag.HeadlessBagRecorder``).  Never raises for a bad run: the
        status says (an observer's own exception does end it)."""
        wall = time.perf_counter()
        nominal = scenario or self.scenario
        obs = observer if observer is not None else RunObserver()
        self._world = None
        error: Exception | None = None
        try:
            truth = nominal.with_overrides(**dict(truth_overrides)) if truth_overrides \
                else nominal
            result = self._run(int(seed), nominal, truth, replan, wall, obs)
        except (ValueError, FloatingPointError, TrajectoryError) as exc:
            error = exc
            result = RunResult(int(seed), False, RunStatus.ERROR.value, math.nan, math.nan,
                               math.nan, math.nan, math.nan, math.nan, 0, math.nan,
                               time.perf_counter() - wall, reason=f"{type(exc).__name__}: {exc}")
        obs.on_finish(result, self._world, error)
        return result

    def _run(self, seed: int, nominal: Scenario, truth: Scenario, replan: bool | None,
             wall: float, obs: RunObserver) -> RunResult:
        planner = self._planner_for(nominal)
        dyn = planner.dyn
        world = CaptureWorld(truth, self._dynamics_for(truth), rng_seed=seed)
        self._world = world
        model = dyn.model
        props = TargetProperties.from_scenario(nominal)
        estimator = TargetEstimator(props, EstimatorSettings.from_scenario(nominal))
        gate = PredictionGate(nominal)
        sup = Supervisor(nominal, model.lower, model.upper, model.effort, replan=replan)
        search_settings = CaptureSettings.from_scenario(nominal)
        reach_mode = str(nominal["capture.reachability"])
        reach_window = float(nominal["capture.reach_window"])
        com_of = FastFunction(dyn.f_com)
        latency_first = float(truth["sim.planning_latency"])
        latency_replan = float(truth["sim.replan_latency"])
        meas_period = 1.0 / float(truth["sim.sensor_rate"])
        rate = float(nominal["estimator.publish_rate"])
        est_period = 1.0 / rate if rate > 0 else 0.0
        t_end = world.t0 + float(truth["sim.timeout"])
        self.events = []
        answers: list[tuple[float, PlanResult]] = []
        reach_cache: dict[tuple, Any] = {}
        next_meas = 0.0
        last_est: float | None = None
        latest_estimate: TargetEstimate | None = None
        planned_estimate: tuple[TargetEstimate, float] | None = None
        last_plan: Plan | None = None
        reason = ""

        def report(component: Component, st: Status,
                   prediction: CapturePrediction | None = None) -> None:
            self.events.append((world.t, st.code.value, st.message))
            if component is Component.PLANNER:
                obs.on_status(world.t, component, st, phase=sup.phase,
                              hold_reason=sup.hold_reason)
            else:
                obs.on_status(world.t, component, st, prediction=prediction)

        def reachable(q: np.ndarray, margin: float) -> Any:
            from .kinematics import reachable_predicate

            key = (margin, tuple(np.round(q, 4)))
            if key not in reach_cache:
                reach_cache.clear() if len(reach_cache) > 8 else None
                reach_cache[key] = reachable_predicate(dyn, q, margin)
            return reach_cache[key]

        def search(est: TargetEstimate, window: Any, q: np.ndarray) -> Any:
            settings = dataclasses.replace(search_settings, lead_time=window.lead,
                                           horizon=window.horizon)
            state = predict(est.state, props, window.t_ref - est.stamp) \
                if window.t_ref > est.stamp else est.state
            com = np.asarray(com_of(q)[0], float).ravel()
            committed = gate.committed(world.t)
            margin = search_settings.reach_margin
            use = reach_mode == "search" and not committed
            pred = find_capture_time(state, props, settings, com, t_now=window.t_ref,
                                     reachable=reachable(q, margin) if use else None)
            if reach_mode == "check" and pred.ok and not committed:
                point = np.asarray(pred.grasp_position, float).reshape(1, 3)
                if not bool(reachable(q, 0.0)(point)[0]):
                    # Out of reach: search with the workspace predicate, first only within
                    # capture.reach_window of the free optimum (an estimate error of a few mm
                    # moves the optimum little), then over the whole window.
                    near = dataclasses.replace(
                        settings, lead_time=max(window.lead, pred.t_f - window.t_ref - reach_window),
                        horizon=min(window.horizon, pred.t_f - window.t_ref + reach_window))
                    pred_near = find_capture_time(state, props, near, com, t_now=window.t_ref,
                                                  reachable=reachable(q, margin)) \
                        if near.horizon > near.lead_time else None
                    pred = pred_near if pred_near is not None and pred_near.ok else \
                        find_capture_time(state, props, settings, com, t_now=window.t_ref,
                                          reachable=reachable(q, margin))
            return pred

        def handle(actions: list[Any], component: Component = Component.PLANNER,
                   searched: CapturePrediction | None = None) -> None:
            nonlocal planned_estimate, last_plan
            queue = [(component, a) for a in actions]
            while queue:
                source, a = queue.pop(0)
                now = world.t
                if isinstance(a, Status):
                    report(source, a, searched if source is Component.CAPTURE_TIME else None)
                elif isinstance(a, PublishPrediction):
                    p = a.prediction
                    obs.on_prediction(now, p)
                    stamp = latest_estimate.stamp if latest_estimate is not None else now
                    answer = sup.on_prediction(now, Prediction(
                        stamp, float(p.t_f), np.asarray(p.grasp_position, float),
                        np.asarray(p.grasp_velocity, float),
                        np.asarray(p.target_orientation, float), float(p.cos_beta),
                        quat_to_rot(np.asarray(p.target_orientation, float))
                        @ np.asarray(p.target_angular_velocity, float)))  # body -> world
                    queue += [(Component.PLANNER, b) for b in answer]
                elif isinstance(a, RequestPlan):
                    if latest_estimate is not None:
                        planned_estimate = (latest_estimate, a.t_f)
                    try:
                        plan = planner.plan(a.request)
                        res = PlanResult(a.request_id, PlanOutcome.OK if plan.ok
                                         else PlanOutcome.FAILED, plan)
                    except Exception as exc:  # the planner must not end the run
                        res = PlanResult(a.request_id, PlanOutcome.ERROR, None,
                                         f"{type(exc).__name__}: {exc}")
                    answers.append((now + (latency_replan if a.replan else latency_first), res))
                elif isinstance(a, PublishTrajectory):
                    rejected = None
                    try:
                        world.command(a.trajectory)
                        gate.on_trajectory(now, a.trajectory.start, len(a.trajectory.times))
                    except TrajectoryError as exc:
                        rejected = str(exc)
                        self.events.append((now, "trajectory_rejected", rejected))
                    obs.on_trajectory(now, a.trajectory, last_plan, rejected)
                elif isinstance(a, Hold):
                    obs.on_hold(now, a)
                    k = len(a.positions)
                    world.command(JointTrajectoryCommand(now, np.zeros(1), a.positions[None, :],
                                                         np.zeros((1, k)), np.zeros((1, k))))
                    gate.on_trajectory(now, now, 1)

        nbq = model.base_nq
        obs.on_start(world, nominal, seed, replan)
        while world.t < t_end and world.outcome is None:
            world.step()
            now = world.t
            obs.on_step(world)
            if now >= next_meas - 1e-9:
                measurement = world.measure_target()  # None: lost (sensor.dropout)
                if measurement is not None:
                    obs.on_measurement(now, *measurement)
                    estimator.update(now, *measurement)
                next_meas += meas_period
                est = estimator.estimate()
                if est is not None and (last_est is None or est.stamp - last_est >= est_period
                                        - 1e-9):
                    last_est = est.stamp
                    latest_estimate = est
                    obs.on_estimate(now, est)
                    decision = gate.on_estimate(now, est.stamp, float(np.max(est.position_std)),
                                                float(np.max(est.angular_velocity_std)))
                    if isinstance(decision, Status):
                        report(Component.CAPTURE_TIME, decision)
                    elif decision is not None:
                        pred = search(est, decision, world.q.copy())
                        handle(gate.on_search_result(now, pred), Component.CAPTURE_TIME, pred)
            handle(sup.on_joint_state(now, JointState(now, world.theta.copy(),
                                                      world.dtheta.copy())))
            handle(sup.on_base_state(now, BaseState(now, world.q[:nbq].copy())))
            while answers and answers[0][0] <= now + 1e-12:
                _, res = answers.pop(0)
                if res.plan is not None:
                    last_plan = res.plan
                handle(sup.on_plan_result(now, res))
            handle(sup.tick(now))
            if sup.phase is Phase.TIMED_OUT:
                break

        o = world.outcome
        latency = statistics.median(sup.latencies) if sup.latencies else math.nan
        sigma = grasp_sigma(planned_estimate[0], props, planned_estimate[1]) \
            if planned_estimate else math.nan
        peak = float(np.max(world.log.peak_torque)) if world.log.peak_torque.size else math.nan
        if o is not None:
            status = RunStatus.CAPTURED if o.captured else RunStatus.MISSED
            if not o.captured:
                reason = f"missed by {o.miss_distance:.4f} m"
            return RunResult(seed, bool(o.captured), status.value, o.miss_distance,
                             o.relative_speed, o.cos_beta, o.time,
                             world.log.max_base_attitude_change, peak, sup.replans, latency,
                             time.perf_counter() - wall, sigma, reason)
        if sup.hold_reason is not None:
            status, reason = RunStatus.PLAN_FAILED, f"holding: {sup.hold_reason.value}"
        else:
            status, reason = RunStatus.TIMEOUT, f"no capture by {t_end:.3f} s"
        return RunResult(seed, False, status.value, math.nan, math.nan, math.nan, math.nan,
                         world.log.max_base_attitude_change, peak, sup.replans, latency,
                         time.perf_counter() - wall, sigma, reason)


def run_headless(scenario: Scenario, seed: int, **kw: Any) -> RunResult:
    """One runner, one run (``kw`` as ``HeadlessRunner.run``)."""
    with HeadlessRunner(scenario) as runner:
        return runner.run(seed, **kw)
