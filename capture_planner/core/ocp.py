"""Minimum-reaction-torque optimal control of the free-floating arm (Sec. 4-5.2, Eq. 10-17).

Problem (Eq. 14, Sec. 5.2): over the fixed horizon [t0, t_f] minimise J = int tau_r^T tau_r dt, the
moment the arm applies to the base about the base COM (Eq. 13), subject to the free-floating
dynamics (Eq. 10), joint-angle and torque boxes, theta(t0) = theta_0 (from IK of r_e0 at the base
pose at t0), zero joint rates at both ends and the end-effector position r_e(t_f) = r_ef.

Transcription (measured alternatives and their costs: bench/bench_planner.py):

* The base attitude stays a coordinate: the final boundary is an end-effector *position*, and the
  base attitude at t_f is path dependent (non-holonomic), so it must be part of the state.
* The base translation is eliminated exactly with the fixed system COM: the translational block of
  M is M_tot * I, so with zero linear momentum v_t = -M_tr v_r / M_tot and
  M~ = M_rr - M_rt M_tr / M_tot, c~ = c_r - M_rt c_t / M_tot (derived from
  ``FreeFloatingDynamics.mass_matrix_expr`` / ``bias_expr`` by substitution, no new equations;
  ``bias_expr`` keeps the dH/dt dtheta term that Eq. 5 drops).  Eq. 11 writes the state as
  [theta; tau]; it is [theta; dtheta] (misprint).
* Per collocation knot (interval ends and midpoints) the variables are yaw, theta (collocated
  states), joint rates (collocated), base rate w and all accelerations (algebraic), and tau.
  Algebraic constraints: zero angular momentum L(q, v) = 0 and the implicit dynamics
  M~ [dw; ddtheta] + c~ = [0; tau].  States: separated Hermite-Simpson.
* Planar: tau_r about the base COM equals I0 * (base angular acceleration) (the base is a rigid body
  on which only the arm acts; checked against ``reaction_wrench_expr`` in the tests), so the cost
  is a linear function of a decision variable squared, integrated with Simpson's rule.
* Torques are declared piecewise linear between the knots (``tau_interpolation = "linear"``).

Speed (bench/bench_planner.py): the path constraints are built at yaw = 0 (rotation invariance,
checked numerically), the derivative functions IPOPT calls are CasADi's own after common-
subexpression elimination (Hessian 190 k -> 61 k SX instructions at N = 20), and warm starts use
Mehrotra's predictor-corrector with the adaptive barrier (9 iterations median instead of 14, and no
feasible sample lost to the warm-start iteration limit).

Globalisation (bench/bench_globalisation.py): the nominal solve starts once per IK branch and then
``via_starts`` times through mid-horizon via points towards the best branch's final joint angles
(different paths to the same final configuration: 2.85 against 2.57 N^2 m^2 s in one scenario);
20 of 20 random scenarios end within 1 % of the best of 10 random starts (19 of 20 without).

The boundary data, the initial base pose and the horizon are NLP *parameters*: one solver object
is built per (model, intervals) and reused for every boundary sample (warm started).
The free root joint (6-DOF base) has its own transcription: ``ocp_spatial.SpatialCaptureOCP``
(``ocp_from_scenario`` picks the one for the scenario).  Both share ``IpoptOCP``.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from .config import Scenario
from .dynamics import FreeFloatingDynamics
from .kinematics import ArmKinematics
from .layout import Layout
from .numeric import FastFunction


@dataclass(frozen=True)
class OCPSettings:
    """Transcription and solver settings (planner.* in the scenario)."""

    intervals: int = 40
    tolerance: float = 1e-8
    max_iterations: int = 300
    print_level: int = 0
    linear_solver: str = "mumps"
    warm_max_iterations: int = 30  # warm starts converge in <= 18 (300 samples); beyond: infeasible
    reach_attitude_margin: float = 0.02  # [rad] attitudes around the predicted one tried for reach
    via_starts: int = 2  # extra cold starts through mid-horizon via points (best branch)
    via_amplitude: float = 0.5  # [rad] joint offset of those via points
    reach_rotation: float = 0.5  # [rad] base rotation searched for the reach of a cold solve

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> OCPSettings:
        return cls(intervals=int(scenario["planner.intervals"]),
                   tolerance=float(scenario["planner.tolerance"]),
                   max_iterations=int(scenario["planner.max_iterations"]),
                   via_starts=int(scenario["planner.via_starts"]),
                   via_amplitude=float(scenario["planner.via_amplitude"]),
                   reach_rotation=float(scenario["planner.reach_rotation"]))


@dataclass
class OCPResult:
    """One OCP solution on the knot grid t (2N+1 knots: interval ends and midpoints), s from t0.

    ``q`` rows [x, y, yaw, theta...] (world, base_link origin = base COM; free root
    [x, y, z, qx, qy, qz, qw, theta...]), ``v`` rows [vx, vy, wz, dtheta...] (free root
    [v, w, dtheta...], world axes), ``dv`` rows (accelerations), ``tau`` [N m] at the knots
    (linear in between), ``tau_r`` reaction torque on the base about its COM [N m] (free root:
    rows of 3, base axes).  ``status`` is "ok" or a
    failure kind ("out_of_reach", "infeasible", "failed", "invalid"), with ``reason`` in words."""

    status: str
    reason: str = ""
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    dv: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    tau: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    tau_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cost: float = math.inf
    iterations: int = 0
    solve_time: float = 0.0
    branch: int = -1
    ipopt_status: str = ""
    w: np.ndarray | None = None  # primal/dual of the NLP, for warm starts
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    nbq: int = 3  # base coordinates in q: 3 planar [x, y, yaw], 7 free [p, quaternion xyzw]
    cost_scale: float = 1.0  # factor on J in the NLP objective of this solve (multipliers scale so)
    # what the NLP minimised, unscaled: J plus the free-root planner's secondary term
    # (``planner.acceleration_weight``); inf when nothing was solved
    objective: float = math.inf

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def nbv(self) -> int:
        return 3 if self.nbq == 3 else 6

    @property
    def base_pose(self) -> np.ndarray:
        return self.q[:, :self.nbq]

    @property
    def theta(self) -> np.ndarray:
        return self.q[:, self.nbq:]

    @property
    def theta_dot(self) -> np.ndarray:
        return self.v[:, self.nbv:]

    @property
    def theta_ddot(self) -> np.ndarray:
        return self.dv[:, self.nbv:]


def via_bump(s: np.ndarray, horizon: float, via: np.ndarray | None, n: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint offset, rate, acceleration (n, K) of 16 s^2 (1 - s)^2 via: ``via`` [rad] at
    mid-horizon, zero with zero rate at both ends (a different path to the same boundary)."""
    if via is None:
        z = np.zeros((n, len(s)))
        return z, z, z
    v = np.asarray(via, float)[:, None]
    return (v * 16 * s**2 * (1 - s)**2, v * 32 * s * (1 - s) * (1 - 2 * s) / horizon,
            v * 32 * (1 - 6 * s + 6 * s**2) / horizon**2)


def via_offsets(n: int, amplitude: float, count: int) -> list[np.ndarray]:
    """``count`` mid-horizon joint offsets [rad] for multi-start guesses: +-amplitude along each
    joint, then along the diagonals of joint pairs (in that order)."""
    out: list[np.ndarray] = []
    for j in range(n):
        for sgn in (1.0, -1.0):
            e = np.zeros(n)
            e[j] = sgn * amplitude
            out.append(e)
    for i, j in itertools.combinations(range(n), 2):
        for si, sj in ((1, 1), (-1, -1), (1, -1), (-1, 1)):
            e = np.zeros(n)
            e[i], e[j] = si * amplitude, sj * amplitude
            out.append(e)
    return out[:max(0, count)]


class IpoptOCP:
    """What the planar and the spatial transcriptions share: the IPOPT solvers (cold and warm
    options), their CSE'd derivative functions, input checks and the result classification.
    Subclasses set ``nlp``, ``settings``, ``n``, ``kin``, ``effort``, ``lbx``, ``ubx``."""

    settings: OCPSettings
    nlp: dict[str, Any]
    cse_derivatives: bool = True  # CSE pays for the planar graph, costs minutes on a 7-joint one
    # warm starts from the previous primal-dual point (bound push 1e-3, mu_init 1e-5); False: the
    # previous primal point only, with the cold barrier options and the warm iteration limit
    warm_start_duals: bool = True
    # the NLP IPOPT evaluates (cost and constraints), when it is not ``nlp`` (the same functions
    # over compiled parts); set by ``_derivatives``
    _solver_nlp: dict[str, Any] | None = None
    ipopt_options: dict[str, Any] = {}  # a transcription's own IPOPT options (both solvers)
    warm_ipopt_options: dict[str, Any] = {}  # ... and those of the warm-start solver
    _solvers: dict[bool, Any]
    _deriv: dict[str, ca.Function] | None

    def build_solvers(self) -> None:
        """Build both IPOPT instances (cold and warm-start options) now, not at the first solve
        (one-time construction: ``summary.setup_time_s``)."""
        self._solver(False)
        self._solver(True)

    def _solver(self, warm: bool) -> Any:
        if warm in self._solvers:
            return self._solvers[warm]
        s = self.settings
        ipopt: dict[str, Any] = {
            "tol": s.tolerance, "max_iter": min(s.max_iterations, s.warm_max_iterations) if warm
            else s.max_iterations, "print_level": s.print_level,
            "linear_solver": s.linear_solver, "hessian_approximation": "exact",
            "mumps_pivot_order": 6, "mumps_permuting_scaling": 0, "mumps_scaling": 0,
            "acceptable_tol": max(1e-6, 100 * s.tolerance), "acceptable_iter": 5,
            "constr_viol_tol": 1e-6,
            "sb": "yes",
        }
        ipopt.update(self.ipopt_options)
        if warm:
            ipopt.update(self.warm_ipopt_options)
        if warm and self.warm_start_duals:
            ipopt.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-3,
                          "warm_start_mult_bound_push": 1e-3, "warm_start_slack_bound_push": 1e-3,
                          "mu_init": 1e-5,
                          # Mehrotra predictor-corrector with the adaptive barrier: on 2 cm
                          # boundary perturbations 9 iterations median / 15 max instead of 14 / 74
                          # (with the monotone strategy some feasible samples ran into the
                          # warm-start iteration limit and were reported infeasible); same optima
                          "mehrotra_algorithm": "yes", "mu_strategy": "adaptive"})
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "record_time": True,
                **self._derivatives()}
        solver = ca.nlpsol("capture_ocp", "ipopt", self._solver_nlp or self.nlp, opts)
        self._solvers[warm] = solver
        return solver

    def _derivatives(self) -> dict[str, ca.Function]:
        """The derivative functions IPOPT calls (Lagrangian Hessian, constraint Jacobian, cost
        gradient): CasADi's own, rebuilt after common-subexpression elimination (the SX
        virtual machine then runs ~20 % fewer instructions); shared by both solvers."""
        if self._deriv is None:
            base = ca.nlpsol("capture_ocp_oracle", "ipopt", self.nlp, {"ipopt": {"sb": "yes"}})
            out: dict[str, ca.Function] = {}
            for key, name in (("hess_lag", "nlp_hess_l"), ("jac_g", "nlp_jac_g"),
                              ("grad_f", "nlp_grad_f")):
                f = base.get_function(name)
                args = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
                res = [ca.cse(r) if self.cse_derivatives else r for r in f.call(args)]
                out[key] = ca.Function(name, args, res, f.name_in(), f.name_out())
            self._deriv = out
        return self._deriv

    def _via_starts(self, results: list[OCPResult], theta_f: dict[int, np.ndarray],
                    solve_from: Any) -> None:
        """Globalisation: cold starts through mid-horizon via points (``via_offsets``) towards
        the final joint angles of the best converged branch, appended to ``results``.  Different
        paths to the same final configuration can differ in J by several per cent (measured on
        the paper's arm: 2.85 vs 2.57 N^2 m^2 s with the shoulder first moving the other way);
        ``solve_from(guess_via, theta_f)`` solves one start."""
        ok = [r for r in results if r.ok]
        if not ok or self.settings.via_starts <= 0:
            return
        best = min(ok, key=lambda r: r.objective)
        for via in via_offsets(self.n, self.settings.via_amplitude, self.settings.via_starts):
            r = solve_from(via, theta_f[best.branch])
            r.branch = best.branch
            results.append(r)

    def _invalid(self, theta0: Any, r_ef: Any, horizon: Any, base_pose0: Any,
                 dtheta0: Any) -> OCPResult | None:
        """An ``invalid`` result naming the bad input (wrong size or not finite), else None."""
        n = self.n
        checks = [("theta0", theta0, n), ("grasp point", r_ef, None), ("horizon", horizon, 1)]
        if base_pose0 is not None and len(base_pose0) != 0:
            checks.append(("base pose at t0", base_pose0, 3))
        if dtheta0 is not None:
            checks.append(("joint rates at t0", dtheta0, n))
        for what, val, size in checks:
            try:
                a = np.asarray(val, float).ravel()
            except (TypeError, ValueError):
                return OCPResult("invalid", f"{what}: not a numeric vector")
            if size is not None and a.size != size or size is None and a.size < self.kin.dim:
                return OCPResult("invalid", f"{what}: expected {size or self.kin.dim} entries, "
                                 f"got {a.size}")
            if not np.all(np.isfinite(a)):
                return OCPResult("invalid", f"{what}: not finite ({a.tolist()})")
        return None

    def _classify(self, sol: dict, stats: dict, wv: np.ndarray, horizon: float
                  ) -> tuple[str, str, int, str]:
        """(status, reason, iterations, IPOPT status) of a solve: "ok" when IPOPT converged and the
        constraints and bounds hold."""
        lbg = np.asarray(getattr(self, "lbg", 0.0), float)
        ubg = np.asarray(getattr(self, "ubg", 0.0), float)
        g = np.asarray(sol["g"]).ravel()
        viol = float(max(np.max(lbg - g), np.max(g - ubg), 0.0)) if g.size else 0.0
        # IPOPT relaxes the bounds by 1e-8 relative (bound_relax_factor)
        slack = 1e-7 + 1e-8 * np.minimum(np.abs(np.where(np.isfinite(self.lbx), self.lbx, 0)) +
                                         np.abs(np.where(np.isfinite(self.ubx), self.ubx, 0)), 1e6)
        bound_viol = float(max(np.max(self.lbx - wv - slack), np.max(wv - self.ubx - slack), 0.0))
        status_txt = str(stats.get("return_status", ""))
        iters = int(stats.get("iter_count", 0))
        good = status_txt in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and viol < 1e-5 \
            and bound_viol <= 0.0
        if good:
            status, reason = "ok", ""
        elif status_txt in ("Infeasible_Problem_Detected", "Restoration_Failed",
                            "Local_Infeasibility") or viol > 1e-4:
            status = "infeasible"
            reason = (f"no trajectory satisfies the constraints (IPOPT: {status_txt}, max constraint "
                      f"violation {viol:.2e}); the grasp point may be unreachable in t_f - t0 = "
                      f"{horizon:.3f} s under the torque limits {self.effort.tolist()} N m")
        elif status_txt == "Maximum_Iterations_Exceeded" and viol > 1e-5:
            status = "infeasible"
            reason = (f"no feasible trajectory found within {iters} iterations (max constraint "
                      f"violation {viol:.2e}): the grasp point is likely unreachable in t_f - t0 = "
                      f"{horizon:.3f} s under the torque and joint limits")
        else:
            status = "failed"
            reason = f"IPOPT did not converge: {status_txt} after {iters} iterations " \
                     f"(max constraint violation {viol:.2e})"
        return status, reason, iters, status_txt


class CaptureOCP(IpoptOCP):
    """Parametric minimum-reaction-torque OCP (planar root joint), one IPOPT solver reused."""

    def __init__(self, dynamics: FreeFloatingDynamics, settings: OCPSettings | None = None,
                 kinematics: ArmKinematics | None = None) -> None:
        if not dynamics.model.planar:
            raise NotImplementedError(
                "CaptureOCP: only the planar root joint (the paper's example) is implemented; the "
                "spatial case needs a quaternion attitude state and 3-D angular momentum constraints")
        self.dyn = dynamics
        self.settings = settings or OCPSettings()
        self.kin = kinematics or ArmKinematics(dynamics)
        m = dynamics.model
        self.n = dynamics.n
        self.N = self.settings.intervals
        self.K = 2 * self.N + 1
        self.lower, self.upper, self.effort = m.lower, m.upper, m.effort
        self.I0 = float(m.bodies[0].inertial.inertia[2, 2])
        n = self.n
        # named layouts: per knot (decision vector = knots in order) and the parameter vector
        self.knot = Layout(yaw=1, theta=n, w=1, dtheta=n, alpha=1, ddtheta=n, tau=n)
        self.par = Layout(theta0=n, dtheta0=n, pose0=3, r_ef=2, horizon=1)
        self.nz = self.knot.size
        self._build_reduced()
        self._build_nlp()
        self._solvers: dict[bool, Any] = {}
        self._deriv: dict[str, ca.Function] | None = None
        self._fast: dict[int, tuple[FastFunction, FastFunction, FastFunction]] = {}

    # ------------------------------------------------------------------ reduced model
    def _build_reduced(self) -> None:
        """M~, c~, L and the fixed-COM end-effector map from the symbolic model by substitution."""
        d, n = self.dyn, self.n
        Mtot = d.model.total_mass
        Mnum = np.asarray(d.f_mass_matrix(np.r_[0.3, -0.2, 0.4, np.linspace(0.1, 0.5, n)]))
        if not np.allclose(Mnum[:2, :2], Mtot * np.eye(2), rtol=1e-12, atol=1e-9):
            raise RuntimeError("translational mass block is not M_tot * I: base_link origin must be "
                               "the frame the base translation is expressed in")
        yaw = ca.SX.sym("yaw")
        th = ca.SX.sym("theta", n)
        w = ca.SX.sym("w")
        dth = ca.SX.sym("dtheta", n)
        acc = ca.SX.sym("acc", n + 1)  # [dw; ddtheta]
        vr = ca.vertcat(w, dth)
        q_sub = ca.vertcat(0, 0, yaw, th)  # M, c do not depend on the base translation
        M = ca.substitute(d.mass_matrix_expr, d.q, q_sub)
        Mtr, Mrr = M[:2, 2:], M[2:, 2:]
        vt = -(Mtr @ vr) / Mtot  # zero linear momentum
        v_sub = ca.vertcat(vt, vr)
        c = ca.substitute(ca.substitute(d.bias_expr, d.q, q_sub), d.v, v_sub)
        Mred = Mrr - Mtr.T @ Mtr / Mtot
        cred = c[2:] - Mtr.T @ c[:2] / Mtot
        # angular momentum about the world origin equals that about any point when P = 0
        L = ca.substitute(ca.substitute(d.momentum_expr[2], d.q, q_sub), d.v, v_sub)
        self.f_dyn = ca.Function("reduced_dynamics", [yaw, th, w, dth, acc],
                                 [Mred @ acc + cred], ["yaw", "theta", "w", "dtheta", "acc"], ["Q"])
        self.f_L = ca.Function("angular_momentum", [yaw, th, w, dth], [L])
        self.f_vt = ca.Function("base_translation_velocity", [yaw, th, w, dth], [vt])
        # base rate from zero angular momentum (linear in w): w = -L(w=0) / dL/dw
        Lw = ca.jacobian(L, w)
        self.f_w = ca.Function("base_rate", [yaw, th, dth],
                               [ca.substitute(-L / Lw, w, 0)])
        # Path constraints of the NLP at yaw = 0: with no external force the reduced dynamics and
        # the angular momentum are invariant under a rotation of the whole system, so they do not
        # depend on the base yaw; dropping it folds the rotation terms (Hessian 45 % smaller).
        # The invariance is checked numerically (else the yaw-dependent form is kept).
        Q0 = ca.cse(ca.vertcat(ca.substitute(Mred @ acc + cred, yaw, 0), ca.substitute(L, yaw, 0)))
        self.f_path = ca.Function("path_constraints", [yaw, th, w, dth, acc], [Q0])
        self.yaw_invariant = self._check_yaw_invariance()
        if not self.yaw_invariant:
            self.f_path = ca.Function("path_constraints", [yaw, th, w, dth, acc],
                                      [ca.vertcat(Mred @ acc + cred, L)])

    def _check_yaw_invariance(self) -> bool:
        rng = np.random.default_rng(7)
        n = self.n
        for _ in range(4):
            a = [rng.uniform(-3, 3), rng.uniform(self.kin.lower, self.kin.upper), rng.normal(),
                 rng.normal(size=n), rng.normal(size=n + 1)]
            ref = np.r_[np.asarray(self.f_dyn(*a)).ravel(), float(self.f_L(*a[:4]))]
            got = np.asarray(self.f_path(*a)).ravel()
            if not np.allclose(got, ref, rtol=1e-10, atol=1e-10 * (1 + np.max(np.abs(ref)))):
                return False
        return True

    # ------------------------------------------------------------------ NLP
    def _build_nlp(self) -> None:
        n, N, K = self.n, self.N, self.K
        Z = ca.SX.sym("Z", self.nz, K)
        z = self.knot.split(Z)
        yaw, th, w, dth = z["yaw"], z["theta"], z["w"], z["dtheta"]
        alpha, ddth, tau = z["alpha"], z["ddtheta"], z["tau"]
        # parameters: theta0, dtheta0, base pose at t0 [x, y, yaw], r_ef [x, y], horizon T
        P = ca.SX.sym("P", self.par.size)
        p = self.par.split(P)
        th0, dth0, pose0, ref, T = p["theta0"], p["dtheta0"], p["pose0"], p["r_ef"], p["horizon"]
        self.np_ = P.shape[0]
        h = T / N
        rc = self.dyn.f_com(ca.vertcat(pose0, th0))

        g: list[ca.SX] = []
        # path: algebraic constraints at every knot (mapped for compact expression graphs)
        fpath = self.f_path.map(K)
        acc = ca.vertcat(alpha, ddth)
        QL = fpath(yaw, th, w, dth, acc)
        g.append(ca.vec(QL[:n + 1, :] - ca.vertcat(ca.SX.zeros(1, K), tau)))
        g.append(ca.vec(QL[n + 1, :]))
        # separated Hermite-Simpson for the collocated states y with derivatives yd
        ys = ca.vertcat(yaw, th, dth)
        yds = ca.vertcat(w, dth, ddth)
        i0, im, i1 = np.arange(0, K - 1, 2), np.arange(1, K, 2), np.arange(2, K, 2)
        y0, ym, y1 = ys[:, i0], ys[:, im], ys[:, i1]
        f0, fm, f1 = yds[:, i0], yds[:, im], yds[:, i1]
        g.append(ca.vec(ym - (y0 + y1) / 2 - h / 8 * (f0 - f1)))
        g.append(ca.vec(y1 - y0 - h / 6 * (f0 + 4 * fm + f1)))
        # torques piecewise linear (the interpolation the plan declares): midpoint = mean of ends
        g.append(ca.vec(tau[:, im] - (tau[:, i0] + tau[:, i1]) / 2))
        # boundaries: theta(t0), dtheta(t0), yaw(t0); dtheta(tf) = 0; r_e(tf) = r_ef
        g.append(th[:, 0] - th0)
        g.append(dth[:, 0] - dth0)
        g.append(yaw[0] - pose0[2])
        g.append(dth[:, -1])
        r_f = self.kin.f_ee_fixed_com(th[:, -1], yaw[-1], rc)
        g.append(r_f - ref)
        G = ca.cse(ca.vertcat(*g))
        # cost: Simpson's rule of (I0 * alpha)^2  (tau_r about the base COM, planar, Eq. 13-14)
        tr2 = (self.I0 * alpha) ** 2
        J = ca.sum2(h / 6 * (tr2[:, i0] + 4 * tr2[:, im] + tr2[:, i1]))
        self.nlp = {"x": ca.vec(Z), "p": P, "f": J, "g": G}
        self.ng = G.shape[0]
        # variable bounds
        lb = self.knot.full(-np.inf, K, theta=self.lower, tau=-self.effort)
        ub = self.knot.full(np.inf, K, theta=self.upper, tau=self.effort)
        self.lbx = lb.T.ravel()  # ca.vec is column major: knot-major layout
        self.ubx = ub.T.ravel()
        self.f_tau_r = lambda a: self.I0 * a

    # ------------------------------------------------------------------ guesses
    def initial_guess(self, theta0: np.ndarray, theta_f: np.ndarray, horizon: float,
                      yaw0: float = 0.0, dtheta0: np.ndarray | None = None,
                      via: np.ndarray | None = None) -> np.ndarray:
        """Smooth guess: quintic from (theta0, dtheta0, 0) to (theta_f, 0, 0) (plus ``via`` [rad]
        at mid-horizon: ``via_bump``), yaw constant, base rate from zero momentum, torques by the
        reduced dynamics."""
        K = self.K
        s = np.linspace(0, 1, K)
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        db = (30 * s**2 - 60 * s**3 + 30 * s**4) / horizon
        ddb = (60 * s - 180 * s**2 + 120 * s**3) / horizon**2
        # quintic with unit initial slope, zero acceleration at both ends, zero at s = 1
        v0 = np.zeros(self.n) if dtheta0 is None else np.asarray(dtheta0, float)
        c = horizon * (s - 6 * s**3 + 8 * s**4 - 3 * s**5)
        dc = 1 - 18 * s**2 + 32 * s**3 - 15 * s**4
        ddc = (-36 * s + 96 * s**2 - 60 * s**3) / horizon
        dthf = np.asarray(theta_f) - np.asarray(theta0)
        bump = via_bump(s, horizon, via, self.n)
        Z = np.zeros((self.nz, K))
        for k in range(K):
            th = theta0 + b[k] * dthf + c[k] * v0 + bump[0][:, k]
            dth = db[k] * dthf + dc[k] * v0 + bump[1][:, k]
            ddth = ddb[k] * dthf + ddc[k] * v0 + bump[2][:, k]
            w = float(self.f_w(yaw0, th, dth))
            Q = np.asarray(self.f_dyn(yaw0, th, w, dth, np.r_[0.0, ddth])).ravel()
            Z[:, k] = self.knot.stack(yaw=[yaw0], theta=th, w=[w], dtheta=dth, alpha=[0.0],
                                      ddtheta=ddth, tau=np.clip(Q[1:], -self.effort, self.effort))
        return Z.T.ravel()

    # ------------------------------------------------------------------ solve
    def parameters(self, theta0: np.ndarray, r_ef: np.ndarray, horizon: float,
                   base_pose0: np.ndarray | None = None,
                   dtheta0: np.ndarray | None = None) -> np.ndarray:
        pose0 = np.zeros(3) if base_pose0 is None or len(base_pose0) == 0 else np.asarray(base_pose0)
        dth0 = np.zeros(self.n) if dtheta0 is None else np.asarray(dtheta0, float)
        return self.par.stack(theta0=np.asarray(theta0, float), dtheta0=dth0, pose0=pose0,
                              r_ef=np.asarray(r_ef, float)[:2], horizon=[horizon])

    def solve(self, theta0: np.ndarray, r_ef: np.ndarray, horizon: float,
              base_pose0: np.ndarray | None = None, dtheta0: np.ndarray | None = None,
              guess: OCPResult | np.ndarray | None = None, theta_f_guess: np.ndarray | None = None,
              check_reach: bool = True) -> OCPResult:
        """Solve once from one initial guess: a previous ``OCPResult`` (warm start, primal and dual),
        a primal vector, or a blend towards ``theta_f_guess`` (cold start)."""
        t_start = time.perf_counter()
        bad = self._invalid(theta0, r_ef, horizon, base_pose0, dtheta0)
        if bad is not None:
            return bad
        p = self.parameters(theta0, r_ef, horizon, base_pose0, dtheta0)
        pv = self.par.split(p)
        theta0 = pv["theta0"]
        if not horizon > 0:
            return OCPResult("infeasible", f"horizon t_f - t0 = {horizon} s is not positive")
        if np.any(theta0 < self.lower - 1e-9) or np.any(theta0 > self.upper + 1e-9):
            return OCPResult("infeasible", f"initial joint angles {theta0} outside the joint limits")
        if check_reach or theta_f_guess is None and not isinstance(guess, OCPResult):
            # IK at the predicted base pose at t_f: attitude of the guess (else of t0) +- margin
            com = np.asarray(self.dyn.f_com(np.r_[pv["pose0"], theta0])).ravel()
            warm_ok = isinstance(guess, OCPResult) and guess.ok
            ref = guess.theta[-1] if warm_ok else theta_f_guess
            ref = ref if ref is not None else theta0
            yaw_pred = float(guess.q[-1, 2]) if warm_ok else float(pv["pose0"][2])
            dy = self.settings.reach_attitude_margin
            ik = None
            for att in (yaw_pred, yaw_pred - dy, yaw_pred + dy):
                ik = self.kin.nearest_fixed_com(r_ef, att, com, ref)
                if ik is not None:
                    break
            turn = dy if warm_ok else max(dy, self.settings.reach_rotation)
            if ik is None and not warm_ok:
                turned, _ = self.kin.ik_fixed_com_turned(r_ef, yaw_pred, com, ref, turn)
                ik = turned[0] if turned else None
            if ik is None:
                return OCPResult("out_of_reach", f"grasp point {np.asarray(r_ef)[:2]} m is outside "
                                 "the reach of the arm (no IK solution inside the joint limits with "
                                 f"the system COM fixed and the base attitude within {turn} rad of "
                                 f"the predicted {yaw_pred:.4f} rad)",
                                 solve_time=time.perf_counter() - t_start)
            if theta_f_guess is None:
                theta_f_guess = ik.theta
        args: dict[str, Any] = {"p": p, "lbx": self.lbx, "ubx": self.ubx, "lbg": 0, "ubg": 0}
        warm = isinstance(guess, OCPResult) and guess.w is not None
        if warm:
            args.update(x0=guess.w, lam_x0=guess.lam_x, lam_g0=guess.lam_g)
        elif isinstance(guess, np.ndarray):
            args["x0"] = guess
        else:
            args["x0"] = self.initial_guess(theta0, theta_f_guess, horizon, pv["pose0"][2],
                                            pv["dtheta0"])
        solver = self._solver(warm)
        sol = solver(**args)
        stats = solver.stats()
        res = self._result(sol, stats, p, horizon)
        res.solve_time = time.perf_counter() - t_start
        return res

    def _fast_maps(self) -> tuple[FastFunction, FastFunction, FastFunction]:
        """f_com, f_com mapped over the knots, f_vt mapped over the knots (buffer interface),
        one set per thread."""
        key = threading.get_ident()
        fs = self._fast.get(key)
        if fs is None:
            fs = self._fast[key] = (FastFunction(self.dyn.f_com),
                                    FastFunction(self.dyn.f_com.map(self.K)),
                                    FastFunction(self.f_vt.map(self.K)))
        return fs

    def _result(self, sol: dict, stats: dict, p: np.ndarray, horizon: float) -> OCPResult:
        K = self.K
        wv = np.asarray(sol["x"]).ravel()
        z = self.knot.split(wv.reshape(K, self.nz).T)
        yaw, th, w, dth = z["yaw"][0], z["theta"], z["w"][0], z["dtheta"]
        alpha, ddth, tau = z["alpha"][0], z["ddtheta"], z["tau"]
        pv = self.par.split(p)
        f_com, f_com_k, f_vt_k = self._fast_maps()
        rc = f_com(np.r_[pv["pose0"], pv["theta0"]])[0].ravel()
        g_com = f_com_k(np.vstack([np.zeros((2, K)), yaw, th]))[0].T
        base_xy = rc[None, :2] - g_com[:, :2]
        vt = f_vt_k(yaw, th, w, dth)[0].T
        q = np.column_stack([base_xy, yaw, th.T])
        v = np.column_stack([vt, w, dth.T])
        dv = np.column_stack([np.zeros((K, 2)), alpha, ddth.T])  # base x, y accel. not computed
        t = np.linspace(0.0, horizon, K)
        status, reason, iters, status_txt = self._classify(sol, stats, wv, horizon)
        return OCPResult(status=status, reason=reason, t=t, q=q, v=v, dv=dv, tau=tau.T,
                         tau_r=self.I0 * alpha, cost=float(sol["f"]),
                         objective=float(sol["f"]), iterations=iters,
                         ipopt_status=status_txt, w=wv, lam_x=np.asarray(sol["lam_x"]).ravel(),
                         lam_g=np.asarray(sol["lam_g"]).ravel())

    def solve_branches(self, theta0: np.ndarray, r_ef: np.ndarray, horizon: float,
                       base_pose0: np.ndarray | None = None,
                       dtheta0: np.ndarray | None = None) -> tuple[OCPResult, list[OCPResult]]:
        """Nominal solve: one cold start per IK branch of the final pose (IK at the predicted base
        pose: attitude of t0, else the least base rotation up to ``reach_rotation`` that brings the
        grasp point into reach, system COM fixed), then ``via_starts`` through via points towards the
        best branch (``_via_starts``); keeps the feasible solution of least cost.
        Returns (best, all results)."""
        t_start = time.perf_counter()
        bad = self._invalid(theta0, r_ef, horizon, base_pose0, dtheta0)
        if bad is not None:
            return bad, []
        pv = self.par.split(self.parameters(theta0, r_ef, horizon, base_pose0, dtheta0))
        com = np.asarray(self.dyn.f_com(np.r_[pv["pose0"], pv["theta0"]])).ravel()
        branches, _ = self.kin.ik_fixed_com_turned(r_ef, pv["pose0"][2], com, pv["theta0"],
                                                   self.settings.reach_rotation)
        if not branches:
            return OCPResult("out_of_reach", f"grasp point {np.asarray(r_ef)[:2]} m is outside the "
                             "reach of the arm (no IK solution inside the joint limits with the "
                             "system COM fixed and the base turned by up to "
                             f"{self.settings.reach_rotation} rad)",
                             solve_time=time.perf_counter() - t_start), []
        results = []
        for i, br in enumerate(branches):
            r = self.solve(theta0, r_ef, horizon, base_pose0, dtheta0, theta_f_guess=br.theta,
                           check_reach=False)
            r.branch = i
            results.append(r)

        def from_via(via: np.ndarray, theta_f: np.ndarray) -> OCPResult:
            x0 = self.initial_guess(pv["theta0"], theta_f, horizon, pv["pose0"][2],
                                    pv["dtheta0"], via)
            return self.solve(theta0, r_ef, horizon, base_pose0, dtheta0, guess=x0,
                              theta_f_guess=theta_f, check_reach=False)

        self._via_starts(results, {i: br.theta for i, br in enumerate(branches)}, from_via)
        ok = [r for r in results if r.ok]
        total = time.perf_counter() - t_start
        if ok:
            best = min(ok, key=lambda r: r.objective)
            return replace(best, solve_time=total), results
        worst = results[0]
        reasons = "; ".join(f"branch {r.branch}: {r.reason}" for r in results)
        return replace(worst, reason=reasons, solve_time=total), results


def ocp_from_scenario(scenario: Scenario, dynamics: FreeFloatingDynamics) -> Any:
    """The transcription for the scenario's root joint: ``CaptureOCP`` (planar) or
    ``SpatialCaptureOCP`` (free)."""
    settings = OCPSettings.from_scenario(scenario)
    if dynamics.model.planar:
        if scenario["planner.terminal"] != "rest" or scenario["planner.approach_cone"] > 0 \
                or scenario["planner.acceleration_weight"] > 0:
            raise ValueError("planner.terminal 'match', planner.approach_cone and "
                             "planner.acceleration_weight are implemented for a free root joint "
                             "only (scenario.root_joint: free)")
        return CaptureOCP(dynamics, settings)
    from .ocp_spatial import SpatialCaptureOCP, SpatialSettings

    spatial = SpatialSettings(terminal=str(scenario["planner.terminal"]),
                              approach_cone=float(scenario["planner.approach_cone"]),
                              max_branches=int(scenario["planner.max_branches"]),
                              branch_screen_ratio=float(scenario["planner.branch_screen_ratio"]),
                              acceleration_weight=float(scenario["planner.acceleration_weight"]),
                              derivatives=str(scenario["planner.derivatives"]),
                              compile_cache=str(scenario["planner.compile_cache"]))
    return SpatialCaptureOCP(dynamics, replace(settings, warm_max_iterations=80), spatial=spatial)
