"""The diagnosis report as one self-contained HTML page: inline SVG plots, no scripts, no network."""

from __future__ import annotations

import html
import json

import numpy as np

from kinematics.diagnosis import Diagnosis
from kinematics.measurements import Dataset
from kinematics.residuals import residuals

W, H, PAD = 560, 220, 44
COLORS = ("#d62728", "#2ca02c", "#1f77b4")


def _axes(title: str, xlabel: str, ylabel: str, x0: float, x1: float, y0: float, y1: float) -> list[str]:
    out = [f'<svg width="{W}" height="{H}" viewBox="0 0 {W} {H}" xmlns="http://www.w3.org/2000/svg">',
           f'<rect x="{PAD}" y="10" width="{W - PAD - 10}" height="{H - PAD - 10}" fill="#fafafa" stroke="#999"/>',
           f'<text x="{W / 2}" y="{H - 6}" text-anchor="middle" font-size="11">{html.escape(xlabel)}</text>',
           f'<text x="12" y="{H / 2}" text-anchor="middle" font-size="11" transform="rotate(-90 12 {H / 2})">'
           f'{html.escape(ylabel)}</text>',
           f'<text x="{PAD + 4}" y="24" font-size="12" font-weight="bold">{html.escape(title)}</text>']
    for v, y in ((y0, H - PAD), (y1, 10)):
        out.append(f'<text x="{PAD - 4}" y="{y + 4}" text-anchor="end" font-size="10">{v:.3g}</text>')
    for v, x in ((x0, PAD), (x1, W - 10)):
        out.append(f'<text x="{x}" y="{H - PAD + 14}" text-anchor="middle" font-size="10">{v:.3g}</text>')
    return out


def scatter(title: str, xlabel: str, ylabel: str, x: np.ndarray, series: list[tuple[str, np.ndarray]]) -> str:
    """Scatter of several series against one x."""
    ys = np.concatenate([s for _, s in series]) if series else np.zeros(1)
    x0, x1 = float(np.min(x)), float(np.max(x))
    lim = float(np.max(np.abs(ys))) or 1.0
    y0, y1 = -lim, lim
    sx = (W - PAD - 10) / max(x1 - x0, 1e-12)
    sy = (H - PAD - 10) / (y1 - y0)
    out = _axes(title, xlabel, ylabel, x0, x1, y0, y1)
    out.append(f'<line x1="{PAD}" x2="{W - 10}" y1="{10 + (y1 - 0) * sy:.1f}" y2="{10 + (y1 - 0) * sy:.1f}" '
               'stroke="#bbb"/>')
    for (_name, y), c in zip(series, COLORS, strict=False):
        pts = "".join(f'<circle cx="{PAD + (xi - x0) * sx:.1f}" cy="{10 + (y1 - yi) * sy:.1f}" r="1.6"/>'
                      for xi, yi in zip(x, y, strict=True))
        out.append(f'<g fill="{c}" fill-opacity="0.6">{pts}</g>')
    for k, ((name, _), c) in enumerate(zip(series, COLORS, strict=False)):
        out.append(f'<text x="{W - 14}" y="{26 + 13 * k}" text-anchor="end" font-size="11" fill="{c}">'
                   f'{html.escape(name)}</text>')
    out.append("</svg>")
    return "".join(out)


def bars(title: str, labels: list[str], values: list[float], unit: str, line: float | None = None,
         line_label: str = "") -> str:
    """Horizontal bar chart."""
    h = 24 + 18 * len(labels) + 10
    vmax = max(values + ([line] if line else [])) or 1.0
    lw = 260
    out = [f'<svg width="{W + 160}" height="{h}" xmlns="http://www.w3.org/2000/svg">',
           f'<text x="4" y="14" font-size="12" font-weight="bold">{html.escape(title)}</text>']
    for k, (lab, v) in enumerate(zip(labels, values, strict=True)):
        y = 24 + 18 * k
        wbar = (W + 150 - lw) * v / vmax
        out.append(f'<text x="{lw - 6}" y="{y + 12}" text-anchor="end" font-size="11">{html.escape(lab)}</text>'
                   f'<rect x="{lw}" y="{y}" width="{wbar:.1f}" height="14" fill="#1f77b4"/>'
                   f'<text x="{lw + wbar + 4:.1f}" y="{y + 12}" font-size="10">{v:.4g} {unit}</text>')
    if line:
        x = lw + (W + 150 - lw) * line / vmax
        out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="20" y2="{h - 4}" stroke="#d62728" stroke-dasharray="4 3"/>'
                   f'<text x="{x + 3:.1f}" y="{h - 6}" font-size="10" fill="#d62728">{html.escape(line_label)}</text>')
    out.append("</svg>")
    return "".join(out)


def _factor_values(factor: str, hold: Dataset, joint_names: list[str]) -> tuple[np.ndarray, str] | None:
    op = hold.obs_pose
    if factor in joint_names:
        k = joint_names.index(factor)
        scale = 180 / np.pi if factor.startswith("q") or "joint" in factor else 1000.0
        return hold.q[op, k] * scale, f"{factor} [{'deg' if scale > 100 else 'mm'}]"
    if factor == "time_s" and hold.time_s is not None:
        return hold.time_s[op], "time [s]"
    if factor == "temp_c" and hold.temp_c is not None:
        return hold.temp_c[op], "temperature [°C]"
    return None


def render(diag: Diagnosis, hold: Dataset, title: str) -> str:
    rep = diag.report
    robot = diag.model.robot
    floor = rep["noise_floor_mm"]
    e_before = residuals(diag.baseline, hold, jacobian=False).r.reshape(-1, 3) * 1e3
    e_after = residuals(diag.model, hold, jacobian=False).r.reshape(-1, 3) * 1e3
    parts = [f"<h1>{html.escape(title)}</h1>"]
    v = rep["verdict"]
    b = rep["baseline"]
    parts.append(f"<p><b>Verdict: {html.escape(v['status'])}</b> — held-out RMS {b['holdout_rms_mm']:.4f} mm "
                 f"with <code>{html.escape(str(b['model']))}</code>, {v['remaining_rms_mm']:.4f} mm after "
                 f"{len(rep['steps'])} added effect(s); noise floor {floor:.4f} mm "
                 f"({html.escape(rep['noise_floor_source'])}), remaining / floor = {v['remaining_vs_floor']:.2f}.</p>")
    labels = ["baseline: " + str(rep["baseline"]["model"])[:40]] + [
        f"+ {s['effect']}@{s['location']}" + (f"({';'.join(f'{k}={x}' for k, x in s['options'].items())})"
                                              if s["options"] else "") for s in rep["steps"]]
    values = [rep["baseline"]["holdout_rms_mm"]] + [s["holdout_rms_mm_after"] for s in rep["steps"]]
    parts.append(bars("How far: held-out RMS after each added effect", labels, values, "mm", floor, "noise floor"))
    top = rep["where"][:12]
    parts.append(bars("Where: share of the held-out residual each factor explains (most significant first)",
                      [f"{w['factor']}: {w['what'][:38]}" for w in top], [w["strength"] for w in top], ""))
    if rep["candidates"]:
        parts.append(bars("Which: refitted candidates of the first step (held-out RMS)",
                          [c["label"][:44] for c in rep["candidates"]], [c["holdout_rms_mm"] for c in rep["candidates"]],
                          "mm", floor, "noise floor"))
    shown: list[str] = []
    for w in rep["where"]:
        if w["factor"] in shown or len(shown) >= 4:
            continue
        fv = _factor_values(w["factor"], hold, robot.joint_names)
        if fv is None:
            continue
        shown.append(w["factor"])
        x, xl = fv
        for name, e in (("before", e_before), ("after", e_after)):
            parts.append(scatter(f"Residual per axis against {w['factor']} — {name}", xl, "residual [mm]", x,
                                 [(f"{a} ({name})", e[:, i]) for i, a in enumerate("xyz")]))
    parts.append("<h2>Steps</h2><pre>" + html.escape(json.dumps(rep["steps"], indent=1)) + "</pre>")
    parts.append("<h2>Where (all findings)</h2><pre>" + html.escape(json.dumps(rep["where"], indent=1)) + "</pre>")
    style = "body{font-family:sans-serif;max-width:900px;margin:20px auto}svg{display:block;margin:10px 0}"
    return f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>" \
           f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n"
