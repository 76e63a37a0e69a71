"""The selection rules and the forward search: a fitted candidate passes when significant (Bonferroni over the
candidates, on its effective parameters) and it lowers the cross-validated RMS by the least gain; among those
near the best, the lowest BIC, then the fewest parameters; the choice tested again once fitted to convergence."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np

from ..measurements import Dataset
from ..model import FlexibleModel
from ..plausibility import describe, implausible
from ..spec import EFFECTS
from .candidates import Candidate
from .fit import linearise_base, range_of, refit_best, settle, solve_chosen
from .options import DiagnoseOptions, Progress
from .score import score_candidates
from .verdict import step_record


def search(model: FlexibleModel, train: Dataset, hold_rms: Callable[[FlexibleModel], float], cands: list[Candidate],
            sigma: float, floor: float, opts: DiagnoseOptions, folds: np.ndarray, base: tuple[float, float, float],
            say: Progress, should_stop: Callable[[], bool] | None
            ) -> tuple[FlexibleModel, list[dict], list[dict], float, list[dict], list[dict]]:
    """The forward search: add the best significant candidate until the cross-validated RMS sits at the floor or
    nothing significant helps. Returns the final model, the steps, the first step's refitted candidates, the
    held-out RMS of the final model, the candidates rejected once fitted to convergence and those whose fit left
    what real robots have (:func:`confirm`)."""
    base_cv, base_hold, base_range = base
    current_range: float | None = base_range * 1e3 if np.isfinite(base_range) else None  # [mm]
    current_cv, current_hold = base_cv, base_hold
    steps: list[dict] = []
    ranked_first: list[dict] = []
    rejected_all: list[dict] = []
    implausible_all: list[dict] = []
    threshold = np.log10(opts.alpha / max(len(cands), 1))
    settled: FlexibleModel | None = None
    for step in range(opts.max_steps):
        if should_stop and should_stop():
            break
        say(0.2 + 0.7 * step / opts.max_steps, f"step {step + 1}: scoring {len(cands)} candidates")
        lin = linearise_base(settled or settle(model, train, sigma), train, sigma)
        scored = score_candidates(lin.model, train, cands, sigma, lin.res, opts.threads)
        bar = (threshold, current_cv * (1 - opts.min_gain))
        refit = partial(refit_best, lin, train, hold_rms, scored, sigma, opts, folds, should_stop)
        solve_ = partial(solve_chosen, base=lin, train=train, hold=hold_rms, sigma=sigma, folds=folds,
                         should_stop=should_stop)
        tried, best, rejected, implausible_ = _step(refit, solve_, bar, (current_cv * 1e3, current_range))
        ranked_first = tried if step == 0 else ranked_first
        rejected_all += [{"step": step + 1, **r} for r in rejected]
        implausible_all += [{"step": step + 1, **r} for r in implausible_]
        if best is None:
            break
        steps.append(step_record(best, current_cv, current_hold, base_hold, floor)
                     | {"cv_range_rms_mm_before": current_range, "cv_range_rms_mm_after": best["cv_range_rms_mm"]})
        current_range = best["cv_range_rms_mm"]
        model, settled = best["_model"], best["_settled"]
        current_hold, current_cv = best["holdout_rms_mm"] / 1e3, best["cv_rms_mm"] / 1e3
        added = {(i.effect, i.location) for i in best["_candidate"].instances}
        cands = [c for c in cands if (c.effect, c.location) not in added and not (
            c.location == "*" and any((c.effect, loc) in added for loc in c.spread))]
        if current_cv <= floor:  # nothing left to find (within 15 % of the floor a real effect still is)
            break
    return model, steps, ranked_first, current_hold, rejected_all, implausible_all


def _step(refit: Callable[..., list[dict]], solve_: Callable[[dict], dict], bar: tuple[float, float],
          current: tuple[float, float | None]) -> tuple[list[dict], dict | None, list[dict], list[dict]]:
    """One step's refits and choice: the best-scored candidates fitted (``refit``: :func:`refit_best` with this
    step's base) and confirmed (:func:`confirm`). A candidate refused because its fit leaves what real robots have
    is no reason to stop looking: while no choice is made and the last batch had one refused so, the next
    ``refit_top`` candidates of the ranking are fitted and confirmed (the UR10's series C: a backlash fit of b < 0
    and its neighbours had taken the four slots of step 2, and the link compliance ranked eighth was never fitted:
    D held out 0.512 mm, 0.396 with it).
    Returns every fitted candidate, the choice (or None), the rejected and the implausible ones."""
    tried = refit()
    best, rejected, unphysical = confirm([t for t in tried if passes(t, bar)], tried, bar, solve_, current)
    refused = len(unphysical)
    while best is None and refused:
        more = refit(skip=frozenset((t["effect"], t["location"]) for t in tried), count=None)
        if not more:
            break
        tried += more
        best, rej, imp = confirm([t for t in more if passes(t, bar)], tried, bar, solve_, current)
        rejected, unphysical, refused = rejected + rej, unphysical + imp, len(imp)
    return tried, best, rejected, unphysical


RANGE_TIE = 1.25
"""Of the candidates near the best k-fold cross-validated RMS, one whose leave-range-out cross-validated RMS
(:func:`kinematics.diagnosis.fit.range_cv`) exceeds this factor of the best among them is not chosen: it
interpolates the training poses as well and extrapolates worse (issue 21 #4). Not a veto against the model
without it: a fine table is a poor extrapolator by nature (outside its data it holds to its prior), and the gear
error it finds is still there on the poses inside the range."""
SMALL_GAIN, RANGE_LOSS = 0.05, 0.10
"""A choice that lowers the k-fold cross-validated RMS by less than SMALL_GAIN and raises the leave-range-out one
by more than RANGE_LOSS is not taken: a small gain inside the training ranges bought with a large loss outside
them (a fine table fitting a robot's scatter: the bench's repeatability case)."""


def passes(t: dict, bar: tuple[float, float]) -> bool:
    """Whether a fitted candidate passes a step's test: significant (log10 p below ``bar[0]``) and a cross-validated
    RMS below ``bar[1]`` [m] (the current one less the least gain a step must bring)."""
    return bool(t["log10_p"] < bar[0] and t["cv_rms_mm"] / 1e3 < bar[1])


def _choose(ok: list[dict]) -> dict:
    """Of the candidates within 2 % of the best cross-validated RMS, the lowest BIC on the training data (fit
    against effective parameters); BIC differences below 2 are no evidence (Kass & Raftery): among those the
    fewest parameters, then the earlier effect of the vocabulary (offsets and geometry before flexibility and
    maps) — a stand-in with more parameters is not bought with an insignificant gain. Before the BIC, those that
    extrapolate clearly worse than the best of them (:data:`RANGE_TIE`) drop out."""
    lowest = min(t["cv_rms_mm"] for t in ok)
    near = [t for t in ok if t["cv_rms_mm"] <= lowest * 1.02]
    ranged = [range_of(t) for t in near]  # None: a fold only it determines (no comparison)
    if any(r is not None for r in ranged):  # the ones that extrapolate as well as the best of them
        best_range = min(r for r in ranged if r is not None)
        near = [t for t, r in zip(near, ranged, strict=True) if r is None or r <= RANGE_TIE * best_range]
    min_bic = min(t["bic"] for t in near)
    near = [t for t in near if t["bic"] <= min_bic + 2.0]
    return min(near, key=lambda t: (t["n_parameters"], EFFECTS.index(t["effect"]), t["bic"]))


def confirm(ok: list[dict], tried: list[dict], bar: tuple[float, float],
             solve_: Callable[[dict], dict], current: tuple[float, float | None] = (float("inf"), None)
             ) -> tuple[dict | None, list[dict], list[dict]]:
    """The step's candidate: the choice (:func:`_choose`) among those that passed at their linear fit, fitted to
    convergence (``solve_``) and tested again there — a large table can pass from its linear start and fail once
    fitted: the linearised cross-validation cannot see a fit that interpolates its data (each fold's residuals
    are ~0 already, so leaving a fold out moves nothing: TIAGo's 37 postures, a 246-parameter torso map,
    cross-validated 0.0001 mm at its linear fit and 24 mm refitted); then the next choice.
    A choice whose converged fit puts one of its own parameters outside what real robots have, where the data
    determine it (σ narrower than the plausible range: :func:`kinematics.plausibility.implausible`), is not
    taken either: it is a curve through the data, not the robot. (A parameter the data leave free may sit
    anywhere without changing the fit: that is for a prior to pin, not a reason to refuse the effect — the
    simulated thermal case's α at q4, whose link offset is short, went to −91 ppm/K, σ far wider.)
    Nor one whose small in-range gain costs a large loss outside the ranges (:data:`SMALL_GAIN`,
    :data:`RANGE_LOSS`; ``current``: the k-fold and leave-range-out RMS [mm] without it).
    Returns it (None: none passed), the rejected ones and the implausible ones; ``tried`` gets the fitted
    figures."""
    rejected: list[dict] = []
    unphysical: list[dict] = []
    while ok:
        pick = _choose(ok)
        solved = solve_(pick)
        tried[:] = [solved if t["label"] == solved["label"] else t for t in tried]
        bad = [b for b in implausible(solved["_model"], solved["_candidate"].instances) if b["determined"]]
        if bad:
            unphysical.append({"label": solved["label"], "cv_rms_mm": solved["cv_rms_mm"],
                               "log10_p": solved["log10_p"], "n_implausible": len(bad), "parameters": bad[:6],
                               "why": f"the fit leaves what real robots have: {describe(bad)}"})
        elif not passes(solved, bar):
            rejected.append(_rejected_record(pick, solved))
        elif (why := _extrapolates_worse(solved, current)) is not None:
            rejected.append(_rejected_record(pick, solved) | {"cv_range_rms_mm_fitted": solved["cv_range_rms_mm"],
                                                              "why": why})
        else:
            return solved, rejected, unphysical
        ok = [t for t in ok if t is not pick]
    return None, rejected, unphysical


def _extrapolates_worse(t: dict, current: tuple[float, float | None]) -> str | None:
    """Why a fitted candidate buys a small gain in range with a large loss out of range, or None."""
    cv, rng = current
    got = range_of(t)
    if rng is None or not np.isfinite(cv) or t["cv_rms_mm"] < cv * (1 - SMALL_GAIN):
        return None
    if got is not None and got <= rng * (1 + RANGE_LOSS):
        return None
    return (f"a small gain inside the training ranges ({cv:.4f} -> {t['cv_rms_mm']:.4f} mm, k-fold) for a large "
            f"loss outside them ({rng:.4f} -> {'no prediction' if got is None else f'{got:.4f} mm'}, leaving "
            "ranges out): it interpolates the training poses")


def _rejected_record(pick: dict, solved: dict) -> dict:
    """A chosen candidate that passed the test at its linear fit but not once fitted to convergence (REPORT.json
    ``rejected_after_fit``): both cross-validated RMS and p-values."""
    return {"label": solved["label"], "cv_rms_mm_linear": pick["cv_rms_mm"], "cv_rms_mm_fitted": solved["cv_rms_mm"],
            "log10_p_linear": pick["log10_p"], "log10_p_fitted": solved["log10_p"],
            "rss_over_noise_linear": pick["rss_over_noise"], "rss_over_noise_fitted": solved["rss_over_noise"]}
