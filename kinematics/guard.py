"""Calibrations that do not extrapolate worse than rigid: the effects a model carries beyond what its data support.

A calibration written for use (:func:`calibrate_for_use`: ``cockpit calibrate``, the server's) measures its own
error by a leave-block-out cross-validation over its training poses (:mod:`kinematics.model_error`: each quarter
of the poses at one end of a joint's range predicted from the rest) and compares it with rigid's
(:func:`kinematics.model_error.against_rigid`). When the richer model does worse there, some of its effects fit
the training ranges at the cost of what lies beyond them — a sinusoid fitted to a stretch of a turn, a compliance
that trades against the geometry. Those effects are found and held at their nominal values
(:func:`hold_extrapolating`): the kinds of effect first (leave each kind out, refit, measure), the one whose
absence lowers the leave-block-out RMS the most by more than :data:`HOLD_GAIN` held; then each instance of that
kind given back alone, kept when it lowers the figure again — until the model is no longer worse than rigid, or
nothing held helps; then each effect beyond rigid whose absence leaves the figure within :data:`HOLD_GAIN` of the
best seen, one at a time (the simplest model as good as the best), within :data:`MAX_FITS` fits. Every step is a
calibration on the training poses alone (the held-out poses choose nothing); REPORT.json ``held_extrapolating``
lists what was tried and held, with the figures. Before any of it, the effects the training data cannot determine
are left out (:func:`held_unidentified`: ``held_unidentified``).

UR10 series C (shoulder_pan over 128°, shoulder_lift exercised over 64°): ``seed`` without the shoulder_lift
eccentricity (left out: less than a quarter turn) 1.09× rigid's leave-block-out RMS; its five other
eccentricities, the elbow's joint compliance and both link compliances held (18 fits), what is left — rigid + joint
compliance at shoulder_lift — predicts series D (another day, shoulder_pan over 404°) at 0.638 mm where ``seed``
as fitted predicts 1.523 and rigid 0.798 (``bench/limits.py``). What the folds cannot see — an effect harmless over
a quarter of each range and harmful far beyond it — stays, and the model's σ grows there
(:func:`kinematics.model_error.model_sigma`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .calibrate import RIGID_EFFECTS, Calibration, calibrate
from .errors import CockpitError
from .measurements import Dataset
from .model import FlexibleModel
from .model_error import WORSE_THAN_RIGID, against_rigid, attach, estimate
from .solver import Cancelled
from .spec import EffectInstance, sort_instances

HOLD_GAIN = 0.01
"""An effect is held when leaving it out lowers the leave-block-out RMS by more than this share (1 %: above the
folds' scatter between refits of one model from other starts, well below the 5 % that says a model extrapolates
worse than rigid)."""

MAX_FITS = 24
"""The most fits the search tries (each a calibration and its leave-block-out cross-validation: seconds to tens of
seconds on a few thousand poses). ``seed`` needs 13–19; ``full``, fourteen kinds of effect, more: the search stops
there with the model it has reached (``budget_reached``)."""

Note = Callable[[str], None]


class _OutOfFits(Exception):
    """The search has tried :data:`MAX_FITS` fits."""


def calibrate_for_use(model: FlexibleModel, train: Dataset, holdout: Dataset | None, *, keep_all: bool = False,
                      note: Note | None = None, **kw: Any) -> Calibration:
    """:func:`kinematics.calibrate.calibrate` with ``pin``, the model's own error measured
    (:func:`kinematics.model_error.attach`: REPORT.json ``model_error``), compared with rigid's
    (``against_rigid``, its text among the ``warnings`` when worse) and, unless ``keep_all``: the effects the
    training data cannot determine left out before the fit (:func:`held_unidentified`: ``held_unidentified``),
    and those that make the model extrapolate worse than rigid held (:func:`hold_extrapolating`:
    ``held_extrapolating``) and the model fitted again without them. ``kw``: :func:`calibrate`'s other options;
    ``note``: a line per step."""
    start = model.with_effects([])  # the values the fit starts from, for the fits without some effects
    unknown = [] if keep_all else held_unidentified(model, train)
    if unknown:
        names = {u["effect"] for u in unknown}
        model = start = _subset(start, [i for i in model.effects if i.label not in names])
    cal = calibrate(model, train, holdout, pin=True, **kw)
    own = cal.report["model_error"] = attach(cal.model, train, cal.result.sigma_hat)
    vs = against_rigid(cal.model, train, own)
    if vs is not None and vs["worse"] and not keep_all:
        def fit(insts: list[EffectInstance]) -> Calibration:
            return calibrate(_subset(start, insts), train, None, pin=True, **_quiet(kw))

        kept, record = hold_extrapolating(cal.model, train, fit, vs["cv_block_rms_mm"],
                                          vs["rigid_cv_block_rms_mm"], note)
        if record["held"]:
            cal = calibrate(_subset(start, kept), train, holdout, pin=True, **kw)
            own = cal.report["model_error"] = attach(cal.model, train, cal.result.sigma_hat)
            vs = against_rigid(cal.model, train, own, rigid_cv=vs["rigid_cv_block_rms_mm"])
            cal.report.setdefault("warnings", []).append(record["text"])
        cal.report["held_extrapolating"] = record
    if unknown:
        cal.report["held_unidentified"] = unknown
        cal.report.setdefault("warnings", []).append(unidentified_text(unknown))
    if vs is not None:
        cal.report["against_rigid"] = vs
        if vs["worse"]:
            cal.report.setdefault("warnings", []).append(vs["text"])
    return cal


def held_unidentified(model: FlexibleModel, train: Dataset) -> list[dict]:
    """The effects of ``model`` beyond rigid that ``train`` cannot determine — the variable each is a function of
    does not vary enough (:meth:`kinematics.effects.base.Effect.not_for_use`: the temperature's span, the time's,
    how much of a turn a joint was exercised over) — each as ``effect`` (its label) and ``why``."""
    out = []
    for inst in model.effects:
        if inst.effect in RIGID_EFFECTS:
            continue
        why = inst.kind.not_for_use(model.robot, inst, train)
        if why is not None:
            out.append({"effect": inst.label, "why": why})
    return out


def unidentified_text(found: list[dict]) -> str:
    """The warning of :func:`held_unidentified`'s effects."""
    first = "; ".join(f"{f['effect']}: {f['why']}" for f in found[:3])
    more = f" and {len(found) - 3} more" if len(found) > 3 else ""
    return (f"left out {len(found)} effects the training data cannot determine ({first}{more}; REPORT.json "
            "held_unidentified); measure over the ranges they need, or `cockpit calibrate --keep-all` fits them")


def hold_extrapolating(model: FlexibleModel, train: Dataset, fit: Callable[[list[EffectInstance]], Calibration],
                       own_cv: float, rigid_cv: float, note: Note | None = None
                       ) -> tuple[list[EffectInstance], dict]:
    """The effects of ``model`` to keep, and REPORT.json's ``held_extrapolating``: ``cv_block_rms_mm`` (as fitted),
    ``rigid_cv_block_rms_mm``, ``tried`` (each model tried: ``without`` or ``with`` the effects named, its
    ``cv_block_rms_mm``, ``failed`` when its fit failed), ``held`` (labels), ``final_cv_block_rms_mm`` and
    ``text``. ``fit`` calibrates a model of the instances given on ``train``.

    Two passes. The kinds: while the model does worse than rigid, the kind of effect whose absence lowers the
    figure most (by more than :data:`HOLD_GAIN`) is held, then each of its instances given back alone that lowers
    it again. The instances: then each effect beyond rigid whose absence leaves the figure within
    :data:`HOLD_GAIN` of the best one seen is held too, one at a time (the simplest model as good as the best —
    cross-validation's one-standard-error rule): a model found to extrapolate badly keeps only what the
    extrapolating folds support."""
    search = _Search(model, train, fit, note)
    search.current, search.cv_now = list(model.effects), own_cv
    try:
        search.by_kind(rigid_cv)
        search.by_instance()
        budget = False
    except _OutOfFits:
        budget = True
    current, cv_now = search.current, search.cv_now
    kept = {i.label for i in current}
    held = [i.label for i in model.effects if i.label not in kept]
    out = {"cv_block_rms_mm": own_cv, "rigid_cv_block_rms_mm": rigid_cv, "tried": search.tried, "held": held,
           "final_cv_block_rms_mm": cv_now, "budget_reached": budget}
    out["text"] = (f"held at their nominal values {len(held)} effects that extrapolate worse than the model "
                   f"without them ({', '.join(held)}): leave-block-out RMS {own_cv:.4f} mm with them, {cv_now:.4f} "
                   f"mm without (rigid {rigid_cv:.4f} mm)"
                   + (f"; the search stopped after {MAX_FITS} fits" if budget else "")
                   + "; `cockpit calibrate --keep-all` fits them" if held else "")
    return current, out


class _Search:
    """The fits of :func:`hold_extrapolating`, each scored once by its leave-block-out RMS."""

    def __init__(self, model: FlexibleModel, train: Dataset, fit: Callable[[list[EffectInstance]], Calibration],
                 note: Note | None) -> None:
        self.model, self.train, self.fit, self.note = model, train, fit, note
        self.cache: dict[tuple[str, ...], float] = {}
        self.tried: list[dict] = []
        self.current: list[EffectInstance] = []
        self.cv_now = float("inf")

    def score(self, insts: list[EffectInstance], what: dict) -> float:
        """The leave-block-out RMS [mm] of ``insts`` calibrated on the training poses (inf: the fit failed)."""
        key = tuple(sorted(i.label for i in insts))
        if key not in self.cache:
            if len(self.cache) >= MAX_FITS:
                raise _OutOfFits
            try:
                cal = self.fit(sort_instances(self.model.robot, insts))
                found = estimate(cal.model, self.train, cal.result.sigma_hat)
                cv = float("inf") if found is None else float(found["cv_block_rms_mm"])
            except Cancelled:
                raise  # the user stopped the calibration: not a fit that failed
            except CockpitError:
                cv = float("inf")
            self.cache[key] = cv
            ok = cv < float("inf")
            self.tried.append({**what, "cv_block_rms_mm": cv if ok else None} | ({} if ok else {"failed": True}))
            if self.note is not None:
                self.note(f"  {_what(what)}: leave-block-out RMS " + (f"{cv:.4f} mm" if ok else "(the fit failed)"))
        return self.cache[key]

    def by_kind(self, rigid_cv: float) -> None:
        """The kinds pass: while worse than rigid, hold the kind whose absence helps most, give back what helps."""
        while self.cv_now > rigid_cv * WORSE_THAN_RIGID:
            current = self.current
            kinds = sorted({i.effect for i in current if i.effect not in RIGID_EFFECTS})
            without = {k: self.score([i for i in current if i.effect != k], {"without": k}) for k in kinds}
            best = min(kinds, key=lambda k: without[k], default=None)
            if best is None or not without[best] < self.cv_now * (1 - HOLD_GAIN):
                return
            self.current, self.cv_now = [i for i in current if i.effect != best], without[best]
            group = [i for i in current if i.effect == best]
            alone = {i.label: self.score(self.current + [i], {"with": i.label}) for i in group} if len(group) > 1 else {}
            for inst in sorted(group, key=lambda i: alone.get(i.label, self.cv_now)):
                if not alone.get(inst.label, self.cv_now) < self.cv_now * (1 - HOLD_GAIN):
                    break  # alone it does not help: nor with the others
                back = self.current + [inst]
                s = self.score(back, {"with": ", ".join(i.label for i in back if i.effect == best)})
                if s < self.cv_now * (1 - HOLD_GAIN):
                    self.current, self.cv_now = back, s

    def by_instance(self) -> None:
        """The instances pass: hold one at a time each effect whose absence stays within the gain of the best."""
        best_seen = self.cv_now
        while True:
            beyond = [i for i in self.current if i.effect not in RIGID_EFFECTS]
            without = {i.label: self.score([j for j in self.current if j is not i], {"without": i.label})
                       for i in beyond}
            drop = min(beyond, key=lambda i: without[i.label], default=None)
            if drop is None or not without[drop.label] <= best_seen * (1 + HOLD_GAIN):
                return
            self.current, self.cv_now = [i for i in self.current if i is not drop], without[drop.label]
            best_seen = min(best_seen, self.cv_now)


def _subset(start: FlexibleModel, insts: list[EffectInstance]) -> FlexibleModel:
    """A model of ``insts`` starting from ``start``'s values of the parameters they share."""
    out = FlexibleModel(start.robot, sort_instances(start.robot, insts))
    out.registry.take(start.registry)
    return out


def _quiet(kw: dict) -> dict:
    """:func:`calibrate`'s options for a fit tried on the way: no progress of its own, no held-out ids."""
    return {k: v for k, v in kw.items() if k not in ("progress", "holdout_ids", "holdout_tracker")}


def _what(what: dict) -> str:
    return f"without {what['without']}" if "without" in what else f"with {what['with']}"
