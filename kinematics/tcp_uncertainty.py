"""What the measurements cannot determine at each named TCP, and how uncertain every TCP is.

The targets (SMRs) are what the tracker sees; a TCP is a point the targets carry. Some parameter combinations
move no target at all — e.g. the three nests shifted together along the flange axis and the flange shifted
back along it, or the nests turned about that axis and the last joint turned back — yet they move the TCP.
Those TCP motions are *undetermined* by the data: only what is known about the nests (the cell file's
``nest_tolerance_mm``, a prior on ``smr_offset``) bounds them.

Method, over the fitted parameters plus those the identifiability analysis fixed (they span the null space):

- ``J`` the measurement Jacobian (training readings) [m/SI], ``G`` the prior rows [1/SI], σ_n the noise σ per
  axis; information ``H = JᵀJ/σ_n² + GᵀG``, posterior covariance ``Σ = H⁺`` (columns scaled to unit norm first);
- per TCP and pose k, ``A_k`` (6, P): the TCP's position and rotation in its own (tool) axes per parameter;
- the TCP motions the data cannot see: the part of ``Ā = mean_k A_k`` orthogonal to the row space of ``J``;
  its left singular vectors above 10⁻³ of ``|Ā|`` are the undetermined directions, split into pure
  translations and rotations (with the translation a rotation drags along at that TCP);
- uncertainty: ``mean_k A_k Σ A_kᵀ`` (6, 6), read along each direction; unbounded (None) without a prior.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .compensate import model_for_tcp
from .effects.smr_offset import SmrOffset
from .measurements import Dataset
from .model import FlexibleModel
from .transforms import Array

REL_TOL = 1e-3
"""A TCP direction counts as undetermined (or unbounded) when more than this share of it is unseen (numerical
noise is ~10⁻⁶; a truly unseen direction is of order one)."""
NULL_TOL = 1e-12
"""Relative eigenvalue of the scaled information below which a parameter direction is unseen by the data."""


def _tcp_jacobian(model: FlexibleModel, data: Dataset, tcp: str | None) -> tuple[Array, Array]:
    """(K, 6, P) tool-frame TCP Jacobian over the active parameters [m, rad per SI], and R_tcp (K, 3, 3)."""
    m = model_for_tcp(model, tcp)
    pred = m.predict(data.q, data.context(), frame="tracker", jacobian=True)
    assert pred.J is not None and pred.J_rot is not None
    Jp = pred.J[:, -1].copy()  # (K, 3, P)
    from .tcps import find_tcp

    t = find_tcp(model.robot, tcp)
    reg = model.registry
    if t.target is not None and model.has(SmrOffset.name, t.target):
        # the TCP at a target moves with that target's offset
        col = np.full(len(reg), -1)
        col[reg.active] = np.arange(int(reg.active.sum()))
        R_flange = pred.R_tcp @ m.robot.T_flange_tcp[:3, :3].T
        for c, i in enumerate(reg.select(SmrOffset.name, t.target)):
            if col[i] >= 0:
                Jp[:, :, col[i]] += R_flange[:, :, c]
    RT = np.swapaxes(pred.R_tcp, -1, -2)
    return np.concatenate([RT @ Jp, RT @ pred.J_rot], axis=1), pred.R_tcp


def _describe(v: Array, names: list[str], top: int = 6) -> list[dict]:
    order = np.argsort(-np.abs(v))[:top]
    big = np.abs(v).max()
    return [{"parameter": names[i], "coefficient": round(float(v[i] / big), 4)} for i in order
            if abs(v[i]) > 1e-3 * big]


def _direction(u: Array, kind: str, cov: Array, Abar: Array, A_perp: Array, Vr: Array, D: Array,
               names: list[str], model: FlexibleModel, estimable: Callable[[Array], bool]) -> tuple[dict, bool]:
    """One undetermined TCP direction ``u`` (translation or rotation): its record and whether a prior bounds it."""
    if kind == "translation":
        u = u / np.linalg.norm(u[:3])
        t_dir, r_ax = u[:3], np.zeros(3)
        var = float(t_dir @ cov[:3, :3] @ t_dir)
        bounded = estimable(t_dir @ Abar[:3])
    else:
        u = u / np.linalg.norm(u[3:])
        t_dir, r_ax = u[:3], u[3:]
        var = float(r_ax @ cov[3:, 3:] @ r_ax)
        bounded = estimable(r_ax @ Abar[3:])
    # the parameter combination: unseen by the data, it moves the TCP by u
    coef = np.linalg.lstsq(A_perp, u, rcond=None)[0]
    v = (coef - Vr @ (Vr.T @ coef)) / D
    sig = float(np.sqrt(max(var, 0.0))) if bounded else None
    rec: dict = {"kind": kind}
    if kind == "translation":
        rec["direction_tool"] = np.round(t_dir, 4).tolist()
        rec["sigma_mm"] = None if sig is None else sig * 1e3
    else:
        rec["axis_tool"] = np.round(r_ax, 4).tolist()
        rec["sigma_deg"] = None if sig is None else float(np.degrees(sig))
        rec["translation_mm_per_deg"] = np.round(t_dir * 1e3 * np.pi / 180, 6).tolist()
    rec["bounded_by"] = ("the nest tolerance (prior on smr_offset)" if bounded else
                         "nothing: the measurements do not see it; state nest_tolerance_mm in the "
                         "cell file (the nests' positions relative to the TCPs, e.g. from a CMM)")
    rec["parameters"] = _describe(v, names)
    rec["what"] = _what(rec, model)
    return rec, bounded


def tcp_uncertainty(model: FlexibleModel, data: Dataset, sigma_n: float, fixed: list[str] | None = None) -> dict:
    """The report section ``tcp_uncertainty`` (mm, deg; directions in each TCP's tool axes).

    ``sigma_n``: noise σ per axis of a reading [m]; ``fixed``: parameters the solver held (identifiability).
    """
    reg = model.registry
    saved = reg.active.copy()
    for nm in fixed or []:
        if nm in reg:
            reg.active[reg.index(nm)] = True
    try:
        names = [reg.params[i].name for i in reg.active_indices]
        pred = model.predict(data.q, data.context(), frame="tracker", jacobian=True)
        assert pred.J is not None
        J = pred.J[data.obs_pose, data.obs_target].reshape(-1, len(names)) / sigma_n
        _, G = reg.prior_rows()
        D = np.sqrt(np.sum(J**2, axis=0) + np.sum(G**2, axis=0))
        D[D == 0] = 1.0
        Js, Gs = J / D, G / D
        Hm = Js.T @ Js
        w, V = np.linalg.eigh(Hm)
        seen = w > NULL_TOL * w.max()
        Vr = V[:, seen]  # the row space of J (scaled)
        H = Hm + Gs.T @ Gs
        wh, Vh = np.linalg.eigh(H)
        ok = wh > NULL_TOL * wh.max()
        Sig_s = (Vh[:, ok] / wh[ok]) @ Vh[:, ok].T  # pseudo-inverse, scaled coordinates
        N_H = Vh[:, ~ok]  # directions neither the data nor a prior bound

        def estimable(a: Array) -> bool:
            """A TCP functional a·x (scaled) is bounded when it does not touch the unbounded directions."""
            return bool(np.linalg.norm(N_H.T @ a) <= REL_TOL * max(float(np.linalg.norm(a)), 1e-300))

        any_unbounded = False
        tcps = [t.name for t in model.robot.tcps] or ["TCP"]
        out_tcps = []
        for name in tcps:
            A, _ = _tcp_jacobian(model, data, name if model.robot.tcps else None)
            As = A / D  # per scaled parameter
            Abar = As.mean(axis=0)  # (6, P)
            A_perp = Abar - (Abar @ Vr) @ Vr.T  # rows: metres and radians (1 rad ~ 1 m)
            U, s, _ = np.linalg.svd(A_perp, full_matrices=False)
            und = U[:, s > REL_TOL * max(float(np.linalg.norm(Abar)), 1e-300)]
            cov = np.einsum("kip,pq,kjq->ij", As, Sig_s, As, optimize=True) / len(As)  # (6, 6) [m², rad²]
            directions = []
            if und.shape[1]:
                # translation-only combinations first, then rotations (normalised to a unit angle)
                _, sv, vt = np.linalg.svd(und[3:, :])
                rank_r = int(np.sum(sv > 1e-6))
                basis = [(und @ vt[k], "translation") for k in range(rank_r, und.shape[1])]
                basis += [(und @ vt[k], "rotation") for k in range(rank_r)]
                for u, kind in basis:
                    rec, bounded = _direction(u, kind, cov, Abar, A_perp, Vr, D, names, model, estimable)
                    any_unbounded = any_unbounded or not bounded
                    directions.append(rec)
            sd = np.sqrt(np.clip(np.diag(cov), 0, None))
            pos_ok = [estimable(Abar[i]) for i in range(3)]
            rot_ok = [estimable(Abar[3 + i]) for i in range(3)]
            out_tcps.append({
                "tcp": name,
                "sigma_position_mm": {a: (float(sd[i] * 1e3) if pos_ok[i] else None) for i, a in enumerate("xyz")},
                "sigma_rotation_deg": {a: (float(np.degrees(sd[3 + i])) if rot_ok[i] else None)
                                       for i, a in enumerate(("rx", "ry", "rz"))},
                "undetermined": directions,
            })
        nest = {t.name: (None if i >= len(model.robot.nest_sigma) or not np.isfinite(model.robot.nest_sigma[i])
                         else float(model.robot.nest_sigma[i] * 1e3)) for i, t in enumerate(model.robot.targets)}
        return {"noise_sigma_mm": sigma_n * 1e3, "nest_tolerance_mm": nest, "bounded": not any_unbounded,
                "tcps": out_tcps}
    finally:
        reg.active[:] = saved


def _what(rec: dict, model: FlexibleModel) -> str:
    axes = "xyz"
    if rec["kind"] == "translation":
        v = np.array(rec["direction_tool"])
        k = int(np.argmax(np.abs(v)))
        txt = f"translation along the tool {axes[k]} axis" if abs(v[k]) > 0.999 else f"translation along {v.tolist()}"
    else:
        v = np.array(rec["axis_tool"])
        k = int(np.argmax(np.abs(v)))
        txt = f"rotation about the tool {axes[k]} axis" if abs(v[k]) > 0.999 else f"rotation about {v.tolist()}"
        drag = np.linalg.norm(rec["translation_mm_per_deg"])
        if drag > 1e-6:
            txt += f" (moving this TCP {drag:.4f} mm per degree)"
    smr = SmrOffset.name + "."
    nests = sorted({p["parameter"].split(".")[1] for p in rec["parameters"] if p["parameter"].startswith(smr)})
    other = [p["parameter"] for p in rec["parameters"] if not p["parameter"].startswith(smr)]
    if nests and other:
        how = "shifted together along" if rec["kind"] == "translation" else "turned together about"
        txt += f": the nests {', '.join(nests)} {how} it cannot be told from {' / '.join(other[:2])}"
    return txt
