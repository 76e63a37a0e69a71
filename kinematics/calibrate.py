"""The calibration workflow: registration, identifiability, solve, term selection, validation.

``calibrate`` takes a model (its active parameters are what is fitted), training data and optionally held-out
data; without held-out data it holds out a seeded random 20 % of the poses and records which.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .effects import REGISTRY
from .effects.tracker import TrackerFrame
from .envelope import envelope_of
from .measurements import Dataset
from .model import FlexibleModel
from .plausibility import describe_clamped, hold_physical, implausible
from .registration import register
from .residuals import residuals
from .sanity import check_enough_data, check_fit, check_readings, fit_problems
from .solver import Progress, SolveOptions, SolveResult, solve
from .tcp_uncertainty import tcp_uncertainty
from .tcps import apply_nest_priors
from .validation import evaluate

RIGID_EFFECTS = tuple(e.name for e in REGISTRY if e.rigid)

REPORT_KEYS = {
    "robot": "the robot's name",
    "model": "the model's effect labels (`effect@location(options)`)",
    "n_parameters_fitted": "active parameters",
    "n_effective_parameters": "the trace of the hat matrix: below `n_parameters_fitted` where priors pin parameters",
    "training": "`poses`, `readings`, `rms_mm`, `sigma_hat_mm`, `iterations`, `converged`, `calibrated` (the "
                "statistics of an evaluation, below)",
    "identifiability": "`condition_number`, `n_identifiable`, `dependent` (`[{parameter, depends_on: [{parameter, "
                       "coefficient}]}]`), `unobservable`",
    "fixed_parameters": "the parameters fixed as dependent",
    "correlations": "`[{a, b, correlation}]`, strongest first",
    "outliers": "`[{pose, smr, error_mm}]`: readings beyond 6 robust σ, left out of the fit",
    "selection": "`--select bic`: `[{term, action: dropped|kept, bic_before, bic_after | delta_bic_if_dropped}]`",
    "holdout": "with held-out poses: `poses`, `readings`, `tracker` (`same`|`refit`), `pose_ids`, `calibrated` and "
               "`nominal` (evaluations)",
    "status": "`ok`, or `failed` for an absurd or non-converged fit (then with `failure` and `hints`)",
    "warnings": "what the fit's checks found worth saying (a solver that levelled off at its iteration limit)",
    "failure": "a failed fit: the message",
    "hints": "a failed fit: the causes found in the data (radians, metres, another robot, one configuration, …)",
    "tcp_uncertainty": "what the data cannot determine at each named TCP: `noise_sigma_mm`, `nest_tolerance_mm`, "
                       "`bounded`, `tcps` (`sigma_position_mm`, `sigma_rotation_deg`, `undetermined`)",
    "envelope": "what the training data cover: joint intervals, context, TCP box, tool axis",
    "implausible": "fitted parameters outside what real robots have: `parameter`, `value`, `sigma`, `determined`",
    "pinned": "parameters the data left free that a first fit put outside what real robots have, refitted under a "
              "prior of their plausible range (its middle, σ its half-width)",
    "clamped": "parameters the data put outside what real robots have, held at the range's edge (no longer fitted) "
               "and the rest refitted: `name`, `fitted` (the value the fit wanted), `held` (the edge, or `prior` for "
               "a table), `unit`",
}
"""REPORT.json of a calibration, its top-level keys (the reference's schema). An evaluation (`training.calibrated`,
`holdout.calibrated`, `holdout.nominal`) has `targets` and `all_targets` (`n`, `rms_mm`, `max_mm`,
`three_sigma_mm`, `per_axis_rms_mm`, `per_axis_three_sigma_mm`), `tcp`, `two_tcp_150mm`, `named_tcps`,
`orientation` and `outliers`."""
REPORT_OPTIONAL = frozenset({"holdout", "failure", "hints"})
"""The keys of REPORT_KEYS written only where they apply."""


@dataclass
class Calibration:
    model: FlexibleModel
    nominal: FlexibleModel
    """The registered nominal robot (tracker frame and unknown targets only)."""
    result: SolveResult
    report: dict
    selection: list[dict] = field(default_factory=list)


def split_holdout(data: Dataset, fraction: float = 0.2, seed: int = 0) -> tuple[Dataset, Dataset, list[str]]:
    """Split poses at random: (training, held-out, held-out pose ids).

    The visits of a configuration (joint values within 0.05° — 0.87 mm for a prismatic joint, the breakdown's
    ISO 9283 tolerance in radians) stay on one side: a held-out pose whose very configuration was trained on is not
    held out. Of the repeated configurations a ``fraction`` (at least one) is held out, so the held-out part can
    measure the robot's repeatability; single poses fill up to ``fraction`` of the poses. Without repeats, the
    seeded choice of poses it always was."""
    from .breakdown import repeat_groups

    rng = np.random.default_rng(seed)
    n = data.n_poses
    k = max(1, int(round(fraction * n))) if n > 4 else 0
    groups = repeat_groups(data, np.ones(data.q.shape[1], dtype=bool)) if k else np.arange(n)
    _, first, inv, size = np.unique(groups, return_index=True, return_inverse=True, return_counts=True)
    if not k:
        hold = np.array([], dtype=int)
    elif np.all(size == 1):
        hold = np.sort(rng.choice(n, size=k, replace=False))
    else:  # groups in order of their first pose; repeated ones and single poses drawn apart
        order = np.argsort(first)
        rep, one = order[size[order] > 1], order[size[order] == 1]
        take_rep = rep[rng.choice(len(rep), size=max(1, int(round(fraction * len(rep)))), replace=False)]
        k_one = min(max(k - int(size[take_rep].sum()), 0), len(one))
        take_one = one[rng.choice(len(one), size=k_one, replace=False)] if k_one else one[:0]
        hold = np.flatnonzero(np.isin(inv, np.r_[take_rep, take_one]))
    train = np.setdiff1d(np.arange(n), hold)
    return data.subset(train), data.subset(hold), [data.pose_ids[i] for i in hold]


def poses_in_training(train: Dataset, hold: Dataset) -> int:
    """How many held-out poses repeat a training configuration (every joint within the tolerance of
    :func:`split_holdout`): new measurements of configurations the model was fitted on, not new configurations
    (the same file given twice: all of them; TIAGo's validation.csv: 37 of 62, FIGAROH's repeated group)."""
    from scipy.spatial import cKDTree

    from .breakdown import REPEAT_TOL_RAD

    if not train.n_poses or not hold.n_poses or train.q.shape[1] != hold.q.shape[1]:
        return 0
    dist, _ = cKDTree(train.q / REPEAT_TOL_RAD).query(hold.q / REPEAT_TOL_RAD, p=np.inf)
    return int(np.sum(dist <= 1.0))


def _terms(model: FlexibleModel) -> list[tuple[str, np.ndarray]]:
    """Removable terms of a model: each non-rigid effect instance, each link-compliance entry on its own."""
    reg = model.registry
    terms: list[tuple[str, np.ndarray]] = []
    for e in model.effects:
        if e.kind.selection == "no":
            continue
        idx = reg.select(e.effect, e.location)
        idx = idx[reg.active[idx]]
        if not len(idx):
            continue
        if e.kind.selection == "parameter":
            for i in idx:
                terms.append((reg.params[i].name, np.array([i])))
        else:
            terms.append((f"{e.effect}@{e.location}", idx))
    return terms


def _bic(model: FlexibleModel, data: Dataset, k: float | None = None) -> float:
    """BIC of the fitted model; ``k`` the effective number of parameters (default: the active count)."""
    r = residuals(model, data, jacobian=False).r
    n = len(r)
    k = float(model.registry.active.sum()) if k is None else k
    return float(n * np.log(np.sum(r**2) / n) + k * np.log(n))


def select_terms(model: FlexibleModel, data: Dataset, progress: Progress | None = None,
                 should_stop: Callable[[], bool] | None = None) -> list[dict]:
    """Backward elimination of flexibility / harmonic / map terms by the Bayesian information criterion.

    Starting from the fitted model, repeatedly drop the term whose removal lowers BIC most (refit each time);
    stop when every remaining term raises BIC if dropped. Returns the log: one record per decision. BIC counts
    the effective number of parameters (the trace of the hat matrix: a parameter a prior pins counts < 1).
    """
    reg = model.registry
    quick = SolveOptions(max_iterations=25, robust=False, identifiability=False)
    log: list[dict] = []
    best = _bic(model, data, solve(model, data, quick, should_stop=should_stop).n_effective)
    while True:
        trials = []
        base_vals, base_act = reg.values.copy(), reg.active.copy()
        for name, idx in _terms(model):
            reg.values[:], reg.active[:] = base_vals, base_act
            reg.values[idx] = 0.0
            reg.active[idx] = False
            k_eff = solve(model, data, quick, should_stop=should_stop).n_effective
            trials.append((_bic(model, data, k_eff), name, idx))
        reg.values[:], reg.active[:] = base_vals, base_act
        if not trials:
            break
        trials.sort(key=lambda t: t[0])
        bic, name, idx = trials[0]
        if bic < best:
            reg.values[idx] = 0.0
            reg.active[idx] = False
            k_eff = solve(model, data, quick, should_stop=should_stop).n_effective
            log.append({"term": name, "action": "dropped", "bic_before": best, "bic_after": bic})
            best = _bic(model, data, k_eff)
            if progress:
                progress(len(log), best, 0.0)
            continue
        for b, n_, _ in trials:
            log.append({"term": n_, "action": "kept", "delta_bic_if_dropped": b - best})
        break
    return log


def refit_tracker(model: FlexibleModel, data: Dataset) -> FlexibleModel:
    """A copy of ``model`` with only its tracker frame fitted to ``data`` (measured from another station).

    ``data`` must hold at least 3 readings and more than one configuration: a frame fitted onto one place leaves
    nothing to validate (it reported 0.0000 mm, verdict 'none')."""
    check_readings(data)
    out = model.with_effects([])
    reg = out.registry
    reg.values[:] = model.registry.values
    reg.active[:] = False
    reg.active[reg.select(TrackerFrame.name, "-")] = True
    register(out, data, solve_targets=False)
    solve(out, data, SolveOptions(identifiability=False))
    return out


def calibrate(model: FlexibleModel, train: Dataset, holdout: Dataset | None, *, register_first: bool = True,
              select: str = "none", opts: SolveOptions | None = None, progress: Progress | None = None,
              should_stop: Callable[[], bool] | None = None, holdout_ids: list[str] | None = None,
              holdout_tracker: str = "same", pin: bool = False) -> Calibration:
    """Fit ``model``'s active parameters on ``train``; validate on ``holdout`` beside the registered nominal robot.

    ``holdout_tracker``: ``same`` (the held-out poses were measured from the same tracker station) or ``refit``
    (another station: only the tracker frame is fitted again on the held-out data, every robot parameter kept).
    ``pin``: keep the fit where real robots are (:func:`kinematics.plausibility.hold_physical`): refit with a prior
    on what the data leave free and the fit put where no robot is (REPORT.json ``pinned``), then hold at its
    range's edge what the data put there (``clamped``) — the calibrations written for use (``cockpit calibrate``,
    the server's); the diagnosis and the studies fit without it.
    """
    if holdout_tracker not in ("same", "refit"):
        raise ValueError(f"holdout_tracker must be 'same' or 'refit', got {holdout_tracker!r}")
    check_enough_data(model, train)  # too few poses: a clean error saying how many (kinematics/sanity.py)
    robot = model.robot
    nominal = FlexibleModel(robot, "tracker_frame+smr_offset")
    register(nominal, train)
    if register_first and model.has(TrackerFrame.name):
        # Start from the registration: tracker frame and roughly known targets.
        for i, p in enumerate(nominal.registry.params):
            if p.name in model.registry:
                model.registry.values[model.registry.index(p.name)] = nominal.registry.values[i]
    # The nominal robot with its tracker registration refined by least squares.
    solve(nominal, train, SolveOptions(identifiability=True), should_stop=should_stop)
    apply_nest_priors(model)  # the cell file's nest tolerance: a prior on smr_offset (issue 14)
    result = solve(model, train, opts, progress=progress, should_stop=should_stop)
    selection: list[dict] = []
    if select == "bic":
        drop = np.zeros(train.n_obs, dtype=bool)
        flagged = {(p, t) for p, t, _ in result.outliers}
        for k in range(train.n_obs):
            drop[k] = (train.pose_ids[train.obs_pose[k]], train.target_names[train.obs_target[k]]) in flagged
        selection = select_terms(model, train.without_readings(drop), progress, should_stop)
        result = solve(model, train, opts, progress=progress, should_stop=should_stop)
    elif select != "none":
        raise ValueError(f"select must be 'none' or 'bic', got {select!r}")
    # what the data leave free and a fit put where no robot is, and what they put there (kinematics/plausibility.py)
    pinned: list[str] = []
    clamped: list[dict] = []
    if pin:
        result, pinned, clamped = hold_physical(
            model, result, lambda: solve(model, train, opts, progress=progress, should_stop=should_stop),
            lambda r: bool(fit_problems(robot, r)[0]))
    report: dict = {
        "robot": robot.name,
        "model": [e.label for e in model.effects],
        "n_parameters_fitted": int(model.registry.active.sum()),
        "n_effective_parameters": result.n_effective,
        "training": {"poses": train.n_poses, "readings": train.n_obs, "rms_mm": result.rms * 1e3,
                     "sigma_hat_mm": result.sigma_hat * 1e3, "iterations": result.iterations,
                     "converged": result.converged},
        "identifiability": None if result.identifiability is None else result.identifiability.to_json(),
        "fixed_parameters": result.fixed,
        "correlations": result.correlations,
        "outliers": [{"pose": p, "smr": t, "error_mm": e * 1e3} for p, t, e in result.outliers],
        "selection": selection,
        "pinned": pinned,
        "clamped": clamped,
    }
    if holdout is not None and holdout.n_obs:
        m_h, n_h = model, nominal
        if holdout_tracker == "refit":
            m_h, n_h = refit_tracker(model, holdout), refit_tracker(nominal, holdout)
        report["holdout"] = {"poses": holdout.n_poses, "readings": holdout.n_obs, "tracker": holdout_tracker,
                             "pose_ids": holdout_ids, "calibrated": evaluate(m_h, holdout),
                             "nominal": evaluate(n_h, holdout)}
    report["training"]["calibrated"] = evaluate(model, train)
    check_fit(robot, train, result, report)  # absurd fit: FitFailed (kinematics/sanity.py)
    if clamped:
        report["warnings"].append(describe_clamped(clamped))  # the page shows them
    report["tcp_uncertainty"] = tcp_uncertainty(model, train, result.sigma_hat, result.fixed)
    model.envelope = report["envelope"] = envelope_of(robot, train).to_json()
    report["implausible"] = implausible(model)
    return Calibration(model, nominal, result, report, selection)
