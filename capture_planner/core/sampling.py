"""Optimal control with uncertain boundaries (Sec. 4, Eq. 18-20): samplers, parallel sample solves
and the expected trajectory.

The random boundary is s = [r^_e0; r^_ef] = mu + [eps_0; eps_f] with eps ~ N(0, P),
P = diag(Sigma_0, Sigma_f), Sigma = diag(sigma^2) (Sec. 5.3: sigma = 2 cm per axis).  One OCP is
solved per sample (warm started from the nominal solution); the plan is the expected trajectory
x* = E[x~(r^_e0, r^_ef)] (Eq. 19), estimated by a weighted sum over the samples (Eq. 20):

* ``mh``: random-walk Metropolis-Hastings as in the paper (burn-in, thinning; acceptance rate and
  effective sample size reported).  Repeated chain states (rejections) are solved once.
* ``mc``: plain Monte Carlo.  ``qmc``: scrambled Sobol points mapped by the inverse normal CDF.
* ``sigma``: unscented sigma points, 2d+1 points (d = 4 planar), exact for E of quadratics.

Sample solves run in worker processes (fork), each with its own warm-started solver; Ctrl-C
terminates the workers and returns the samples solved so far (``interrupted``).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from .ocp import CaptureOCP, OCPResult

SAMPLERS = ("mh", "mc", "qmc", "sigma")


# ====================================================================== distribution and samplers
@dataclass(frozen=True)
class BoundaryDistribution:
    """Gaussian boundary: mean [r_e0; r_ef] [m] and per-axis standard deviations [m]."""

    r_e0: np.ndarray
    r_ef: np.ndarray
    sigma_initial: np.ndarray
    sigma_final: np.ndarray

    @property
    def dim(self) -> int:
        return len(self.r_e0)

    @property
    def mean(self) -> np.ndarray:
        return np.r_[self.r_e0, self.r_ef]

    @property
    def std(self) -> np.ndarray:
        return np.r_[self.sigma_initial, self.sigma_final]

    @property
    def cov(self) -> np.ndarray:
        return np.diag(self.std**2)

    @classmethod
    def create(cls, r_e0: Sequence[float], r_ef: Sequence[float], sigma_initial: Sequence[float],
               sigma_final: Sequence[float], dim: int = 2) -> BoundaryDistribution:
        def vec(x: Sequence[float], what: str) -> np.ndarray:
            a = np.asarray(x, float).ravel()
            if len(a) < dim:
                raise ValueError(f"{what}: expected {dim} entries, got {len(a)}")
            return a[:dim]
        return cls(vec(r_e0, "r_e0"), vec(r_ef, "r_ef"), vec(sigma_initial, "sigma_initial"),
                   vec(sigma_final, "sigma_final"))


@dataclass
class SampleSet:
    """Sample points (k, 2*dim) with weights summing to one, and sampler diagnostics."""

    points: np.ndarray
    weights: np.ndarray
    sampler: str
    info: dict[str, Any] = field(default_factory=dict)


def draw_mc(dist: BoundaryDistribution, n: int, seed: int = 0) -> SampleSet:
    """Plain Monte Carlo: n independent normal samples."""
    rng = np.random.default_rng(seed)
    pts = dist.mean + rng.standard_normal((n, 2 * dist.dim)) * dist.std
    return SampleSet(pts, np.full(n, 1.0 / n), "mc")


def draw_qmc(dist: BoundaryDistribution, n: int, seed: int = 0) -> SampleSet:
    """Scrambled Sobol points (scipy.stats.qmc) through the inverse normal CDF."""
    sob = stats.qmc.Sobol(2 * dist.dim, scramble=True, seed=seed)
    m = int(math.log2(n)) if n > 0 else 0
    u = sob.random_base2(m) if 2**m == n else sob.random(n)
    u = np.clip(u, 1e-12, 1 - 1e-12)
    pts = dist.mean + stats.norm.ppf(u) * dist.std
    return SampleSet(pts, np.full(n, 1.0 / n), "qmc", {"power_of_two": 2**m == n})


def draw_sigma(dist: BoundaryDistribution, kappa: float | None = None) -> SampleSet:
    """Unscented sigma points: mean and mean +- sqrt(d + kappa) sigma_i e_i (2d+1 points).
    Default kappa = 3 - d matches the Gaussian fourth moments (negative centre weight for d > 3)."""
    d = 2 * dist.dim
    kappa = 3.0 - d if kappa is None else float(kappa)
    if d + kappa <= 0:
        raise ValueError(f"sigma points: d + kappa must be > 0 (d = {d}, kappa = {kappa})")
    spread = math.sqrt(d + kappa)
    pts = [dist.mean]
    for i in range(d):
        for s in (1, -1):
            p = dist.mean.copy()
            p[i] += s * spread * dist.std[i]
            pts.append(p)
    w = np.r_[kappa / (d + kappa), np.full(2 * d, 0.5 / (d + kappa))]
    return SampleSet(np.array(pts), w, "sigma", {"kappa": kappa})


def effective_sample_size(chain: np.ndarray) -> np.ndarray:
    """Per-coordinate ESS = n / (1 + 2 sum rho_k), initial-positive-sequence truncation (Geyer)."""
    x = np.atleast_2d(np.asarray(chain, float).T).T
    n = len(x)
    out = np.zeros(x.shape[1])
    for j in range(x.shape[1]):
        y = x[:, j] - x[:, j].mean()
        var = np.dot(y, y) / n
        if var == 0 or n < 4:
            out[j] = n
            continue
        f = np.fft.rfft(y, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[:n] / (n * var)
        s = 0.0
        for k in range(1, n - 1, 2):
            pair = acf[k] + acf[k + 1]
            if pair < 0:
                break
            s += pair
        tau = 1.0 + 2 * s
        out[j] = n / max(tau, 1e-9)
    return out


def draw_mh(dist: BoundaryDistribution, n: int, seed: int = 0, burn_in: int = 200,
            thin: int = 1, step_scale: float | None = None) -> SampleSet:
    """Random-walk Metropolis-Hastings targeting N(mu, P) (the paper's sampler).

    Proposal N(0, s^2 P) with s = 2.38 / sqrt(d) (optimal scaling); ``burn_in`` discarded states,
    every ``thin``-th state kept.  info: acceptance rate, ESS per coordinate, distinct states."""
    rng = np.random.default_rng(seed)
    d = 2 * dist.dim
    s = 2.38 / math.sqrt(d) if step_scale is None else step_scale
    std = np.where(dist.std > 0, dist.std, 0.0)
    mu = dist.mean

    def logp(x: np.ndarray) -> float:
        z = np.divide(x - mu, std, out=np.zeros_like(x), where=std > 0)
        return -0.5 * float(z @ z)

    x = mu.copy()
    lp = logp(x)
    total = burn_in + n * thin
    out = np.empty((n, d))
    accepted = 0
    k = 0
    for i in range(total):
        y = x + s * std * rng.standard_normal(d)
        ly = logp(y)
        if math.log(rng.random() + 1e-300) < ly - lp:
            x, lp = y, ly
            accepted += 1
        if i >= burn_in and (i - burn_in) % thin == 0:
            out[k] = x
            k += 1
    ess = effective_sample_size(out)
    distinct = len(np.unique(out, axis=0))
    info = {"acceptance_rate": accepted / total, "ess": ess.tolist(), "ess_min": float(ess.min()),
            "burn_in": burn_in, "thin": thin, "step_scale": s, "distinct": distinct}
    return SampleSet(out, np.full(n, 1.0 / n), "mh", info)


def draw(sampler: str, dist: BoundaryDistribution, n: int, seed: int = 0, **kw: Any) -> SampleSet:
    """Dispatch: 'mh' | 'mc' | 'qmc' | 'sigma' (sigma ignores n: 2d+1 points)."""
    if sampler == "mh":
        return draw_mh(dist, n, seed, **kw)
    if sampler == "mc":
        return draw_mc(dist, n, seed)
    if sampler == "qmc":
        return draw_qmc(dist, n, seed)
    if sampler == "sigma":
        return draw_sigma(dist, **kw)
    raise ValueError(f"unknown sampler '{sampler}': use one of {', '.join(SAMPLERS)}")


def weighted_mean(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Sum_k w_k values[k] over the first axis (Eq. 20 with weights)."""
    w = np.asarray(weights, float)
    return np.tensordot(w, np.asarray(values, float), axes=(0, 0))


# ====================================================================== sample solves
@dataclass
class SampleSolution:
    """What a worker returns for one boundary sample (knot grid of the OCP)."""

    index: int
    status: str
    reason: str
    cost: float
    yaw: np.ndarray  # base attitude on the grid: planar yaw (K,), free root quaternions (K, 4)
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    iterations: int
    solve_time: float


@dataclass(frozen=True)
class SampleProblem:
    """Data shared by all sample solves: nominal initial joint angles (IK branch reference), base
    pose at t0, horizon [s], the nominal solution to warm start from and the joint rates at t0
    (the initial end-effector sample moves the start configuration, not its joint rates)."""

    theta_ref: np.ndarray
    base_pose0: np.ndarray
    horizon: float
    nominal: OCPResult
    theta_dot0: np.ndarray | None = None  # measured joint rates at t0 [rad/s] (None: zero)
    solve_kw: dict[str, Any] = field(default_factory=dict)  # free root: grasp velocity, axis
    # the boundary point [r_e0, r_ef] the nominal solves (the distribution's mean): a sample at
    # exactly this point is the nominal's problem, and the nominal is its solution (None: unknown)
    nominal_point: np.ndarray | None = None


def solve_sample(ocp: CaptureOCP, prob: SampleProblem, index: int, point: np.ndarray
                 ) -> SampleSolution:
    """IK of the sampled r^_e0 at the base pose at t0 (branch nearest the nominal), then the OCP
    warm started from the nominal solution."""
    t0 = time.perf_counter()
    if prob.nominal_point is not None and np.array_equal(point, prob.nominal_point) \
            and prob.nominal.ok:
        # the sigma set's centre: re-solving from the nominal costs as many iterations as any
        # other point (34 on the servicer: the barrier restarts) for the same problem
        return _sample_from(index, prob.nominal, t0)
    dim = ocp.kin.dim
    r0, rf = point[:dim], point[dim:]
    ik = ocp.kin.nearest_fixed_base(r0, prob.base_pose0, prob.theta_ref)
    empty = np.zeros((0, ocp.n))
    if ik is None:
        return SampleSolution(index, "out_of_reach", f"initial end-effector sample {r0} m has no IK "
                              "solution inside the joint limits", math.inf, np.zeros(0), empty,
                              empty, empty, 0, time.perf_counter() - t0)
    res = ocp.solve(ik.theta, rf, prob.horizon, prob.base_pose0, prob.theta_dot0,
                    guess=prob.nominal, **prob.solve_kw)
    if res.status == "failed" or res.status == "infeasible" and not ocp.dyn.model.planar:
        # free root: a warm start that stalls is retried cold towards the nominal's final joint
        # angles (the redundant arm's IK of a sample can move the null-space configuration)
        cold = ocp.solve(ik.theta, rf, prob.horizon, prob.base_pose0, prob.theta_dot0,
                         theta_f_guess=prob.nominal.theta[-1], check_reach=False,
                         **prob.solve_kw)
        if cold.ok:
            res = cold
    if not res.ok:
        return SampleSolution(index, res.status, res.reason, math.inf, np.zeros(0), empty, empty,
                              empty, res.iterations, time.perf_counter() - t0)
    return _sample_from(index, res, t0)


def _sample_from(index: int, res: OCPResult, t0: float) -> SampleSolution:
    """The sample solution of a converged OCP result (``t0``: when the sample's solve began)."""
    att = res.base_pose[:, 2] if res.nbq == 3 else res.base_pose[:, 3:7]
    return SampleSolution(index, "ok", "", res.cost, att.copy(), res.theta.copy(),
                          res.theta_dot.copy(), res.theta_ddot.copy(), res.iterations,
                          time.perf_counter() - t0)


_WORKER: dict[str, Any] = {}


def _worker_init() -> None:
    from .lifeline import die_with_parent

    die_with_parent()  # no orphan when the planning process is killed
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates us


def _worker_run(task: tuple[SampleProblem, list[tuple[int, np.ndarray]]]) -> list[SampleSolution]:
    prob, items = task
    ocp = _WORKER["ocp"]
    return [solve_sample(ocp, prob, i, p) for i, p in items]


def _worker_solve(call: dict[str, Any]) -> OCPResult:
    return _WORKER["ocp"].solve(**call)


# The main thread waits for the workers' results in slices of this [s]: a Ctrl-C that the kernel
# delivers to one of the pool's threads sets Python's signal flag but does not wake a main thread
# blocked on a lock, so without a timeout the KeyboardInterrupt waits for the next result.
_POLL_S = 0.2


def _results(iterator: Any) -> Iterator[Any]:
    """The items of a pool's ``imap`` iterator, waiting ``_POLL_S`` at a time."""
    while True:
        try:
            yield iterator.next(timeout=_POLL_S)
        except mp.TimeoutError:
            continue
        except StopIteration:
            return


class SampleSolver:
    """Solves boundary samples serially or in ``workers`` forked processes (each inheriting the
    built solvers of ``ocp``).  Use as a context manager or call ``close()``."""

    def __init__(self, ocp: CaptureOCP, workers: int = 1) -> None:
        self.ocp = ocp
        self.workers = max(1, int(workers))
        self._pool: Any = None

    def _ensure_pool(self) -> Any:
        if self._pool is None and self.workers > 1:
            self.ocp.build_solvers()  # before the fork: children inherit them (copy-on-write)
            _WORKER["ocp"] = self.ocp
            self._pool = mp.get_context("fork").Pool(self.workers, initializer=_worker_init)
        return self._pool

    def start(self) -> None:
        """Fork the worker processes now instead of at the first use (nothing with one worker)."""
        self._ensure_pool()

    def solve_many(self, calls: list[dict[str, Any]]) -> list[OCPResult]:
        """``ocp.solve(**call)`` for every call, in the worker processes when there are several
        (a cold solve's IK branches side by side), in input order; each solve is the same
        deterministic computation wherever it runs."""
        pool = self._ensure_pool() if len(calls) > 1 else None
        if pool is None:
            return [self.ocp.solve(**c) for c in calls]
        pending = pool.map_async(_worker_solve, calls, chunksize=1)
        while True:
            try:
                return pending.get(timeout=_POLL_S)
            except mp.TimeoutError:
                continue

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def __enter__(self) -> SampleSolver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def solve(self, prob: SampleProblem, points: np.ndarray, progress: bool = False,
              on_result: Callable[[SampleSolution], None] | None = None
              ) -> tuple[list[SampleSolution], bool]:
        """Solve every point; returns (solutions in input order, interrupted).  Identical points
        (Metropolis-Hastings rejections) are solved once."""
        uniq, inverse = np.unique(np.asarray(points, float), axis=0, return_inverse=True)
        inverse = np.asarray(inverse).ravel()
        items = list(enumerate(uniq))
        done: dict[int, SampleSolution] = {}
        bar = None
        interrupted = False
        try:
            # the workers are forked before tqdm starts its monitor thread (no fork with it alive)
            pool = self._ensure_pool() if len(items) > 2 else None
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=len(items), unit="solve", desc="samples", leave=False)
            if pool is None:
                for i, p in items:
                    r = solve_sample(self.ocp, prob, i, p)
                    done[i] = r
                    if bar is not None:
                        bar.update(1)
            else:
                chunk = max(1, min(16, len(items) // (4 * self.workers)))
                tasks = [(prob, items[k:k + chunk]) for k in range(0, len(items), chunk)]
                for batch in _results(pool.imap_unordered(_worker_run, tasks)):
                    for r in batch:
                        done[r.index] = r
                    if bar is not None:
                        bar.update(len(batch))
        except KeyboardInterrupt:
            interrupted = True
            self.close()
        finally:
            if bar is not None:
                bar.close()
        out = []
        for k, u in enumerate(inverse):
            if int(u) in done:
                r = done[int(u)]
                out.append(SampleSolution(k, r.status, r.reason, r.cost, r.yaw, r.theta,
                                          r.theta_dot, r.theta_ddot, r.iterations, r.solve_time))
        return out, interrupted


# ====================================================================== expected trajectory
@dataclass
class ExpectedTrajectory:
    """x* = E[x~] on the knot grid (Eq. 19-20), from the successful samples (weights renormalised).

    ``theta``, ``theta_dot``, ``theta_ddot`` (K, n); ``yaw_mean`` mean of the sampled base yaws
    (free root: of the sampled quaternions, normalised)
    (for diagnostics; the plan's base path is integrated from x*)."""

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    yaw_mean: np.ndarray
    n_ok: int
    n_failed: int
    failures: list[str]


def expected_trajectory(t: np.ndarray, sols: list[SampleSolution], weights: np.ndarray
                        ) -> ExpectedTrajectory:
    """Weighted mean of the successful samples' joint trajectories (Eq. 20)."""
    ok = [s for s in sols if s.status == "ok"]
    fails = [f"sample {s.index}: {s.status}: {s.reason}" for s in sols if s.status != "ok"]
    if not ok:
        raise RuntimeError("no boundary sample could be solved: " + "; ".join(fails[:3]))
    w = np.array([weights[s.index] for s in ok])
    w = w / w.sum()
    return ExpectedTrajectory(
        t=np.asarray(t), theta=weighted_mean(np.stack([s.theta for s in ok]), w),
        theta_dot=weighted_mean(np.stack([s.theta_dot for s in ok]), w),
        theta_ddot=weighted_mean(np.stack([s.theta_ddot for s in ok]), w),
        yaw_mean=_mean_attitude(np.stack([s.yaw for s in ok]), w),
        n_ok=len(ok), n_failed=len(fails), failures=fails)


def _mean_attitude(att: np.ndarray, w: np.ndarray) -> np.ndarray:
    m = weighted_mean(att, w)
    if m.ndim == 2 and m.shape[1] == 4:  # quaternions (same hemisphere: small spread)
        m = m / np.linalg.norm(m, axis=1, keepdims=True)
    return m


@dataclass
class TrajectoryEvaluation:
    """Inverse dynamics and direct kinematics of a joint trajectory (tau* = Lambda^-1(x*),
    r_e* = Gamma(x*), Sec. 4 after Eq. 20): base pose (K, 3) [x, y, yaw] (free root (K, 7)
    [x, y, z, qx, qy, qz, qw]), joint torques (K, n) [N m], reaction torque about the base COM
    [N m] (free root (K, 3), base axes), end-effector positions (K, dim) [m], cost J (Eq. 14,
    Simpson)."""

    base_pose: np.ndarray
    tau: np.ndarray
    tau_r: np.ndarray
    end_effector: np.ndarray
    cost: float


def evaluate_trajectory(ocp: CaptureOCP, t: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray,
                        theta_ddot: np.ndarray, base_pose0: np.ndarray,
                        nodes: int = 8) -> TrajectoryEvaluation:
    """Base path along the (cubic Hermite) joint path, base angular acceleration and torques from
    the reduced dynamics M~ a + c~ = [0; tau].

    With zero momentum the system COM stays where it is at t0 and the base rate w(theta, dtheta)
    does not depend on the base yaw (rotation invariance, checked by the OCP), so the base yaw is
    the quadrature of w along the spline (Gauss-Legendre, ``nodes`` per knot interval, one mapped
    call) and the base translation follows from the fixed COM; no ODE integration.  Without the
    invariance the yaw is integrated as an ODE (``solve_ivp``).  Free root: ``evaluate_spatial``."""
    if not ocp.dyn.model.planar:
        return evaluate_spatial(ocp, t, theta, theta_dot, theta_ddot, base_pose0, nodes)
    d = ocp.dyn
    n = ocp.n
    t = np.asarray(t, float)
    theta, theta_dot = np.asarray(theta, float), np.asarray(theta_dot, float)
    theta_ddot = np.asarray(theta_ddot, float)
    pose0 = np.asarray(base_pose0, float)
    K = len(t)
    spline = CubicHermiteSpline(t, theta, theta_dot, axis=0)
    dspline = spline.derivative()
    if getattr(ocp, "yaw_invariant", False):
        x, wq = np.polynomial.legendre.leggauss(nodes)
        h = np.diff(t)
        ts = (t[:-1, None] + h[:, None] * (x[None, :] + 1) / 2).ravel()
        m = len(ts)
        wn = np.asarray(ocp.f_w.map(m)(np.zeros((1, m)), spline(ts).T, dspline(ts).T)).reshape(
            K - 1, nodes)
        yaw = pose0[2] + np.r_[0.0, np.cumsum(h / 2 * (wn @ wq))]
        rc = np.asarray(d.f_com(np.r_[pose0, theta[0]])).ravel()
        g = np.asarray(d.f_com.map(K)(np.vstack([np.zeros((2, K)), yaw, theta.T]))).T
        pose = np.column_stack([rc[None, :2] - g[:, :2], yaw])
    else:
        f_vb = d.f_base_velocity

        def rhs(tt: float, pose: np.ndarray) -> np.ndarray:
            q = np.r_[pose, spline(tt)]
            return np.asarray(f_vb(q, dspline(tt), np.zeros(3))).ravel()

        sol = solve_ivp(rhs, (t[0], t[-1]), pose0, t_eval=t, rtol=1e-10, atol=1e-12,
                        method="DOP853")
        pose = sol.y.T
    yaw = pose[:, 2]
    w = np.asarray(ocp.f_w.map(K)(yaw, theta.T, theta_dot.T)).ravel()
    fdyn = ocp.f_dyn.map(K)
    Q0 = np.asarray(fdyn(yaw, theta.T, w, theta_dot.T, np.vstack([np.zeros(K), theta_ddot.T])))
    Q1 = np.asarray(fdyn(yaw, theta.T, w, theta_dot.T, np.vstack([np.ones(K), theta_ddot.T])))
    alpha = -Q0[0] / (Q1[0] - Q0[0])  # the base row of M~ a + c~ = 0 is affine in alpha
    tau = (Q0[1:] + alpha * (Q1[1:] - Q0[1:])).T.reshape(K, n)
    ee = np.asarray(ocp.kin.f_ee_fixed_base.map(K)(theta.T, pose.T)).T.reshape(K, ocp.kin.dim)
    tau_r = ocp.I0 * alpha
    tr2 = tau_r**2
    h2 = t[2] - t[0] if K >= 3 else 0.0
    cost = float(np.sum(h2 / 6 * (tr2[0:-1:2] + 4 * tr2[1::2] + tr2[2::2]))) if K >= 3 else 0.0
    return TrajectoryEvaluation(pose, tau, tau_r, ee, cost)


def evaluate_spatial(ocp: Any, t: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray,
                     theta_ddot: np.ndarray, base_pose0: np.ndarray,
                     substeps: int = 8) -> TrajectoryEvaluation:
    """Free root: the base attitude integrated in 3-D from zero momentum along the cubic Hermite
    joint path, the base rate w_b(theta, dtheta) (base axes; it does not depend on the attitude,
    rotation invariance checked by the OCP), quaternion kinematics dq/dt = q (x) [w_b / 2; 0] by
    classical Runge-Kutta with ``substeps`` steps per knot interval (all rates in one mapped
    call); base translation from the fixed system COM; torques and tau_r (base axes) by the
    inverse dynamics of the OCP."""
    from .rotations import quat_multiply

    t = np.asarray(t, float)
    theta, theta_dot = np.asarray(theta, float), np.asarray(theta_dot, float)
    theta_ddot = np.asarray(theta_ddot, float)
    pose0 = np.asarray(base_pose0, float)
    K = len(t)
    spline = CubicHermiteSpline(t, theta, theta_dot, axis=0)
    dspline = spline.derivative()
    hs = np.diff(t) / substeps
    starts = (t[:-1, None] + hs[:, None] * np.arange(substeps)[None, :]).ravel()
    hstep = np.repeat(hs, substeps)
    ts = np.column_stack([starts, starts + hstep / 2, starts + hstep]).ravel()
    m = len(ts)
    wb = np.asarray(ocp.f_w.map(m)(spline(ts).T, dspline(ts).T)).T.reshape(-1, 3, 3)

    def rate(q: np.ndarray, w: np.ndarray) -> np.ndarray:
        return 0.5 * quat_multiply(q, np.r_[w, 0.0])

    quat = np.zeros((K, 4))
    q = pose0[3:7] / np.linalg.norm(pose0[3:7])
    quat[0] = q
    for i in range(len(starts)):
        h = hstep[i]
        w0, wm, w1 = wb[i]
        k1 = rate(q, w0)
        k2 = rate(q + h / 2 * k1, wm)
        k3 = rate(q + h / 2 * k2, wm)
        k4 = rate(q + h * k3, w1)
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = q / np.linalg.norm(q)
        if (i + 1) % substeps == 0:
            quat[(i + 1) // substeps] = q
    rc = np.asarray(ocp.dyn.f_com(np.r_[pose0, theta[0]])).ravel()
    g = np.asarray(ocp.dyn.f_com.map(K)(np.vstack([np.zeros((3, K)), quat.T, theta.T]))).T
    pose = np.column_stack([rc[None, :] - g, quat])
    _, _, tau, tau_r = (np.asarray(x) for x in ocp.f_inverse.map(K)(theta.T, theta_dot.T,
                                                                     theta_ddot.T))
    ee = np.asarray(ocp.kin.f_ee_fixed_base.map(K)(theta.T, pose.T)).T.reshape(K, ocp.kin.dim)
    tr2 = np.sum(tau_r**2, axis=0)
    h2 = t[2] - t[0] if K >= 3 else 0.0
    cost = float(np.sum(h2 / 6 * (tr2[0:-1:2] + 4 * tr2[1::2] + tr2[2::2]))) if K >= 3 else 0.0
    return TrajectoryEvaluation(pose, tau.T, tau_r.T, ee, cost)


def attitude_change(base_pose: np.ndarray) -> np.ndarray:
    """Per row: the base attitude change from the first row [rad]; planar |yaw - yaw0|, free
    root the rotation angle of R0(t0)^T R0(t) (2 acos |<q0, q>|)."""
    base_pose = np.asarray(base_pose, float)
    if base_pose.shape[1] == 3:
        return np.abs(base_pose[:, 2] - base_pose[0, 2])
    q = base_pose[:, 3:7] / np.linalg.norm(base_pose[:, 3:7], axis=1, keepdims=True)
    c = np.clip(np.abs(q @ q[0]), 0.0, 1.0)
    return 2 * np.arccos(c)


@dataclass
class StochasticResult:
    """Result of the sampled plan: x*, its evaluation, the samples and timings [s]."""

    status: str
    reason: str
    expected: ExpectedTrajectory | None
    evaluation: TrajectoryEvaluation | None
    samples: SampleSet
    solutions: list[SampleSolution]
    interrupted: bool
    wall_time: float
    solves: int


def stochastic_plan(ocp: CaptureOCP, nominal: OCPResult, dist: BoundaryDistribution,
                    theta_ref: np.ndarray, base_pose0: np.ndarray, horizon: float,
                    sampler: str = "qmc", n: int = 64, seed: int = 0, workers: int = 1,
                    progress: bool = False, solver: SampleSolver | None = None,
                    theta_dot0: np.ndarray | None = None, solve_kw: dict | None = None,
                    **sampler_kw: Any) -> StochasticResult:
    """Eq. 18-20: draw boundary samples, solve one OCP per sample, return x* and tau*, r_e*.
    ``nominal`` is the solution at the distribution's mean (``theta_ref``, ``dist.mean``); a
    sample at the mean is given it.  ``theta_dot0``: joint rates at t0 [rad/s] shared by every
    sample (None: zero)."""
    t0 = time.perf_counter()
    samples = draw(sampler, dist, n, seed, **sampler_kw)
    prob = SampleProblem(np.asarray(theta_ref, float), np.asarray(base_pose0, float), horizon,
                         nominal, None if theta_dot0 is None else np.asarray(theta_dot0, float),
                         dict(solve_kw or {}), nominal_point=np.asarray(dist.mean, float))
    own = solver is None
    solver = solver or SampleSolver(ocp, workers)
    try:
        sols, interrupted = solver.solve(prob, samples.points, progress=progress)
    finally:
        if own:
            solver.close()
    solves = len(np.unique(samples.points, axis=0))
    try:
        ex = expected_trajectory(nominal.t, sols, samples.weights)
    except RuntimeError as exc:  # nothing solved: say "interrupted" when that is why
        status, reason = ("interrupted", f"interrupted: 0 of {len(samples.points)} samples "
                          "solved") if interrupted else ("failed", str(exc))
        return StochasticResult(status, reason, None, None, samples, sols, interrupted,
                                time.perf_counter() - t0, solves)
    if interrupted:
        status, reason = "interrupted", f"interrupted: {len(sols)} of {len(samples.points)} " \
                                        "samples solved"
    elif ex.n_failed and sampler == "sigma":
        status, reason = "ok", f"{ex.n_failed} sigma points failed (weights renormalised)"
    else:
        status, reason = "ok", f"{ex.n_failed} samples failed" if ex.n_failed else ""
    ev = evaluate_trajectory(ocp, ex.t, ex.theta, ex.theta_dot, ex.theta_ddot, base_pose0)
    return StochasticResult(status, reason, ex, ev, samples, sols, interrupted,
                            time.perf_counter() - t0, solves)


# ====================================================================== planner facade
def _summary_arrays(ocp: CaptureOCP, theta: np.ndarray, tau: np.ndarray, base_pose: np.ndarray,
                    ee: np.ndarray, r_ef: np.ndarray) -> tuple[float, list[float], list[bool]]:
    att = float(np.max(attitude_change(base_pose)))
    err = np.abs(ee[-1] - np.asarray(r_ef, float)[:ocp.kin.dim]).tolist()
    sat = (np.max(np.abs(tau), axis=0) >= (1 - 1e-3) * ocp.effort).tolist()
    return att, err, sat


def build_plan(ocp: CaptureOCP, theta0: np.ndarray, r_ef: np.ndarray, horizon: float,
               capture: Any, base_pose0: np.ndarray | None = None, samples: int = 0,
               sampler: str = "qmc", seed: int = 0, sigma_initial: Sequence[float] = (0.02, 0.02),
               sigma_final: Sequence[float] = (0.02, 0.02), workers: int = 1,
               progress: bool = False, solver: SampleSolver | None = None,
               nominal: OCPResult | None = None, theta_dot0: np.ndarray | None = None,
               setup_time: float = 0.0, t_start: float | None = None,
               solve_kw: dict | None = None) -> Any:
    """Nominal OCP (all IK branches) and, with ``samples`` > 0 or sampler 'sigma', the expected
    trajectory over the uncertain boundaries; returns a ``plan.Plan`` (status in its summary).
    ``capture`` is a ``plan.CaptureInfo``; ``theta0``, ``theta_dot0`` are the measured joint
    angles [rad] and rates [rad/s] at t0 (rates None: zero).  ``setup_time`` [s] (one-time solver
    construction) is reported as ``summary.setup_time_s``; ``summary.solve_time_s`` counts from
    ``t_start`` (``time.perf_counter()``; default: now, so a nominal given by the caller is
    included only when the caller passes its own start time).  ``solve_kw``: extra boundary data
    of the spatial OCP (``grasp_velocity``, ``grasp_axis``)."""
    from .plan import Plan, PlanSummary

    t_start = time.perf_counter() if t_start is None else t_start
    pose0 = ocp.dyn.default_base_pose() if base_pose0 is None or len(base_pose0) == 0 \
        else np.asarray(base_pose0, float)
    n, dim = ocp.n, ocp.kin.dim
    nbq = ocp.dyn.model.base_nq
    if nominal is None or not nominal.ok:
        nominal, _ = ocp.solve_branches(theta0, r_ef, horizon, pose0, theta_dot0,
                                        **(solve_kw or {}))
    use_sampling = samples > 0  # sigma: any samples > 0 means 2d+1 points
    n_used = 0
    label = "none"
    extra: dict[str, Any] = {"nominal": nominal}

    def failed(status: str, reason: str) -> Plan:
        z = np.zeros((0, n))
        return Plan(np.zeros(0), z, z, z, z, np.zeros((0, nbq)), np.zeros((0, dim)), capture,
                    PlanSummary(math.inf, math.inf, [math.nan] * dim, [False] * n,
                                time.perf_counter() - t_start, n_used, label,
                                f"{status}: {reason}", setup_time), extra=extra)

    if not nominal.ok:
        return failed(nominal.status, nominal.reason)
    if not use_sampling:
        q = nominal.q
        ee = np.array([ocp.kin.position_fixed_base(q[k, nbq:], q[k, :nbq]) for k in range(len(q))])
        att, err, sat = _summary_arrays(ocp, nominal.theta, nominal.tau, q[:, :nbq], ee, r_ef)
        return Plan(nominal.t, nominal.theta, nominal.theta_dot, nominal.theta_ddot, nominal.tau,
                    q[:, :nbq].copy(), ee, capture,
                    PlanSummary(nominal.cost, att, err, sat, time.perf_counter() - t_start, 0,
                                "none", "ok", setup_time), tau_interpolation="linear", extra=extra)
    r_e0 = ocp.kin.position_fixed_base(theta0, pose0)
    dist = BoundaryDistribution.create(r_e0, r_ef, sigma_initial, sigma_final, dim)
    res = stochastic_plan(ocp, nominal, dist, theta0, pose0, horizon, sampler, samples, seed,
                          workers, progress, solver, theta_dot0=theta_dot0, solve_kw=solve_kw)
    n_used, label = len(res.samples.points), sampler
    extra.update(stochastic=res)
    if res.expected is None or res.evaluation is None:
        return failed(res.status, res.reason)
    ex, ev = res.expected, res.evaluation
    tau = np.clip(ev.tau, -ocp.effort, ocp.effort)
    att, err, sat = _summary_arrays(ocp, ex.theta, tau, ev.base_pose, ev.end_effector, r_ef)
    status = "ok" if res.status == "ok" else f"{res.status}: {res.reason}"
    extra.update(reason=res.reason, tau_clip=float(np.max(np.abs(tau - ev.tau))))
    return Plan(ex.t, ex.theta, ex.theta_dot, ex.theta_ddot, tau, ev.base_pose, ev.end_effector,
                capture, PlanSummary(ev.cost, att, err, sat, time.perf_counter() - t_start, n_used,
                                     label, status, setup_time), tau_interpolation="linear",
                extra=extra)
