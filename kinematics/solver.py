"""Nonlinear least squares over the active parameters: Levenberg–Marquardt with the analytic Jacobian, a robust
loss and priors (MAP).

Minimises, over the active parameters x [SI],

    F(x) = Σ_k ρ(|e_k(x)|) + ½ σ_ref² |p(x)|²

- ``e_k = p_model − p_measured`` [m], one 3D error per target observation; ρ the Huber loss on its norm with
  threshold ``huber_k · σ̂`` (σ̂ a robust per-axis scale of the errors), by iteratively reweighted least squares
  (the weights ρ'(e)/e make ``JᵀWr`` the exact gradient of Σρ); without ``robust``, ρ(e) = ½e²;
- ``p(x)`` the registry's prior and penalty rows (:meth:`kinematics.params.Registry.prior_rows`, dimensionless),
  weighed against the measurements by a reference σ per axis of a reading, ``σ_ref``: ``SolveOptions.sigma_ref``
  when given (the known tracker noise), else the noise σ estimated from the fit's own residuals. The rows are
  stacked under the measurement rows: the problem is an ordinary least-squares problem on the augmented system;
- Marquardt scaling (the damping acts on diag(JᵀWJ + σ_ref²GᵀG)), so parameters of any unit are treated alike,
  starting nearly undamped (a refit from a converged model is a Gauss–Newton solve) with Nielsen's update;
- passes: within a pass the Huber threshold, the outlier set and σ_ref are frozen, so the objective is fixed and
  its decrease is a valid stopping rule; after a pass, readings beyond ``outlier_k · σ̂`` are flagged by pose and
  target (weight 0), σ̂ and σ_ref are re-estimated, and another pass runs only if one of them changed;
- stopping: a pass has converged when the last step moved the parameters by less than ``step_tol`` of their own
  σ (its length in the metric of the normal matrix over the errors' current σ̂), or the cost stopped falling
  (``tol``);
- identifiability first (:mod:`kinematics.identifiability`) on the augmented Jacobian: a parameter the data cannot
  tell apart but a prior pins is determined and stays free; dependent parameters are named and fixed;
- σ and correlations from the posterior covariance ``(JᵀJ/σ_n² + GᵀG)⁻¹`` (σ_n = ``sigma_ref`` when given, else
  the residual estimate); the effective number of parameters is the trace of the hat matrix (``n_effective``,
  for BIC and the degrees of freedom of σ̂);
- a progress callback ``(iteration, cost, step)`` and cancellation through ``should_stop()``.

The MAP least squares (ρ(e) = ½e², gross errors beyond 6 robust σ left out, :func:`map_objective`) has two more
damped steps here, for fits from a linearisation shared by many models (the diagnosis' candidates,
:mod:`kinematics.diagnosis.fit`): :func:`ladder_step`, one Gauss–Newton step on a :class:`kinematics.crossval.System`
damped along a fixed ladder of λ until it lowers the objective, which says whether the step was linear; and
:func:`geodesic_fit`, Levenberg–Marquardt with geodesic acceleration to convergence.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse

from .crossval import System, cholesky_solver, linearise, normal_of
from .errors import CockpitError
from .identifiability import Identifiability, correlations, fix_unidentifiable, upper_pairs
from .measurements import Dataset
from .model import FlexibleModel
from .params import Registry
from .residuals import Residuals, residuals
from .transforms import Array
from .validation import gross_errors, rss_of

CHI3_MEDIAN = 1.5382
"""Median of a χ₃ variable: the median 3D error norm is 1.538 σ per axis for Gaussian noise."""


class Cancelled(CockpitError):
    """The run was cancelled through ``should_stop``; the model keeps its values from before the run."""


Progress = Callable[[int, float, float], None]


@dataclass
class SolveOptions:
    max_iterations: int = 100
    """Cap on the iterations of one solve (all passes together)."""
    tol: float = 1e-10
    """A pass stops when the relative cost decrease (achieved, or promised by the linear model) falls below this."""
    step_tol: float = 0.02
    """A pass stops when a step moves the parameters by less than this many of their own σ (the step's length in
    the metric of the normal matrix over σ̂²: it changes χ² by ~step_tol², far below anything a test can see)."""
    robust: bool = True
    huber_k: float = 3.0
    outlier_k: float = 6.0
    outlier_floor: float = 1e-4
    """No reading closer than this [m] is flagged an outlier."""
    identifiability: bool = True
    rank_tol: float = 1e-7
    sigma_ref: float | None = None
    """Known σ per axis of a reading [m]: weighs priors and penalties against the measurements and scales the
    posterior covariance. None: estimated from the fit's residuals (re-estimated after each pass)."""
    max_passes: int = 4
    """Cap on the passes (outlier flagging, re-estimation of σ̂ and σ_ref between them)."""
    damping: float = 1e-6
    """Marquardt's λ (relative to the normal matrix' diagonal) of the first step, and the most a pass starts with:
    a start at or next to a fit (the diagnosis' chosen candidate, walked to its least-squares fit) takes its
    Gauss–Newton steps from the first with a smaller one, where 1e-6 holds back the near-dependent directions for
    a dozen steps."""


@dataclass
class SolveResult:
    cost: float
    """F at the end [m²]: ½ Σ ρ-weighted squares of the inliers plus ½ σ_ref² |prior rows|²."""
    rms: float
    """RMS 3D error of the inlier readings [m]."""
    iterations: int
    converged: bool
    sigma_hat: float
    """Estimated per-axis noise σ of a reading [m] (residuals of the inliers over their degrees of freedom)."""
    outliers: list[tuple[str, str, float]]
    """(pose, target, 3D error [m]) of flagged readings."""
    identifiability: Identifiability | None
    fixed: list[str]
    _correlations: list[dict] | Callable[[], list[dict]] = field(default_factory=list, repr=False)
    """The strongest correlations, or what works them out from the posterior when first read (:attr:`correlations`)."""
    history: list[tuple[int, float, float]] = field(default_factory=list)
    n_effective: float = 0.0
    """Effective number of fitted parameters: trace of the hat matrix (= the active count without priors)."""
    sigma_ref: float = float("nan")
    """σ per axis [m] the priors were weighed with (given or estimated); nan without priors."""
    passes: int = 0
    """Passes run (each: a fit with frozen weights' threshold, outlier set and σ_ref)."""
    evaluations: int = 0
    """Residual + Jacobian evaluations (the start point's included)."""

    @property
    def correlations(self) -> list[dict]:
        """The strongest correlations of the fitted parameters (``a``, ``b``, ``correlation``), from the posterior
        covariance (worked out when first read: the diagnosis' refits never ask)."""
        if callable(self._correlations):
            self._correlations = self._correlations()
        return self._correlations


def _median(x: Array) -> float:
    """np.median of a 1-D array, without its overheads (solve asks at every iteration)."""
    h = len(x) // 2
    if len(x) % 2:
        return float(np.partition(x, h)[h])
    p = np.partition(x, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2)


def _norms3(r: Array) -> Array:
    """The 3D error norm of each reading from the stacked residuals (K·3,)."""
    x, y, z = r[0::3], r[1::3], r[2::3]
    return np.sqrt(x * x + y * y + z * z)  # np.linalg.norm(r.reshape(-1, 3), axis=1): the same sums, in its order


def _robust_scale(e3: Array) -> float:
    """A robust σ per axis from 3D error norms (median of a χ₃ variable is 1.538 σ)."""
    return _median(e3) / CHI3_MEDIAN if len(e3) else 0.0


class _Objective:
    """The fixed objective of one pass: Huber threshold, outlier mask and σ_ref frozen."""

    def __init__(self, reg: Registry, opts: SolveOptions, mask: np.ndarray, scale: float, sigma_ref: float):
        self.reg, self.mask, self.s_ref = reg, mask, sigma_ref
        self.flagged = bool(mask.any())
        self.robust = opts.robust
        self.k = opts.huber_k * max(scale, 1e-12) * CHI3_MEDIAN  # threshold on the 3D error norm [m]
        self.has_prior = reg.has_prior

    def weights(self, e3: Array) -> Array:
        """IRLS weights per reading: ρ'(e)/e (1 inside the Huber threshold), 0 for flagged outliers."""
        w = np.where(e3 <= self.k, 1.0, self.k / np.maximum(e3, 1e-300)) if self.robust else np.ones(len(e3))
        if self.flagged:
            w[self.mask] = 0.0
        return w

    def inliers(self, e3: Array) -> Array:
        """The 3D errors of the readings not flagged."""
        return e3[~self.mask] if self.flagged else e3

    def cost(self, e3: Array, pr: Array) -> float:
        if self.robust:
            rho = np.where(e3 <= self.k, 0.5 * e3**2, self.k * e3 - 0.5 * self.k**2)
        else:
            rho = 0.5 * e3**2
        return float(np.sum(self.inliers(rho))) + (0.5 * self.s_ref**2 * float(pr @ pr) if len(pr) else 0.0)


def _noise_sigma(r: Array, inl: np.ndarray, p_eff: float) -> float:
    """σ per axis [m] from the inlier residuals over their degrees of freedom."""
    n_in = int(inl.sum())
    dof = max(3 * n_in - p_eff, 1.0)
    r3 = r.reshape(-1, 3)
    return float(np.sqrt(np.sum((r3 if n_in == len(r3) else r3[inl]) ** 2) / dof))


def posterior(J: Array, G: Array, sigma_n: float, JtJ: Array | None = None) -> tuple[Array, float]:
    """Posterior covariance ``(JᵀJ/σ_n² + GᵀG)⁻¹`` [SI²] and the effective number of parameters.

    ``J`` (m, P) the measurement Jacobian [m/SI], ``G`` (m_p, P) the prior rows' Jacobian [1/SI], ``σ_n`` the noise σ
    per axis [m]; ``JtJ``: ``JᵀJ`` when the caller has it. The effective number is the trace of the hat matrix,
    tr(H⁻¹ JᵀJ/σ_n²) (P without priors). Raises ``np.linalg.LinAlgError`` when the normal matrix is singular.
    """
    D = (_gram(J) if JtJ is None else JtJ) / sigma_n**2
    H = D + G.T @ G if len(G) else D
    c, info = scipy.linalg.lapack.dpotrf(H, lower=0, clean=0)
    inv, info_i = scipy.linalg.lapack.dpotri(c, lower=0, overwrite_c=1) if info == 0 else (c, 1)
    if info_i == 0:  # the inverse from the Cholesky factor (its upper triangle, mirrored)
        iu, ju = upper_pairs(len(inv))
        inv[ju, iu] = inv[iu, ju]
        cov = inv
    else:  # numerically semi-definite: the general inverse, as it comes
        cov = np.asarray(np.linalg.inv(H), dtype=float)
    return cov, float(np.sum(cov * D))  # tr(cov·D), both symmetric


def _gram(J: Array) -> Array:
    """JᵀJ, by the compiled kernel when ``J`` is large and mostly zeros (a fine table's columns: two knots of each
    joint per pose; :func:`kinematics.crossval.fold_grams`)."""
    return normal_of(J, np.zeros(J.shape[0]))[0]


def _normal(J: Array, r: Array, w: Array, G: Array, pr: Array, s_ref: float,
            JtJ: Array | None = None) -> tuple[Array, Array, Array]:
    """Gauss–Newton normal matrix and gradient of the pass objective: (JᵀWJ + σ_ref²GᵀG, JᵀWr + σ_ref²Gᵀp), and
    JᵀWJ alone. ``JtJ``: the unweighted ``JᵀJ`` when the caller has it (then JᵀWJ is it less the rows whose
    weight is below 1, when those are few)."""
    low = np.flatnonzero(w < 1.0)
    if JtJ is not None and 4 * len(low) < len(w):
        D = JtJ.copy()
        if len(low):
            rows = (3 * low[:, None] + np.arange(3)).reshape(-1)
            D -= _gram(J[rows] * np.sqrt(np.repeat(1.0 - w[low], 3))[:, None])
        g = J.T @ (r * np.repeat(w, 3)) if len(low) else J.T @ r
    elif not len(low):
        D, g = normal_of(J, r)
    else:
        D, g = normal_of(J, r, np.repeat(w, 3))
    A = D
    if len(pr):
        A = D + s_ref**2 * _gram(G)  # a table's smoothness rows: three non-zeros each
        g = g + s_ref**2 * (G.T @ pr)
    return A, g, D


def _identify(model: FlexibleModel, data: Dataset, opts: SolveOptions) -> tuple[Identifiability | None, list[str],
                                                                              _Run | None]:
    """solve's rank analysis at the start point: the analysis, the parameters it fixed, the start point (r, J, JᵀJ)
    reduced to the parameters that stay."""
    reg = model.registry
    ident = None
    fixed: list[str] = []
    first: _Run | None = None
    if opts.identifiability and reg.active.any():
        res0 = residuals(model, data)
        assert res0.J is not None
        JtJ = _gram(res0.J)  # the normal matrix serves the analysis and the first step
        s0 = opts.sigma_ref or max(_robust_scale(_norms3(res0.r)), 1e-9)
        ident, fixed = fix_unidentifiable(reg, res0.J, s0, opts.rank_tol, gram=JtJ)
        k = ident.keep
        first = _Run(res0.r, res0.J[:, k], _norms3(res0.r), JtJ.take(k, axis=0).take(k, axis=1))  # what stays
    return ident, fixed, first


@dataclass
class _Step:
    """The outcome of one damped Gauss-Newton step of solve (the new point's residuals when it improved)."""
    step: Array
    lam: float
    nu: float
    mahal: float = 0.0
    evaluations: int = 0
    new: tuple[Array, Array, Array, Array] | None = None
    """The new point when the step lowered the cost: residuals, Jacobian, 3D errors, prior rows."""
    cost: float = float("nan")
    rel: float = float("nan")


def _damped_step(model: FlexibleModel, data: Dataset, obj: _Objective, opts: SolveOptions, A: Array, g: Array,
                 dA: Array, lam: float, nu: float, cost: float, pr: Array, sigma_now: float) -> _Step:
    """Levenberg-Marquardt: raise the damping until a step lowers the cost (kept in the registry), or converge."""
    reg = model.registry
    out = _Step(step=np.zeros(len(g)), lam=lam, nu=nu)
    n = len(g)
    for _inner in range(20):
        M = A.copy(order="F")  # the layout LAPACK works in (else the wrapper copies it once more)
        M.flat[:: n + 1] += out.lam * dA
        c, info = scipy.linalg.lapack.dpotrf(M, lower=0, clean=0, overwrite_a=1)  # what cho_factor runs
        if info == 0:
            x, info = scipy.linalg.lapack.dpotrs(c, g, lower=0)
        if info != 0:
            out.lam = max(out.lam * 10, 1e-8)
            continue
        out.step = -x
        step = out.step
        As = A @ step
        # the decrease the quadratic model promises; below tol the pass has converged
        predicted = float(-(g @ step + 0.5 * step @ As))
        # the step's length in units of the parameters' σ (σ per axis: the errors' robust scale now)
        out.mahal = float(np.sqrt(max(float(step @ As), 0.0))) / sigma_now
        if predicted <= opts.tol * cost or (out.mahal < opts.step_tol and out.lam < 1e-3):
            break  # converged: a (nearly undamped) step this small is not worth an evaluation
        x_old = reg.get_active()
        reg.set_active(x_old + step)
        out.evaluations += 1
        new = residuals(model, data)
        assert new.J is not None
        e3n = _norms3(new.r)
        prn = reg.prior_rows()[0] if len(pr) else pr
        new_cost = obj.cost(e3n, prn)
        if np.isfinite(new_cost) and new_cost < cost:
            actual = cost - new_cost
            rho = actual / max(predicted, 1e-300)
            out.lam = max(out.lam * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)
            out.nu = 2.0
            out.rel = actual / max(cost, 1e-300)
            out.new, out.cost = (new.r, new.J, e3n, prn), new_cost
            break
        reg.set_active(x_old)
        out.lam = max(out.lam * out.nu, 1e-4)  # a rejected step: damp for real
        out.nu *= 2
    return out


def _rescale(opts: SolveOptions, obj: _Objective, r: Array, J: Array, G: Array, e3: Array, mask: np.ndarray,
             scale: float, s_ref: float, n_eff: float,
             n_obs: int) -> tuple[bool, np.ndarray, float, float, float]:
    """Between solve's passes: flag outliers, re-estimate the scales; whether anything changed, and the new values."""
    new_mask = mask
    new_scale = scale
    if opts.robust:
        new_scale = max(_robust_scale(e3[~mask]), 1e-9)
        thr = max(opts.outlier_k * new_scale * CHI3_MEDIAN, opts.outlier_floor)
        new_mask = e3 > thr
    changed = bool((new_mask != mask).any()) or abs(new_scale / scale - 1) > 0.1
    new_s_ref = s_ref
    if obj.has_prior and opts.sigma_ref is None:
        try:
            n_eff = posterior(J.reshape(n_obs, 3, -1)[~new_mask].reshape(-1, J.shape[1]), G, s_ref)[1]
        except np.linalg.LinAlgError:
            pass
        new_s_ref = _noise_sigma(r, ~new_mask, n_eff)
        changed = changed or abs(new_s_ref / s_ref - 1) > 0.02
    return changed, new_mask, new_scale, new_s_ref, n_eff


def _statistics(reg: Registry, opts: SolveOptions, r: Array, J: Array, e3: Array, mask: np.ndarray, s_ref: float,
                n_obs: int, JtJ: Array | None = None) -> tuple[float, float, float, Callable[[], list[dict]] | list[dict]]:
    """solve's statistics on the inliers (σ of each parameter into the registry, from the posterior): RMS, noise
    σ, effective parameter count, strongest correlations. ``JtJ``: the inliers' ``JᵀJ`` when the caller has it."""
    inl = ~mask
    e_in = e3 if not mask.any() else e3[inl]
    rms = float(np.sqrt(np.mean(e_in**2))) if len(e_in) else float("nan")
    n_par = int(reg.active.sum())
    pr, G = reg.prior_rows()
    corr: Callable[[], list[dict]] | list[dict] = []
    reg.sigma[:] = np.nan
    reg.covariance = None
    n_eff = float(n_par)
    sig = _noise_sigma(r, inl, n_eff)
    if n_par:
        Ji = J if inl.all() else J.reshape(n_obs, 3, -1)[inl].reshape(-1, n_par)
        D = Ji.T @ Ji if JtJ is None else JtJ
        try:
            if len(pr):
                s_n = opts.sigma_ref or s_ref
                cov, n_eff = posterior(Ji, G, s_n, D)
                sig = _noise_sigma(r, inl, n_eff)
                if opts.sigma_ref is None:  # the noise σ estimated with the effective degrees of freedom
                    cov, n_eff = posterior(Ji, G, sig, D)
            else:
                cov, n_eff = posterior(Ji, G, opts.sigma_ref or sig, D)
            reg.sigma[reg.active] = np.sqrt(np.maximum(cov.diagonal(), 0.0))
            reg.covariance = (tuple(reg.params[i].name for i in reg.active_indices.tolist()), cov)
            corr = functools.partial(correlations, cov, [reg.params[i].name for i in reg.active_indices.tolist()])
        except np.linalg.LinAlgError:
            pass
    return rms, sig, n_eff, corr


@dataclass
class _Run:
    """The state of one solve: the current point (residuals, Jacobian, 3D errors), the last normal matrix's data
    part ``D`` = JᵀWJ with the weights ``w`` it was formed with, the unweighted ``JtJ`` at this point when known,
    and the counters."""
    r: Array
    J: Array
    e3: Array
    JtJ: Array | None = None
    D: Array | None = None
    w: Array | None = None
    lam: float = 1e-6
    cost: float = float("nan")
    iterations: int = 0
    evaluations: int = 1
    converged: bool = False
    history: list[tuple[int, float, float]] = field(default_factory=list)


def _pass(model: FlexibleModel, data: Dataset, opts: SolveOptions, obj: _Objective, run: _Run,
          progress: Progress | None, should_stop: Callable[[], bool] | None) -> None:
    """One pass of solve (frozen Huber threshold, outlier set and σ_ref): damped Gauss-Newton steps until
    converged or out of iterations; ``run`` carries the point and the counters across passes."""
    reg = model.registry
    pr, G = reg.prior_rows()
    run.w = w = obj.weights(run.e3)
    run.cost = obj.cost(run.e3, pr)
    run.converged = False
    nu = 2.0
    A, g, run.D = _normal(run.J, run.r, w, G, pr, obj.s_ref, run.JtJ)
    while run.iterations < opts.max_iterations:
        if should_stop is not None and should_stop():
            raise Cancelled("calibration cancelled")
        run.iterations += 1
        dA = A.diagonal().copy()
        dA[dA <= 0] = 1.0
        st = _damped_step(model, data, obj, opts, A, g, dA, run.lam, nu, run.cost, pr,
                          max(_robust_scale(obj.inliers(run.e3)), 1e-9))
        run.lam, nu, run.evaluations = st.lam, st.nu, run.evaluations + st.evaluations
        if st.new is not None:
            (run.r, run.J, run.e3, pr), run.JtJ, run.cost = st.new, None, st.cost
            run.w = w = obj.weights(run.e3)
            A, g, run.D = _normal(run.J, run.r, w, G, pr, obj.s_ref)
        sd = st.step * np.sqrt(dA)
        step_norm = float(np.sqrt(sd.dot(sd))) if st.new is not None else 0.0  # np.linalg.norm(sd)
        run.history.append((run.iterations, run.cost, step_norm))
        if progress is not None:
            progress(run.iterations, run.cost, step_norm)
        if st.new is None or st.mahal < opts.step_tol or st.rel < opts.tol:
            run.converged = True
            break


def solve(model: FlexibleModel, data: Dataset, opts: SolveOptions | None = None,
          progress: Progress | None = None, should_stop: Callable[[], bool] | None = None) -> SolveResult:
    """Fit the model's active parameters to ``data`` in place; σ of each fitted parameter goes to the registry."""
    opts = opts or SolveOptions()
    reg = model.registry
    saved = (reg.values.copy(), reg.active.copy())
    n_obs = data.n_obs
    ident, fixed, run0 = _identify(model, data, opts)
    mask = np.zeros(n_obs, dtype=bool)
    passes = 0
    s_ref_used = float("nan")
    n_eff = float(reg.active.sum())
    try:
        if run0 is None:
            res = residuals(model, data)
            assert res.J is not None
            run0 = _Run(res.r, res.J, _norms3(res.r))
        run = run0
        run.lam = opts.damping
        scale = max(_robust_scale(run.e3), 1e-9)
        s_ref = opts.sigma_ref or _noise_sigma(run.r, ~mask, n_eff)
        while passes < opts.max_passes and run.iterations < opts.max_iterations:
            passes += 1
            obj = _Objective(reg, opts, mask, scale, s_ref)
            s_ref_used = s_ref if obj.has_prior else float("nan")
            _pass(model, data, opts, obj, run, progress, should_stop)
            # between passes: flag outliers, re-estimate the scales; another pass only if something changed
            changed, new_mask, new_scale, new_s_ref, n_eff = _rescale(opts, obj, run.r, run.J, reg.prior_rows()[1],
                                                                      run.e3, mask, scale, s_ref, n_eff, n_obs)
            if not changed:
                break
            mask, scale, s_ref = new_mask, new_scale, new_s_ref
            run.lam = min(run.lam, opts.damping)
    except Cancelled:
        reg.values[:], reg.active[:] = saved
        raise
    # Statistics on the inliers; σ from the posterior (the last normal matrix is theirs when every inlier weighed 1)
    w = run.w
    same = w is not None and bool(np.array_equal(w, np.where(mask, 0.0, 1.0)))
    rms, sig, n_eff, corr = _statistics(reg, opts, run.r, run.J, run.e3, mask, s_ref, n_obs,
                                        run.D if same else None)
    outliers = [(data.pose_ids[data.obs_pose[k]], data.target_names[data.obs_target[k]], float(run.e3[k]))
                for k in np.flatnonzero(mask)]
    return SolveResult(run.cost, rms, run.iterations, run.converged, sig, outliers, ident, fixed, corr, run.history,
                       n_effective=n_eff, sigma_ref=s_ref_used, passes=passes, evaluations=run.evaluations)


# ---------------------------------------------------------------------------------------------- MAP least squares
DAMPING = (1e-6, 1e-4, 1e-2, 1.0)
"""Marquardt's λ (on diag of the normal matrix) a candidate's step tries in turn until it lowers the objective."""


LINEAR_TOL = 1e-3
"""A candidate's fit has converged when the training RSS a step reaches is within this fraction of the RSS its
linearisation promised — the model is linear over the step, so that linearisation's figures describe the model
reached — and a step from there promises less than this fraction of the objective (:func:`_promises_more`)."""


def map_objective(m: FlexibleModel, r: Array, sigma: float) -> float:
    """The MAP least-squares objective at ``m``'s values whose residuals are ``r``: RSS + σ² |prior rows|²."""
    pr = m.registry.prior_rows()[0]
    return rss_of(r) + sigma**2 * float(pr @ pr)


def ladder_step(m: FlexibleModel, train: Dataset, sigma: float, sys_: System, normal: tuple[Array, Array],
                 res: Residuals) -> float | None:
    """One Gauss–Newton step of ``m`` on its linearisation ``sys_`` (normal matrix and gradient ``normal``),
    damped as far as needed to lower the objective. The training RSS reached when the step was linear (or no step
    helps: the values are the fit); None when it was not, or had to be damped (``m`` moved there: the fit is to be
    walked on — a damped step can be linear too, but it stops short of the linearisation's minimum: on series D
    the all-joint table's damped step reached 3.98e-5 m², the walk goes on to 2.83e-5)."""
    reg = m.registry
    x0, f0 = reg.get_active(), map_objective(m, res.r, sigma)
    for lam in DAMPING:
        d = sys_.step(*normal, lam)
        reg.set_active(x0 + d)
        r1 = residuals(m, train, jacobian=False).r
        if map_objective(m, r1, sigma) <= f0:
            if lam != DAMPING[0]:
                return None
            # linear: on the system's rows, the RSS it promised (on the rows beyond 6 robust σ at the new values
            # the RSS is lower: the better a candidate, the more readings it leaves out as gross errors)
            same = float(np.sum((r1 if sys_.keep is None else r1[sys_.keep]) ** 2))
            return rss_of(r1) if abs(same - sys_.rss(d)) <= LINEAR_TOL * same else None
    reg.set_active(x0)
    return rss_of(res.r)


WALK_STEPS = 60
"""Cap on the accelerated Levenberg–Marquardt steps of the chosen candidate's fit."""


WALK_TOL = 1e-6
"""The chosen candidate's fit has converged when a step lowers the objective by less than this fraction."""


def geodesic_fit(m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> None:
    """``m`` fitted in place (the MAP least squares of :func:`fit_candidate`) from its values, whose residuals
    and Jacobian are ``res``, by Levenberg–Marquardt with geodesic acceleration (Transtrum, Machta & Sethna,
    Phys. Rev. E 83, 036701, 2011): the step v of the damped normal equations plus half the second-order
    correction a = −(A + λD)⁻¹ Jᵀ r_vv, r_vv the residuals' second directional derivative along v (one evaluation
    without Jacobian at x + h v), kept while |a| ≤ |v| · 3/8 (D-norms). A curved valley of near-dependent
    parameters — a table whose mean and slope trade against joint offsets and link geometry — is then followed
    in a dozen steps, where plain damping crawls it in fifty."""
    reg, lam, h = m.registry, 1e-6, 0.1
    whole = np.zeros(train.n_poses, dtype=int)
    for _ in range(WALK_STEPS):
        keep = np.repeat(~gross_errors(np.linalg.norm(res.r.reshape(-1, 3), axis=1)), 3)
        assert res.J is not None
        J, r = (res.J, res.r) if keep.all() else (res.J[keep], res.r[keep])
        lin = linearise(m, train, whole, sigma, res, rows=False)
        x0, f0, dn = reg.get_active(), map_objective(m, res.r, sigma), np.sqrt(np.diag(lin.A))
        for _inner in range(20):
            solve_ = cholesky_solver(lin.A + lam * np.diag(np.diag(lin.A)))
            v = -solve_(lin.g)
            reg.set_active(x0 + h * v)
            r_vv = (2.0 / h) * ((residuals(m, train, jacobian=False).r[keep] - r) / h - J @ v)
            a = -solve_(J.T @ r_vv)
            reg.set_active(x0 + v + 0.5 * a)
            r1 = residuals(m, train, jacobian=False).r
            f1 = map_objective(m, r1, sigma)
            if f1 < f0 and 2.0 * np.linalg.norm(a * dn) <= 0.75 * np.linalg.norm(v * dn):
                lam = max(lam / 3.0, 1e-15)
                break
            reg.set_active(x0)
            lam *= 4.0
        else:
            return
        if f0 - f1 < WALK_TOL * f1:
            return
        res = residuals(m, train)
