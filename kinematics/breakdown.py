"""What is left of the gap, and why: the remaining held-out error split into parts that add up in quadrature.

Given the residuals ``e`` (K, 3) of held-out readings after the last model, the mean square 3D error
``T² = mean |e|²`` is allotted, in this order, each part capped by what is still unexplained:

1. **noise** — the tracker's noise floor ``√3 σ`` (σ per axis, from the target distances or given);
2. **repeatability** — where the data repeat a configuration (the same joint values within 0.05°/0.05 mm,
   ISO 9283), the scatter of the residuals about each group's mean beyond the noise (null without repeats), with
   its 95 % upper limit and whether it is resolved above the noise (``repeatability_upper_mm``,
   ``repeatability_resolved``: a few configurations cannot tell it from a noise larger at those poses);
3. **pose-dependent** — the part a non-parametric regressor on the joint angles (and the target) predicts out of
   fold beyond a constant, ``mean |e − ē_oof|² − mean |e − ê_oof|²``, with group k-fold cross-validation (a
   repeated configuration stays in one fold, so a repeat never predicts itself); scikit-learn's histogram
   gradient boosting, one model per axis (a well-kept library rather than a hand-written regressor);
4. **time/temperature** — what time and temperature add to that regressor out of fold (beyond the pose: when
   both rise together the pose is credited first, so this is an upper bound of what is *only* time);
5. **other** — the rest.

``pose_dependent_where`` names the joints whose angle alone carries most of the predicted part (out-of-fold
R² of the predicted error on that angle), with the angle range where the predicted error is largest. The
diagnosis adds ``pose_dependent_carrier``: the link whose frame carries it (:func:`kinematics.diagnosis.verdict.carrier`),
which :func:`describe` names.
"""

from __future__ import annotations

import numpy as np

from .measurements import Dataset
from .transforms import Array

REPEAT_TOL_RAD = np.radians(0.05)
REPEAT_TOL_M = 5e-5
MIN_SPAN_RAD, MIN_SPAN_M = np.radians(1.0), 1e-3
"""A joint the held-out poses move over less than this (1°, 1 mm) is not named where the pose-dependent part lies:
its angle cannot drive a pose-dependent error; the bins of its values would only stand for the poses."""
CLOSE = 1.2
"""A second link whose share of the rest is within this factor of the carrier's is named beside it (:func:`describe`):
the data do not tell the two apart (parallel axes: a tilt at q2 or at q3 of a KR360)."""
MIN_BIN_RAD, MIN_BIN_M = np.radians(0.1), 1e-4
"""The narrowest bin of a joint's angle in :func:`_where` (0.1°, 0.1 mm; quantile edges closer are merged): series
D of the UR10 holds wrist_3 at −90, 0 and 90°, each within a few hundredths of a degree, and quantile bins of
that jitter stood for the poses and "explained" 42 % of the rest."""


def repeat_groups(data: Dataset, rev: np.ndarray) -> np.ndarray:
    """(P,) group id of each pose: poses whose joint values agree within the ISO 9283 tolerance share one
    (connected components of the pairs closer than the tolerance in every joint)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = data.n_poses
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    tol = np.where(rev, REPEAT_TOL_RAD, REPEAT_TOL_M)
    pairs = cKDTree(data.q / tol).query_pairs(1.0, p=np.inf, output_type="ndarray")
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)[1].astype(np.int64)


def _repeatability_ms(e: Array, obs_group: np.ndarray, obs_target: np.ndarray) -> tuple[float | None, int, int]:
    """Mean square 3D scatter of the residuals about their (configuration, target) group means, unbiased;
    None where no configuration repeats. Also returns the number of repeated configurations and the scatter's
    degrees of freedom (readings less groups; three axes each)."""
    key = obs_group * 1000 + obs_target
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    rep = cnt[inv] > 1
    if not rep.any():
        return None, 0, 0
    sums = np.zeros((len(cnt), 3))
    np.add.at(sums, inv, e)
    dev = e - sums[inv] / cnt[inv][:, None]
    ss = float(np.sum(dev[rep] ** 2))
    dof = int(np.sum(cnt[cnt > 1] - 1))
    return ss / dof, int(len(np.unique(obs_group[rep]))), dof


def _repeatability_bound(ms: float | None, dof: int, noise_sigma: float) -> tuple[float, bool] | None:
    """The 95 % upper confidence limit [m] of the repeatability (the scatter's mean square at its χ² limit on
    ``3 dof`` degrees of freedom, less the noise's 3σ²), and whether the scatter is resolved above the noise: beyond
    what noise alone gives at 95 % (a few revisited configurations cannot tell 0.03 mm from a tracker noise that
    is larger at those poses than its average, the floor)."""
    if ms is None or dof < 1:
        return None
    from scipy.stats import chi2

    n = 3 * dof
    noise_ms = 3.0 * noise_sigma**2
    upper = float(np.sqrt(max(ms * n / chi2.ppf(0.05, n) - noise_ms, 0.0)))
    return upper, bool(ms > noise_ms * chi2.ppf(0.95, n) / n)


def _folds(groups: np.ndarray, folds: int, seed: int) -> np.ndarray:
    """(K,) fold of each reading: whole groups (configurations) dealt to folds in a seeded random order."""
    ug, inv = np.unique(groups, return_inverse=True)
    k = min(folds, len(ug))
    return (np.random.default_rng(seed).permutation(len(ug)) % max(k, 1))[inv]


def _oof_predict(X: Array, Y: Array, fold: np.ndarray, seed: int, categorical: list[int] | None = None) -> Array:
    """Out-of-fold predictions (K, 3) of a gradient-boosted regressor per axis (one OpenMP thread: on a busy
    machine its default of one thread per core spins and runs ~10× slower)."""
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

    out = np.zeros_like(Y)
    if len(np.unique(fold)) < 2:
        return out
    cat = np.zeros(X.shape[1], dtype=bool)
    if categorical:
        cat[categorical] = True
    with threadpool_limits(limits=1, user_api="openmp"):
        for f in np.unique(fold):
            tr, te = fold != f, fold == f
            for a in range(3):
                reg = HistGradientBoostingRegressor(
                    max_iter=150, learning_rate=0.1, max_leaf_nodes=15, min_samples_leaf=max(5, int(tr.sum()) // 200),
                    l2_regularization=1.0, early_stopping=True, validation_fraction=0.15, n_iter_no_change=15,
                    random_state=seed, categorical_features=cat if cat.any() else None)
                reg.fit(X[tr], Y[tr, a])
                out[te, a] = reg.predict(X[te])
    return out


def _explained_ms(Y: Array, pred: Array, fold: np.ndarray) -> float:
    """Out-of-fold gain of ``pred`` over the out-of-fold mean (a constant offset is not pose-dependent)."""
    mean = np.zeros_like(Y)
    for f in np.unique(fold):
        mean[fold == f] = Y[fold != f].mean(axis=0) if np.any(fold != f) else 0.0
    return max(0.0, float(np.mean(np.sum((Y - mean) ** 2, axis=1)) - np.mean(np.sum((Y - pred) ** 2, axis=1))))


def _merged(edges: Array, width: float) -> Array:
    """Sorted bin edges with those closer than ``width`` to the previous one merged (the last edge kept)."""
    keep = [float(edges[0])]
    for e in edges[1:]:
        if e - keep[-1] >= width:
            keep.append(float(e))
    if keep[-1] < edges[-1]:
        if len(keep) > 1:
            keep[-1] = float(edges[-1])
        else:
            keep.append(float(edges[-1]))
    return np.array(keep)


def _where(data: Dataset, rev: np.ndarray, q_obs: Array, pred: Array, fold: np.ndarray, top: int = 3,
           bins: int = 24) -> list[dict]:
    """Joints whose angle alone predicts the predicted error best (out-of-fold R² of binned means over
    quantile bins of that angle), with the range where it is largest."""
    total = float(np.sum(pred**2))
    if total <= 0 or len(np.unique(fold)) < 2:
        return []
    out: list[dict] = []
    for j, name in enumerate(data.joint_names):
        x = q_obs[:, j]
        if np.ptp(x) <= (MIN_SPAN_RAD if rev[j] else MIN_SPAN_M):
            continue
        edges = _merged(np.unique(np.quantile(x, np.linspace(0, 1, bins + 1))), MIN_BIN_RAD if rev[j] else MIN_BIN_M)
        if len(edges) < 3:  # one bin: nothing to tell apart
            continue
        b = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        nb = len(edges) - 1
        fit = np.zeros_like(pred)
        for f in np.unique(fold):
            tr, te = fold != f, fold == f
            cnt = np.bincount(b[tr], minlength=nb).astype(float)
            for a in range(3):
                s_ = np.bincount(b[tr], weights=pred[tr, a], minlength=nb)
                fit[te, a] = np.where(cnt > 0, s_ / np.maximum(cnt, 1), 0.0)[b[te]]
        share = max(0.0, 1.0 - float(np.sum((pred - fit) ** 2)) / total)
        cnt = np.bincount(b, minlength=nb).astype(float)
        mag = np.sqrt(np.bincount(b, weights=np.sum(pred**2, axis=1), minlength=nb) / np.maximum(cnt, 1))
        worst = int(np.argmax(mag))
        scale = np.degrees(1.0) if rev[j] else 1000.0
        out.append({"factor": name, "share": share, "unit": "deg" if rev[j] else "mm",
                    "range": [float(edges[worst] * scale), float(edges[worst + 1] * scale)],
                    "range_rms_mm": float(mag[worst] * 1e3)})
    out.sort(key=lambda d: -float(d["share"]))
    return [d for d in out[:top] if float(d["share"]) >= 0.05]


def remaining_breakdown(data: Dataset, e: Array, noise_sigma: float, rev: np.ndarray, *, folds: int = 5,
                        seed: int = 0) -> dict:
    """Split the RMS of held-out residuals ``e`` (K, 3) [m] into noise, repeatability, time/temperature,
    pose-dependent and other [mm], parts in quadrature that add up to ``remaining_rms_mm``.

    ``noise_sigma`` per axis [m]; ``rev`` (dof,) bool marks revolute joints.
    """
    e = np.asarray(e, dtype=float)
    if e.ndim != 2 or e.shape != (data.n_obs, 3):
        raise ValueError(f"residuals must have shape ({data.n_obs}, 3), got {e.shape}")
    T2 = float(np.mean(np.sum(e**2, axis=1))) if len(e) else 0.0
    left = T2

    def take(ms: float | None) -> float:
        nonlocal left
        if ms is None:
            return 0.0
        got = min(max(ms, 0.0), left)
        left -= got
        return got

    noise = take(3.0 * noise_sigma**2)
    pose_group = repeat_groups(data, rev)
    obs_group = pose_group[data.obs_pose]
    rep_ms, n_rep, rep_dof = _repeatability_ms(e, obs_group, data.obs_target)
    rep = take(None if rep_ms is None else rep_ms - 3.0 * noise_sigma**2)
    rep_bound = _repeatability_bound(rep_ms, rep_dof, noise_sigma)
    q_obs = data.q[data.obs_pose]
    X = np.column_stack([q_obs, data.obs_target.astype(float)])
    cat = [X.shape[1] - 1] if len(np.unique(data.obs_target)) > 1 else None
    fold = _folds(obs_group, folds, seed)
    pred = _oof_predict(X, e, fold, seed, cat)
    pose_ms = _explained_ms(e, pred, fold)
    extra = [a for a in (data.time_s, data.temp_c) if a is not None and np.ptp(a) > 0]
    tt_ms = 0.0
    if extra:
        Xt = np.column_stack([X] + [np.asarray(a)[data.obs_pose] for a in extra])
        pred_t = _oof_predict(Xt, e, fold, seed, cat)
        tt_ms = max(0.0, _explained_ms(e, pred_t, fold) - pose_ms)
    pose = take(pose_ms)
    tt = take(tt_ms)
    other = max(left, 0.0)
    where = _where(data, rev, q_obs, pred, fold) if pose > 0 else []
    mm = 1e3
    return {
        "remaining_rms_mm": float(np.sqrt(T2) * mm),
        "noise_mm": float(np.sqrt(noise) * mm),
        "repeatability_mm": None if rep_ms is None else float(np.sqrt(rep) * mm),
        "repeatability_upper_mm": None if rep_bound is None else float(rep_bound[0] * mm),
        "repeatability_resolved": None if rep_bound is None else rep_bound[1],
        "time_temperature_mm": float(np.sqrt(tt) * mm),
        "time_temperature_measured": bool(extra),
        "pose_dependent_mm": float(np.sqrt(pose) * mm),
        "other_mm": float(np.sqrt(other) * mm),
        "pose_dependent_where": where,
        "repeated_configurations": n_rep,
        "method": f"quadrature split of held-out residuals; pose-dependent = out-of-fold gain of gradient-boosted "
                  f"trees on the joint angles ({len(np.unique(fold))}-fold by configuration)",
    }


def describe(b: dict) -> str:
    """One line: ``0.12 mm left: 0.03 repeatability, 0.02 noise, ≤ 0.01 time, ~0.09 pose-dependent near …``."""
    parts = [f"{b['noise_mm']:.3f} noise"]
    if b["repeatability_mm"] is not None and b.get("repeatability_resolved", True):
        parts.insert(0, f"{b['repeatability_mm']:.3f} repeatability")
    elif b["repeatability_mm"] is not None:
        parts.insert(0, f"repeatability ≤ {b['repeatability_upper_mm']:.3f} (not resolved above the noise)")
    if b.get("time_temperature_measured", True):
        parts.append(f"≤ {b['time_temperature_mm']:.3f} time/temperature")
    else:
        parts.append("time/temperature not measured (no time_s or temp_c that varies)")
    where = ""
    if b["pose_dependent_where"]:
        w = b["pose_dependent_where"][0]
        lo, hi = w["range"]
        d = max(0, 1 - int(np.floor(np.log10(max(abs(hi - lo), 1e-9)))))  # a tenth of the range shows
        where = f" near {w['factor']} {lo:.{d}f}…{hi:.{d}f} {w['unit']}"
    c = b.get("pose_dependent_carrier")
    if c:  # the link whose frame carries it (the diagnosis' carrier analysis), and the next when it is close
        others = sorted(((v, k) for k, v in (c.get("shares") or {}).items() if k != c["joint"]), reverse=True)
        close = others[0] if others and others[0][0] * CLOSE > c["share"] else None
        where += (f", carried by {c['joint']}'s link ({100 * c['share']:.0f} % of the rest"
                  + (f"; {close[1]}'s {100 * close[0]:.0f} % close behind)" if close else ")"))
    parts.append(f"~{b['pose_dependent_mm']:.3f} pose-dependent outside the vocabulary{where}")
    parts.append(f"{b['other_mm']:.3f} other")
    return f"{b['remaining_rms_mm']:.3f} mm left: " + ", ".join(parts)
