"""Nonlinear least squares over the active parameters: Levenberg–Marquardt with the analytic Jacobian.

Minimises Σ_k ρ(|e_k|) over target observations ``e_k = p_model − p_measured`` [m] with

- Marquardt scaling (the damping acts on diag(JᵀWJ)), so parameters of any unit are treated alike;
- a robust loss by iteratively reweighted least squares: Huber weights with threshold ``huber_k · σ̂``
  (σ̂ a robust scale of the 3D errors); after convergence, readings beyond ``outlier_k · σ̂`` are flagged
  by pose and target, given weight 0, and the fit is finished without them;
- identifiability first (:mod:`kinematics.identifiability`): dependent parameters are named and fixed;
- a progress callback ``(iteration, cost, step)`` and cancellation through ``should_stop()``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .errors import CockpitError
from .identifiability import Identifiability, analyse, correlations, fix_dependent
from .measurements import Dataset
from .model import FlexibleModel
from .residuals import residuals
from .transforms import Array


class Cancelled(CockpitError):
    """The run was cancelled through ``should_stop``; the model keeps its values from before the run."""


Progress = Callable[[int, float, float], None]


@dataclass
class SolveOptions:
    max_iterations: int = 100
    tol: float = 1e-8
    """Stop when the relative cost decrease (achieved or promised by the linear model) falls below this
    (scipy's ``ftol``)."""
    robust: bool = True
    huber_k: float = 3.0
    outlier_k: float = 6.0
    outlier_floor: float = 1e-4
    """No reading closer than this [m] is flagged an outlier."""
    identifiability: bool = True
    rank_tol: float = 1e-7


@dataclass
class SolveResult:
    cost: float
    """½ Σ w r² at the end [m²]."""
    rms: float
    """RMS 3D error of the inlier readings [m]."""
    iterations: int
    converged: bool
    sigma_hat: float
    """Estimated per-axis noise σ of a reading [m]."""
    outliers: list[tuple[str, str, float]]
    """(pose, target, 3D error [m]) of flagged readings."""
    identifiability: Identifiability | None
    fixed: list[str]
    correlations: list[dict] = field(default_factory=list)
    history: list[tuple[int, float, float]] = field(default_factory=list)


def _robust_scale(e3: Array) -> float:
    """A robust σ per axis from 3D error norms (median of a χ₃ variable is 1.538 σ)."""
    return float(np.median(e3) / 1.5382) if len(e3) else 0.0


def _weights(e3: Array, outlier_mask: np.ndarray, opts: SolveOptions) -> Array:
    """IRLS weights per reading: Huber on the 3D error norm, zero for flagged outliers."""
    if not opts.robust:
        return (~outlier_mask).astype(float)
    s = max(_robust_scale(e3[~outlier_mask]), 1e-9)
    k = opts.huber_k * s * 1.5382
    ww = np.where(e3 <= k, 1.0, k / np.maximum(e3, 1e-300))
    ww[outlier_mask] = 0.0
    return ww


def solve(model: FlexibleModel, data: Dataset, opts: SolveOptions | None = None,
          progress: Progress | None = None, should_stop: Callable[[], bool] | None = None) -> SolveResult:
    """Fit the model's active parameters to ``data`` in place; σ of each fitted parameter goes to the registry."""
    opts = opts or SolveOptions()
    reg = model.registry
    saved = (reg.values.copy(), reg.active.copy())
    ident = None
    fixed: list[str] = []
    first = None
    if opts.identifiability and reg.active.any():
        res0 = residuals(model, data)
        assert res0.J is not None
        ident = analyse(res0.J, [reg.params[i].name for i in reg.active_indices], opts.rank_tol)
        fixed = fix_dependent(reg, ident)
        first = (res0.r, res0.J[:, ident.keep])  # the start point's Jacobian, reduced to what stays
    n_obs = data.n_obs
    w = np.ones(n_obs)
    outlier_mask = np.zeros(n_obs, dtype=bool)
    history: list[tuple[int, float, float]] = []
    lam = 1e-3
    it_total = 0
    converged = False
    try:
        for phase in (0, 1):
            if first is not None and phase == 0:
                r, J = first
            else:
                res = residuals(model, data)
                assert res.J is not None
                r, J = res.r, res.J
            e3 = np.linalg.norm(r.reshape(-1, 3), axis=1)
            w = _weights(e3, outlier_mask, opts)
            cost = 0.5 * float(np.sum(np.repeat(w, 3) * r**2))
            for _ in range(opts.max_iterations):
                if should_stop is not None and should_stop():
                    raise Cancelled("calibration cancelled")
                it_total += 1
                sw = np.sqrt(np.repeat(w, 3))
                Jw = J * sw[:, None]
                rw = r * sw
                A = Jw.T @ Jw
                g = Jw.T @ rw
                dA = np.diag(A).copy()
                dA[dA <= 0] = 1.0
                improved = False
                rel = 0.0
                step = np.zeros_like(g)
                for _inner in range(12):
                    try:
                        c, low = scipy.linalg.cho_factor(A + lam * np.diag(dA))
                        step = -scipy.linalg.cho_solve((c, low), g)
                    except np.linalg.LinAlgError:
                        lam *= 10
                        continue
                    # the decrease the linear model promises; below ftol the fit has converged
                    predicted = -(g @ step + 0.5 * step @ (A @ step))
                    if predicted <= opts.tol * cost:
                        break
                    x_old = reg.get_active()
                    reg.set_active(x_old + step)
                    new = residuals(model, data)
                    assert new.J is not None
                    e3n = np.linalg.norm(new.r.reshape(-1, 3), axis=1)
                    new_cost = 0.5 * float(np.sum(np.repeat(w, 3) * new.r**2))
                    if np.isfinite(new_cost) and new_cost < cost:
                        r, J, e3 = new.r, new.J, e3n
                        w = _weights(e3n, outlier_mask, opts)
                        new_cost_w = 0.5 * float(np.sum(np.repeat(w, 3) * r**2))
                        rel = (cost - new_cost) / max(cost, 1e-300)
                        cost = new_cost_w
                        lam = max(lam / 5, 1e-12)
                        improved = True
                        break
                    reg.set_active(x_old)
                    lam *= 8
                step_norm = float(np.linalg.norm(step * np.sqrt(dA))) if improved else 0.0
                history.append((it_total, cost, step_norm))
                if progress is not None:
                    progress(it_total, cost, step_norm)
                if not improved or rel < opts.tol:
                    converged = True
                    break
            if phase == 0 and opts.robust:
                s = _robust_scale(e3)
                thr = max(opts.outlier_k * s * 1.5382, opts.outlier_floor)
                new_mask = e3 > thr
                if not new_mask.any():
                    break
                outlier_mask = new_mask
            else:
                break
    except Cancelled:
        reg.values[:], reg.active[:] = saved
        raise
    # Statistics on the inliers.
    inl = ~outlier_mask
    e3 = np.linalg.norm(r.reshape(-1, 3), axis=1)
    rms = float(np.sqrt(np.mean(e3[inl] ** 2))) if inl.any() else float("nan")
    n_par = int(reg.active.sum())
    dof = max(3 * int(inl.sum()) - n_par, 1)
    sig2 = float(np.sum((r.reshape(-1, 3)[inl]) ** 2) / dof)
    corr: list[dict] = []
    reg.sigma[:] = np.nan
    if n_par:
        Ji = J.reshape(n_obs, 3, -1)[inl].reshape(-1, n_par)
        try:
            cov = np.asarray(sig2 * np.linalg.inv(Ji.T @ Ji), dtype=float)
            reg.sigma[reg.active_indices] = np.sqrt(np.clip(np.diag(cov), 0, None))
            corr = correlations(cov, [reg.params[i].name for i in reg.active_indices])
        except np.linalg.LinAlgError:
            pass
    outliers = [(data.pose_ids[data.obs_pose[k]], data.target_names[data.obs_target[k]], float(e3[k]))
                for k in np.flatnonzero(outlier_mask)]
    return SolveResult(cost, rms, it_total, converged, float(np.sqrt(sig2)), outliers, ident, fixed, corr, history)
