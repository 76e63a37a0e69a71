"""Diagnosis of the sim-to-real gap: where it lies, which unmodelled effect causes it, how far it shrinks.

A package of its stages: :mod:`.options` (what is asked, limits, errors), :mod:`.floor` (1, the gap: the noise
floor and the figures compared with it), :mod:`.where` (2), :mod:`.candidates`, :mod:`.score`, :mod:`.fit` and
:mod:`.select` (3, which: the candidates, their score test, their fits, the rules and the forward search),
:mod:`.verdict` (4, how far: verdict, breakdown hand-off, REPORT.json). :func:`diagnose` below reads as the four.

1. **Gap** — calibrate the current model (what the "sim" believes) and compare its held-out RMS with the noise
   floor. The floor comes from the data where it can: the targets on one rigid end effector keep their mutual
   distances whatever the robot does, so the scatter of each distance about its mean is pure measurement noise
   (σ_axis = σ_distance / √2); the 3D floor is √3 σ_axis. Otherwise the given noise sigma (σ per axis) is used.
2. **Where** — structure in the held-out residuals. Joint, link and rail factors are read in the directions
   they move the targets: each effect's ``where`` probe (eccentricity, harmonics 2–8 and a 9-knot map of each
   revolute joint, the gravity torque and link load of every joint, the rail's straightness and local
   anomalies) is a score test of its Jacobian columns, made orthogonal to the model's, against the residuals.
   Axes, targets, the rail position, time, temperature and the octant of the volume are read by regressing
   the residual vectors on the factor. A finding's strength is the share of the residual sum of squares it
   explains, its significance the χ² of the explained sum against the noise floor.
3. **Which** — every effect of the vocabulary not in the model, at every location, with its size searched
   (harmonic orders 2…60 one by one, error-map knots 5/9/17, each compliance entry, rail maps of 11/21/41 knots)
   is a candidate (each effect says which sizes to try), and so are effects sized from the training data: a fine
   transmission-error table with knots every 5 / 2.5 / 1.5° over the angles the poses cover (where there are
   enough poses per knot), at one joint or at every joint at once. A score (Lagrange-multiplier) test ranks them
   cheaply: the drop of the training residual sum of squares that a linearised refit on the candidate's
   Jacobian columns, made orthogonal to the model's, would give, as a χ² against the floor. The best few are
   fitted (the MAP least squares, from the model's values: one Gauss–Newton step on the model's Jacobian, which
   the candidates share, with only their own columns evaluated; walked to convergence by geodesic-accelerated
   Levenberg–Marquardt when that step is not linear), the weight of a candidate's prior (a table's smoothness)
   chosen by k-fold cross-validation over the training poses (:mod:`kinematics.crossval`); the chosen one is
   walked to convergence and refitted by the solver (robust, identifiability first). One is kept when its
   likelihood-ratio χ² (on its effective parameters) beats a Bonferroni-corrected threshold *and* it lowers the
   cross-validated RMS by ``min_gain``, so noise never "finds" an effect; among those within 2 % of the best,
   the lowest BIC, then the fewest parameters. Repeat until the cross-validated residual sits at the floor or nothing
   significant helps. **Only training poses choose**: the held-out poses are scored for the report, never used
   for a decision, so the reported shrink is what the diagnosis would deliver on new poses.
4. **How far** — held-out RMS before and after each added effect, the share of the gap it closes, and what
   remains against the floor; a significant gap nothing explains is reported ``unexplained`` with where it lies.
   What is left is split (:mod:`kinematics.breakdown`) into the tracker's noise, the robot's repeatability
   (repeated configurations), a time/temperature part, a pose-dependent part outside the vocabulary (bounded by a
   cross-validated regressor on the joint angles, with where it lies) and the rest.
"""


from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..breakdown import describe
from ..calibrate import Calibration, calibrate, refit_tracker
from ..crossval import cv_rms, pose_folds
from ..errors import NotEnoughData
from ..measurements import Dataset
from ..model import FlexibleModel
from ..plausibility import hold_physical, implausible, unidentified
from ..robot import Robot
from ..sanity import fit_problems
from ..solver import SolveOptions, solve
from ..spec import EffectInstance, parse_spec
from ..tape import parallel_kernels
from .candidates import Candidate, candidates, data_candidates
from .fit import hold_near_dependent, range_cv
from .floor import log10_chi2_sf, noise_floor, noise_sigma, rms_at
from .options import AT_FLOOR, NOISE_MM_MAX, DiagnoseOptions, NoNoiseFloor, Progress
from .select import search
from .verdict import enough_data, hold_breakdown, make_report, make_verdict, recommended
from .where import where

__all__ = ["AT_FLOOR", "NOISE_MM_MAX", "Candidate", "DiagnoseOptions", "Diagnosis", "NoNoiseFloor", "Progress",
           "candidates", "data_candidates", "diagnose", "log10_chi2_sf", "noise_floor", "where"]


@dataclass
class Diagnosis:
    report: dict
    model: FlexibleModel
    """The final model: the baseline plus the added effects, calibrated."""
    baseline: FlexibleModel
    """The current model as calibrated at the start."""


def diagnose(robot: Robot, train: Dataset, hold: Dataset, spec: str | list[EffectInstance],
             opts: DiagnoseOptions | None = None, progress: Progress | None = None,
             should_stop: Callable[[], bool] | None = None) -> Diagnosis:
    """Diagnose the gap between ``spec`` (the current model) and the measurements (see the module docstring).

    Effects and prior weights are chosen on ``train`` alone (score tests, likelihood ratios and k-fold
    cross-validation over its poses); ``hold`` is only scored, for the report."""
    opts = opts or DiagnoseOptions()
    with parallel_kernels(opts.threads):
        return _Run(robot, train, hold, spec, opts, progress, should_stop).diagnose()


class _Run:
    """One diagnosis: its data, the noise σ and floor, and the held-out scoring (the tracker frame refitted first
    with ``holdout_tracker='refit'``)."""

    def __init__(self, robot: Robot, train: Dataset, hold: Dataset, spec: str | list[EffectInstance],
                 opts: DiagnoseOptions, progress: Progress | None, should_stop: Callable[[], bool] | None):
        if hold.n_obs == 0 or train.n_obs == 0:
            which = "held-out" if hold.n_obs == 0 else "training"
            raise NotEnoughData(f"{(hold if hold.n_obs == 0 else train).source}: the diagnosis has no {which} "
                                f"readings ({len(train.pose_ids)} training poses, {len(hold.pose_ids)} held out; "
                                "every target hidden or left out): it needs at least one pose on each side to score "
                                "its findings — measure more poses or hold out another share")
        self.robot, self.train, self.hold, self.spec, self.opts = robot, train, hold, spec, opts
        self.progress, self.should_stop = progress, should_stop
        self.sigma, self.floor_source = noise_sigma(train, opts)
        self.floor = float(np.sqrt(3) * self.sigma)
        self.insts = parse_spec(robot, spec) if isinstance(spec, str) else list(spec)
        self.enough: dict = {}
        """Whether the training poses are enough for the candidates (REPORT ``data.enough``)."""
        self.unidentified: list[dict] = []
        """The candidates whose variable the training data do not vary enough (REPORT ``rejected_implausible``)."""
        if opts.holdout_tracker not in ("same", "refit"):
            raise ValueError(f"holdout_tracker must be 'same' or 'refit', got {opts.holdout_tracker!r}")

    def say(self, frac: float, msg: str) -> None:
        if self.progress:
            self.progress(frac, msg)

    def seen_by_hold(self, m: FlexibleModel) -> FlexibleModel:
        return refit_tracker(m, self.hold) if self.opts.holdout_tracker == "refit" else m

    def hold_rms(self, m: FlexibleModel) -> float:
        return rms_at(self.seen_by_hold(m), self.hold)

    def diagnose(self) -> Diagnosis:
        cal, folds, base = self.gap()
        model, held = hold_near_dependent(cal.model, self.train, self.sigma)
        where_before = self.where(model)
        model, steps, ranked_first, current_hold, rejected, unphysical, n_candidates = self.which(model, folds, base)
        held_final: list[dict] = []
        if steps:
            held_final = self.physical(model)
            if held_final:
                current_hold = self.hold_rms(model)
        report = self.how_far(model, cal, folds, base, where_before, (ranked_first, n_candidates, steps),
                              current_hold)
        report["baseline"]["held_parameters"] = held
        report["rejected_after_fit"] = rejected
        report["rejected_implausible"] = self.unidentified + unphysical
        report["final_clamped"] = held_final
        report["recommended"] = recommended(report["steps"], base[1])
        report["data"]["enough"] = self.enough
        self.say(1.0, "done")
        return Diagnosis(report, model, cal.model)

    def physical(self, model: FlexibleModel) -> list[dict]:
        """The final model held where real robots are, as `cockpit calibrate` holds a fit
        (:func:`kinematics.plausibility.hold_physical`): what the data leave free and a fit put where no robot is
        gets a prior; what the data put there — a base parameter the chosen effects pushed out, like the UR10's
        wrist_3 offset at −19.8° beside its transmission tables, where only the curvature of a point 5.5 mm from
        the axis tells it from the point's own offset — is held at its range's edge, unless the training RMS rises
        by more than :data:`kinematics.plausibility.CLAMP_RMS_RISE`. In place; the parameters clamped (REPORT.json
        ``final_clamped``)."""
        if not implausible(model):  # nothing outside: no refit
            return []
        opts = SolveOptions(sigma_ref=self.sigma)
        first = solve(model, self.train, opts, should_stop=self.should_stop)
        _, _, clamped = hold_physical(model, first, lambda: solve(model, self.train, opts, should_stop=self.should_stop),
                                      lambda r: bool(fit_problems(self.robot, r)[0]))
        return clamped

    def gap(self) -> tuple[Calibration, np.ndarray, tuple[float, float, float]]:
        """1. The current model calibrated on the training poses; its cross-validated (k-fold), held-out and
        leave-range-out cross-validated RMS [m]."""
        self.say(0.02, "calibrating the current model")
        cal = calibrate(FlexibleModel(self.robot, self.insts), self.train, None, should_stop=self.should_stop)
        folds = pose_folds(self.train, self.opts.folds, self.opts.cv_seed)
        base_hold, base_cv = self.hold_rms(cal.model), cv_rms(cal.model, self.train, folds, self.sigma)
        return cal, folds, (base_cv, base_hold, range_cv(cal.model, self.train, self.sigma))

    def where(self, model: FlexibleModel) -> list[dict]:
        """2. Structure in the held-out residuals."""
        self.say(0.15, "looking for structure in the held-out residuals")
        return where(self.seen_by_hold(model), self.hold, self.sigma)

    def which(self, model: FlexibleModel, folds: np.ndarray, base: tuple[float, float, float]
              ) -> tuple[FlexibleModel, list[dict], list[dict], float, list[dict], list[dict], int]:
        """3. The candidates the training data can determine, and the forward search over them (training poses
        only); the others are recorded (:attr:`unidentified`)."""
        opts = self.opts
        proposed = candidates(model, opts) + (data_candidates(model, self.train) if opts.data_sized else [])
        cands = self.identifiable(proposed)
        self.enough = enough_data(model, [sum(len(i.kind.declare(self.robot, i)) for i in c.instances)
                                          for c in cands], self.train)
        if not self.enough["enough"]:
            self.say(0.18, self.enough["text"])
        found = search(model, self.train, self.hold_rms, cands, self.sigma, self.floor, opts, folds, base,
                       self.say, self.should_stop)
        return (*found, len(cands))

    def identifiable(self, proposed: list[Candidate]) -> list[Candidate]:
        """The candidates whose variable the training data vary enough (:meth:`Effect.unidentified`); the others
        go to :attr:`unidentified`, one record per effect and location with how many sizes and why."""
        keep: list[Candidate] = []
        dropped: dict[tuple[str, str], dict] = {}
        for c in proposed:
            why = unidentified(self.robot, c.instances, self.train)
            if why is None:
                keep.append(c)
            else:
                rec = dropped.setdefault((c.effect, c.location), {"label": f"{c.effect}@{c.location}",
                                                                  "candidates": 0, "why": why})
                rec["candidates"] += 1
        self.unidentified = list(dropped.values())
        return keep

    def how_far(self, model: FlexibleModel, cal: Calibration, folds: np.ndarray, base: tuple[float, float, float],
                where_before: list[dict], found: tuple[list[dict], int, list[dict]], current_hold: float) -> dict:
        """4. The held-out RMS before and after, the verdict, what is left and REPORT.json."""
        ranked_first, n_candidates, steps = found
        self.say(0.93, "final residual structure and what is left")
        final_hold = self.seen_by_hold(model)
        where_after = where(final_hold, self.hold, self.sigma)
        verdict = make_verdict(steps, base[1], current_hold, self.floor, where_after)
        verdict["remaining_breakdown"] = hold_breakdown(final_hold, self.hold, self.sigma)
        verdict["remaining_text"] = describe(verdict["remaining_breakdown"])
        return make_report(self.robot, self.spec, self.insts, cal, (self.train, self.hold, folds),
                           (self.sigma, self.floor, self.floor_source), base, (where_before, where_after),
                           ranked_first, n_candidates, steps, verdict, model, self.opts)
