"""A long-lived capture planner: the OCP and its sample workers built once, warm-started replans.

What the planner node (and anything else that replans repeatedly) calls: ``CapturePlanner.plan``
turns the current boundary (joint angles and base pose at t0, grasp point and horizon t_f - t0)
into a ``plan.Plan`` — the nominal minimum-reaction-torque OCP (Sec. 5.2), and with
``planner.samples`` > 0 the expected trajectory over the uncertain boundaries (Sec. 4, Eq. 18-20)
— using ``sampling.build_plan``.  The nominal solve is warm started from the previous plan's
nominal when there is one (the prediction moves little between replans), with all IK branches as
the fallback.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import Scenario
from .dynamics import FreeFloatingDynamics, dynamics_from_scenario
from .ocp import CaptureOCP, OCPResult, ocp_from_scenario
from .plan import CaptureInfo, Plan
from .sampling import SampleSolver, build_plan


@dataclass(frozen=True)
class PlanRequest:
    """Boundary of one plan: joint angles at the start [rad], grasp point in world [m], horizon
    t_f - t_start [s], base pose at the start (planar [x, y, yaw]; free root
    [x, y, z, qx, qy, qz, qw] of base_link in world), grasp point velocity at t_f [m/s], cos(beta)
    of Eq. 8, measured joint rates at the start [rad/s] (None: zero; replanning starts from a
    moving arm), the target attitude at t_f [qx, qy, qz, qw] (world; used by the approach cone)
    and an override of ``planner.samples`` for this request (None: the scenario's)."""

    theta0: np.ndarray
    grasp_position: np.ndarray
    horizon: float
    base_pose0: np.ndarray | None = None
    grasp_velocity: np.ndarray | None = None
    cos_beta: float = math.nan
    theta_dot0: np.ndarray | None = None
    grasp_orientation: np.ndarray | None = None
    samples: int | None = None


class CapturePlanner:
    """Builds the OCP (and the sample worker processes) once; ``plan`` is then cheap to call."""

    def __init__(self, scenario: Scenario, dynamics: FreeFloatingDynamics | None = None) -> None:
        t_setup = time.perf_counter()
        self.scenario = scenario
        self.dyn = dynamics or dynamics_from_scenario(scenario)
        self.ocp: CaptureOCP = ocp_from_scenario(scenario, self.dyn)
        self.samples = int(scenario["planner.samples"])
        self.sampler = str(scenario["planner.sampler"])
        workers = int(scenario["planner.workers"]) if self.samples > 0 else 1
        self.solver = SampleSolver(self.ocp, workers)
        self._previous: OCPResult | None = None
        # Build both IPOPT instances (cold and warm-start options) now, not in the first replan.
        self.ocp._solver(False)
        self.ocp._solver(True)
        self.setup_time = time.perf_counter() - t_setup  # [s] one-time construction

    def close(self) -> None:
        """Stop the worker processes."""
        self.solver.close()

    def nominal(self, request: PlanRequest) -> OCPResult:
        """Nominal OCP: warm start from the previous nominal, else (or on failure) every IK branch."""
        pose0 = request.base_pose0
        rates = request.theta_dot0
        if self._previous is not None and self._previous.ok:
            warm = self.ocp.solve(request.theta0, request.grasp_position, request.horizon, pose0,
                                  rates, guess=self._previous)
            if warm.ok or (rates is not None and np.any(np.asarray(rates))):
                # From a moving arm (a replan during the approach) the previous plan is the right
                # guess; cold starts from rest on every IK branch only cost time.
                return warm
        best, _ = self.ocp.solve_branches(request.theta0, request.grasp_position, request.horizon,
                                          pose0, rates)
        return best

    def plan(self, request: PlanRequest) -> Plan:
        """The plan for one boundary (status in ``plan.summary.status``; never raises for an
        infeasible request)."""
        t_start = time.perf_counter()
        s = self.scenario
        r = np.asarray(request.grasp_position, float)
        v = np.zeros(3) if request.grasp_velocity is None else np.asarray(request.grasp_velocity)
        capture = CaptureInfo(t_f=float(request.horizon), grasp_position=r.tolist(),
                              grasp_velocity=v.tolist(), cos_beta=float(request.cos_beta))
        nominal = self.nominal(request)
        if nominal.ok:
            self._previous = nominal
        samples = self.samples if request.samples is None else int(request.samples)
        return build_plan(self.ocp, request.theta0, r, request.horizon, capture,
                          base_pose0=request.base_pose0, samples=samples,
                          sampler=self.sampler, seed=int(s["planner.seed"]),
                          sigma_initial=s["planner.sigma_initial"],
                          sigma_final=s["planner.sigma_final"], workers=self.solver.workers,
                          solver=self.solver, nominal=nominal,
                          theta_dot0=request.theta_dot0, setup_time=self.setup_time,
                          t_start=t_start)


def __getattr__(name: str) -> Any:
    """``PlannerProcess`` moved to ``planning_process`` (supervised); the old import still works."""
    if name == "PlannerProcess":
        from .planning_process import PlannerProcess

        return PlannerProcess
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
