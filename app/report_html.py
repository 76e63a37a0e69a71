"""The diagnosis report as one self-contained HTML page an engineer can file: tables and inline SVG charts,
a print stylesheet (A4, no split figures or table rows), no scripts, no network.

Charts are plain SVG drawn here (a script-free page cannot use a JavaScript chart library). Every text element
is laid out from an estimate of its width (``text_width``, generous for a sans-serif face) so that nothing falls
outside its view box; ``tests/test_report_html.py`` checks that on the rendered page.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from kinematics.diagnosis import Diagnosis
from kinematics.measurements import Dataset
from kinematics.residuals import residuals
from kinematics.robot import Robot

COLORS = ("#d62728", "#2ca02c", "#1f77b4")
"""x, y, z."""
BAR = "#1f77b4"
FLOOR = "#d62728"
CHAR_EM = 0.62
"""Estimated advance of one character [em]: wide enough for digits and most letters of a sans-serif face."""


def text_width(text: str, size: float) -> float:
    """Estimated rendered width [px] of ``text`` at font size ``size`` [px]."""
    return CHAR_EM * size * len(text)


def _clip(s: str, n: int) -> str:
    """``s`` cut to ``n`` characters, with an ellipsis when cut."""
    return s if len(s) <= n else s[: n - 1].rstrip(" (,;") + "…"


def _esc(v: object) -> str:
    return html.escape(str(v), quote=True)


def _text(x: float, y: float, s: str, size: float = 11, anchor: str = "start", extra: str = "") -> str:
    return (f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size:g}"'
            + ("" if anchor == "start" else f' text-anchor="{anchor}"') + (f" {extra}" if extra else "")
            + f">{_esc(s)}</text>")


def _svg(w: float, h: float, body: list[str], label: str) -> str:
    return (f'<svg viewBox="0 0 {w:.0f} {h:.0f}" width="{w:.0f}" height="{h:.0f}" role="img" '
            f'aria-label="{_esc(label)}" xmlns="http://www.w3.org/2000/svg" '
            f'font-family="Helvetica, Arial, sans-serif">{"".join(body)}</svg>')


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] (about ``n`` of them)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.ceil(lo / step - 1e-9) * step
    return [round(start + k * step, 12) for k in range(int((hi - start) / step + 1e-9) + 1)]


def _fmt(v: float, step: float | None = None) -> str:
    if step is not None and step > 0:
        digits = max(0, -math.floor(math.log10(step) + 1e-9))
        return f"{v:.{digits}f}"
    return f"{v:.4g}"


def bars(title: str, labels: list[str], values: list[float], fmt: str = "{:.4f} mm",
         line: float | None = None, line_label: str = "", width: float = 760) -> str:
    """Horizontal bar chart; labels on the left, each value right of its bar, an optional dashed reference line."""
    size, row = 11.0, 20.0
    texts = [fmt.format(v) for v in values]
    label_w = max([text_width(s, size) for s in labels] + [40.0]) + 10
    value_w = max([text_width(s, size - 1) for s in texts] + [30.0]) + 8
    x0 = label_w
    plot_w = max(width - x0 - value_w, 120.0)
    w = x0 + plot_w + value_w
    top = 26.0
    foot = 16.0 if line is not None else 4.0
    h = top + row * len(labels) + foot
    vmax = max([v for v in values if math.isfinite(v)] + ([line] if line else []) + [1e-12])
    body = [_text(0, 15, title, 12, extra='font-weight="bold"')]
    for k, (lab, v, t) in enumerate(zip(labels, values, texts, strict=True)):
        y = top + row * k
        wb = plot_w * max(v, 0.0) / vmax if math.isfinite(v) else 0.0
        body.append(_text(x0 - 6, y + 12, lab, size, "end"))
        body.append(f'<rect x="{x0:.1f}" y="{y + 2:.1f}" width="{wb:.1f}" height="{row - 6:.0f}" fill="{BAR}"/>')
        body.append(_text(x0 + wb + 4, y + 12, t, size - 1))
    body.append(f'<line x1="{x0:.1f}" x2="{x0:.1f}" y1="{top:.1f}" y2="{top + row * len(labels):.1f}" '
                'stroke="#444"/>')
    if line is not None:
        x = x0 + plot_w * line / vmax
        lab = f"{line_label} {fmt.format(line)}".strip()
        lx = min(x, w - text_width(lab, size - 1) / 2)
        body.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{top - 4:.1f}" y2="{h - foot + 2:.1f}" stroke="{FLOOR}" '
                    'stroke-dasharray="4 3"/>')
        body.append(_text(max(lx, text_width(lab, size - 1) / 2), h - 3, lab, size - 1, "middle",
                          f'fill="{FLOOR}"'))
    return _svg(w, h, body, title)


def scatter(title: str, xlabel: str, ylabel: str, x: np.ndarray, series: list[tuple[str, np.ndarray]],
            ylim: float | None = None, width: float = 370, height: float = 250) -> str:
    """Scatter of several series against one x, with ticks, axis labels and a legend."""
    size = 10.0
    ys = np.concatenate([np.asarray(s, dtype=float) for _, s in series]) if series else np.zeros(1)
    lim = ylim if ylim else float(np.max(np.abs(ys[np.isfinite(ys)]), initial=0.0)) or 1.0
    yt = nice_ticks(-lim, lim, 4)
    y0, y1 = min(yt[0], -lim), max(yt[-1], lim)
    xa, xb = float(np.min(x)), float(np.max(x))
    if xb <= xa:
        xa, xb = xa - 1.0, xb + 1.0
    pad = 0.03 * (xb - xa)
    xt = [t for t in nice_ticks(xa - pad, xb + pad, 5) if xa - pad <= t <= xb + pad]
    ystep = yt[1] - yt[0] if len(yt) > 1 else None
    xstep = xt[1] - xt[0] if len(xt) > 1 else None
    ylabels = [_fmt(t, ystep) for t in yt]
    left = 18 + max(text_width(s, size) for s in ylabels) + 6
    right, top, bottom = 10.0, 34.0, 40.0
    pw, ph = width - left - right, height - top - bottom

    def X(v: float) -> float:
        return left + (v - (xa - pad)) / ((xb + pad) - (xa - pad)) * pw

    def Y(v: float) -> float:
        return top + (y1 - v) / (y1 - y0) * ph

    body = [_text(0, 13, title, 11.5, extra='font-weight="bold"'),
            f'<rect x="{left:.1f}" y="{top:.1f}" width="{pw:.1f}" height="{ph:.1f}" fill="#fafafa" stroke="#999"/>']
    for t, s in zip(yt, ylabels, strict=True):
        body.append(f'<line x1="{left:.1f}" x2="{left + pw:.1f}" y1="{Y(t):.1f}" y2="{Y(t):.1f}" '
                    f'stroke="{"#888" if t == 0 else "#e4e4e4"}"/>')
        body.append(_text(left - 4, Y(t) + 3.5, s, size, "end"))
    for t in xt:
        s = _fmt(t, xstep)
        body.append(f'<line x1="{X(t):.1f}" x2="{X(t):.1f}" y1="{top + ph:.1f}" y2="{top + ph + 4:.1f}" '
                    'stroke="#666"/>')
        tx = min(max(X(t), text_width(s, size) / 2), width - text_width(s, size) / 2)
        body.append(_text(tx, top + ph + 15, s, size, "middle"))
    body.append(_text(left + pw / 2, height - 6, xlabel, size + 1, "middle"))
    cy = top + ph / 2
    body.append(_text(11, cy, ylabel, size + 1, "middle", f'transform="rotate(-90 11 {cy:.1f})"'))
    for (_name, y), c in zip(series, COLORS, strict=False):
        pts = "".join(f'<circle cx="{X(float(xi)):.1f}" cy="{Y(float(yi)):.1f}" r="1.7"/>'
                      for xi, yi in zip(x, y, strict=True) if np.isfinite(yi) and y0 <= yi <= y1)
        body.append(f'<g fill="{c}" fill-opacity="0.55">{pts}</g>')
    lx = left
    for (name, _), c in zip(series, COLORS, strict=False):  # legend in one row under the title
        body.append(f'<circle cx="{lx + 4:.1f}" cy="25" r="3.5" fill="{c}"/>')
        body.append(_text(lx + 11, 28.5, name, size))
        lx += 11 + text_width(name, size) + 12
    return _svg(width, height, body, title)


def factor_values(factor: str, hold: Dataset, robot: Robot) -> tuple[np.ndarray, str] | None:
    """The values of a diagnosis factor at every held-out reading and the axis label with its unit."""
    op = hold.obs_pose
    names = robot.joint_names
    if factor in names:
        k = names.index(factor)
        j = robot.joints[k]
        return hold.q[op, k] * j.file_scale, f"{factor} [{j.unit}]"
    if factor == "time_s" and hold.time_s is not None:
        return hold.time_s[op], "time [s]"
    if factor == "temp_c" and hold.temp_c is not None:
        return hold.temp_c[op], "temperature [°C]"
    return None


def _table(head: list[str], rows: Sequence[Sequence[object]], num: set[int] | None = None, cls: str = "",
           muted: set[int] | None = None) -> str:
    """A table; ``num``: right-aligned (numeric) columns, ``muted``: rows shown greyed."""
    num, muted = num or set(), muted or set()
    th = "".join(f'<th{" class=n" if i in num else ""}>{_esc(h)}</th>' for i, h in enumerate(head))
    body = [f'<tr{" class=fixed" if k in muted else ""}>'
            + "".join(f'<td{" class=n" if i in num else ""}>{_esc(c)}</td>' for i, c in enumerate(r)) + "</tr>"
            for k, r in enumerate(rows)]
    return (f'<table{f" class={cls}" if cls else ""}><thead><tr>{th}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table>')


def _p(rec: dict) -> str:
    p, lp = rec.get("p_value"), rec.get("log10_p")
    if p is not None and p > 0:
        return f"{p:.2g}"
    return f"1e{lp:.0f}" if lp is not None else "–"


def _opts(o: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in o.items()) if o else ""


def _step_label(s: dict) -> str:
    return f"+ {s['effect']}@{s['location']}" + (f" ({_opts(s['options'])})" if s.get("options") else "")


def _finding(w: dict) -> str:
    """A finding in a few words: its description, prefixed by the factor unless it names it."""
    return w["what"] if w["factor"] in w["what"] else f"{w['factor']}: {w['what']}"


def _where_table(where: list[dict]) -> str:
    return _table(["factor", "what", "strength [%]", "p"],
                  [[w["factor"], w["what"], f"{100 * w['strength']:.1f}", _p(w)] for w in where], {2, 3})


def _breakdown(v: dict) -> list[str]:
    """The remaining gap split into its parts (when the diagnosis gives ``verdict.remaining_breakdown``)."""
    br = v.get("remaining_breakdown")
    if not isinstance(br, dict):
        return []
    parts = [("noise_mm", "measurement noise"), ("repeatability_mm", "repeatability"),
             ("time_temperature_mm", "time / temperature (upper bound)"), ("pose_dependent_mm", "pose-dependent"),
             ("other_mm", "other")]
    known = [(lab, float(br[k])) for k, lab in parts if isinstance(br.get(k), int | float)]
    out = ["<section><h2>What the remaining gap is made of</h2>"]
    total = br.get("remaining_rms_mm", v.get("remaining_rms_mm"))
    if isinstance(total, int | float):
        out.append(f"<p>{float(total):.4f} mm held-out RMS left, split into parts that add up in quadrature"
                   + (f" ({_esc(br['method'])})" if br.get("method") else "") + ".</p>")
    if v.get("remaining_text"):
        out.append(f"<p><b>{_esc(v['remaining_text'])}</b></p>")
    if known:
        out.append("<figure>" + bars("Remaining held-out RMS by source [mm]", [lab for lab, _ in known],
                                     [x for _, x in known]) + "</figure>")
        rows = [[lab, f"{float(br[k]):.4f}" if isinstance(br.get(k), int | float) else "– (no repeated poses)"]
                for k, lab in parts if k in br]
        out.append(_table(["source", "RMS [mm]"], rows, {1}))
    where = br.get("pose_dependent_where") or v.get("pose_dependent_where")
    if isinstance(where, list) and where:
        out.append("<h3>Where the pose-dependent part lies</h3>")
        rows = []
        for w in where:
            if not isinstance(w, dict):
                rows.append([str(w), "", "", ""])
                continue
            rng, unit = w.get("range"), w.get("unit", "")
            span = ""
            if isinstance(rng, list) and len(rng) == 2:
                d = max(0, 1 - math.floor(math.log10(max(abs(rng[1] - rng[0]), 1e-9))))  # a tenth of the range
                span = f"{rng[0]:.{d}f} … {rng[1]:.{d}f} {unit}"
            share = w.get("share", w.get("strength"))
            rows.append([w.get("factor", ""), f"{100 * float(share):.0f}" if isinstance(share, int | float) else "",
                         span, f"{float(w['range_rms_mm']):.4f}" if isinstance(w.get("range_rms_mm"), int | float)
                         else ""])
        out.append(_table(["joint", "share of the predicted part [%]", "largest in", "RMS there [mm]"], rows,
                          {1, 3}))
    out.append("</section>")
    return out


def _mm(v: object) -> str:
    return f"{float(v):.4f}" if isinstance(v, int | float) else "–"


def _num(v: float, unit: str) -> str:
    """A parameter value in its display unit: 0.1 µm for lengths, 0.00001° for angles, 4 digits otherwise."""
    if unit == "mm":
        return f"{v:.4f}"
    if unit == "deg":
        return f"{v:.5f}"
    return f"{v:.4g}"


def _param_table(diag: Diagnosis) -> str:
    recs = diag.model.registry.to_records()
    rows = [[r["name"], _num(r["value"], r["unit"]), _num(r["value"] - r["nominal"], r["unit"]),
             "" if r["sigma"] is None else _num(r["sigma"], r["unit"]), r["unit"], "fitted" if r["active"] else "fixed"]
            for r in recs]
    return _table(["parameter", "value", "value − nominal", "σ", "unit", ""], rows, {1, 2, 3}, "params",
                  {k for k, r in enumerate(recs) if not r["active"]})


STYLE = """
body{font-family:Helvetica,Arial,sans-serif;font-size:14px;color:#222;max-width:980px;margin:24px auto;padding:0 16px;
 line-height:1.4}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #ccc}
h3{font-size:14px;margin:16px 0 6px}.meta{color:#555;font-size:13px;margin:0 0 12px}
.verdict{border:1px solid #bbb;border-left:6px solid #1f77b4;padding:8px 12px;margin:12px 0;background:#f6f8fb}
.verdict.explained{border-left-color:#2ca02c}.verdict.unexplained{border-left-color:#d62728}
.verdict.partly_explained{border-left-color:#ff7f0e}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0 12px}
th,td{border-bottom:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f0f0f0}td.n,th.n{text-align:right;font-variant-numeric:tabular-nums}
tr.fixed td{color:#888}table.kv th{background:none;font-weight:normal;color:#555}
figure{margin:10px 0;break-inside:avoid}svg{max-width:100%;height:auto;display:block}
.pair{display:flex;flex-wrap:wrap;gap:16px}.pair figure{flex:1 1 360px}
code{font-size:12px}ul.model{columns:3;font-size:12px;font-family:monospace}
@page{size:A4;margin:14mm 12mm}
@media print{body{max-width:none;margin:0;padding:0;font-size:11px}h2{break-after:avoid}table{font-size:10px}
 figure,tr,.verdict{break-inside:avoid}thead{display:table-header-group}
 *{-webkit-print-color-adjust:exact;print-color-adjust:exact}.pair figure{flex:1 1 45%}}
"""


def _summary(rep: dict[str, Any], robot_name: str, title: str, floor: float) -> list[str]:
    """Title, verdict box and key-figure table of the report."""
    v, b = rep["verdict"], rep["baseline"]
    d = rep.get("data", {})
    parts = [f"<h1>{_esc(title)}</h1>",
             f'<p class="meta">robot {_esc(robot_name)} · current model <code>{_esc(b["model"])}</code>'
             + (f" · data {_esc(d)}" if isinstance(d, str) else "") + "</p>"]
    parts.append(f'<div class="verdict {_esc(v["status"])}"><b>Verdict: {_esc(v["status"].replace("_", " "))}</b>'
                 f' — held-out RMS {b["holdout_rms_mm"]:.4f} mm with the current model, '
                 f'{v["remaining_rms_mm"]:.4f} mm after {len(rep["steps"])} added effect(s); noise floor '
                 f'{floor:.4f} mm; remaining / floor = {v["remaining_vs_floor"]:.2f}.'
                 + (f'<br><b>Warning:</b> {_esc(v["warning"])}' if v.get("warning") else "") + '</div>')
    kv = [["held-out RMS, current model", f"{b['holdout_rms_mm']:.4f} mm"],
          ["calibration RMS, current model", f"{b['calibration_rms_mm']:.4f} mm"],
          ["held-out RMS after the added effects", f"{v['remaining_rms_mm']:.4f} mm"],
          ["noise floor", f"{floor:.4f} mm ({rep['noise_floor_source']})"],
          ["current / floor, remaining / floor", f"{v.get('baseline_vs_floor', float('nan')):.2f}, "
                                                 f"{v['remaining_vs_floor']:.2f}"]]
    if isinstance(d, dict) and d:
        kv.append(["data", ", ".join(f"{k.replace('_', ' ')} {x}" for k, x in d.items())])
    held = _held_out_data(rep)
    if held:
        kv.append(["held-out data", held])
    if rep.get("n_candidates"):
        kv.append(["candidates scored", str(rep["n_candidates"])])
    parts.append(_table(["", ""], kv, cls="kv").replace("<thead><tr><th></th><th></th></tr></thead>", ""))
    return parts


def _held_out_data(rep: dict[str, Any]) -> str:
    """Which data the held-out figures come from: the held-out file, or the seeded part of the training file."""
    d = rep.get("data")
    d = d if isinstance(d, dict) else {}
    refit = " (its tracker frame fitted again on it)" if d.get("holdout_tracker") == "refit" else ""
    seen = d.get("holdout_poses_in_training")
    if isinstance(seen, int) and seen > 0:
        refit += (f"; {seen} of its {d.get('holdout_poses', '?')} poses repeat a training configuration (a new "
                  "measurement of a configuration the model was fitted on)")
    if rep.get("holdout_file"):
        return f"{rep['holdout_file']}{refit}"
    if rep.get("holdout_pose_ids") is not None:
        return (f"a seeded part of the file's poses ({len(rep['holdout_pose_ids'])} poses, their ids in REPORT.json), "
                f"never used for a choice{refit}")
    return ""


def _sources(rep: dict[str, Any]) -> list[str]:
    """REPORT.json's ``sources``: which data each figure comes from."""
    src = rep.get("sources")
    if not isinstance(src, dict) or not src:
        return []
    return ["<section><h2>Which data each figure comes from</h2><ul>"
            + "".join(f"<li><b>{_esc(str(k).replace('_', ' '))}</b>: {_esc(v)}</li>" for k, v in src.items())
            + "</ul></section>"]


def _how_far(rep: dict[str, Any], floor: float) -> list[str]:
    """The held-out RMS after each added effect: bars and the step table."""
    b = rep["baseline"]
    parts: list[str] = []
    labels = [_clip("current model: " + str(b["model"]), 56)] + [_clip(_step_label(s), 56) for s in rep["steps"]]
    values = [b["holdout_rms_mm"]] + [s["holdout_rms_mm_after"] for s in rep["steps"]]
    parts.append("<section><h2>How far: held-out RMS after each added effect</h2>")
    parts.append("<figure>" + bars("Held-out RMS [mm]", labels, values, line=floor, line_label="noise floor")
                 + "</figure>")
    if rep["steps"]:
        # cross-validated over the training poses: what chose the step; held-out: what it delivers (reported only)
        parts.append(_table(["step", "effect", "location", "options", "cross-validated before [mm]",
                             "cross-validated after [mm]", "held-out before [mm]", "held-out after [mm]",
                             "gap closed [%]", "p"],
                            [[k + 1, s["effect"], s["location"], _opts(s.get("options") or {}),
                              _mm(s.get("cv_rms_mm_before")), _mm(s.get("cv_rms_mm_after")),
                              f"{s['holdout_rms_mm_before']:.4f}", f"{s['holdout_rms_mm_after']:.4f}",
                              f"{100 * s['gap_closed']:.0f}" if s.get("gap_closed") is not None else "–", _p(s)]
                             for k, s in enumerate(rep["steps"])], {0, 4, 5, 6, 7, 8, 9}))
    else:
        parts.append("<p>No effect passed its test: nothing was added.</p>")
    parts.append("</section>")
    return parts


def _where(rep: dict[str, Any]) -> list[str]:
    """What the held-out residual of the current model depends on (before and after the added effects)."""
    parts: list[str] = []
    top = rep["where"][:12]
    parts.append("<section><h2>Where: what the held-out residual of the current model depends on</h2>")
    if top:
        parts.append("<figure>" + bars("Share of the residual each factor explains [%] (most significant first)",
                                       [_clip(_finding(w), 64) for w in top],
                                       [100 * w["strength"] for w in top], "{:.1f} %") + "</figure>")
    parts.append(_where_table(rep["where"]))
    after = [w for w in rep.get("where_after") or [] if w.get("log10_p", 0.0) < -2]
    if rep.get("where_after"):
        rest = len(rep["where_after"]) - len(after)
        parts.append("<h3>Still significant after the added effects (p < 0.01)</h3>"
                     + (_where_table(after) if after else "<p>none</p>")
                     + (f"<p class=meta>{rest} other finding(s) with p ≥ 0.01 not listed.</p>" if rest else ""))
    parts.append("</section>")
    return parts


def _which(rep: dict[str, Any], floor: float) -> list[str]:
    """The best candidates of the first step, refitted."""
    parts: list[str] = []
    if rep["candidates"]:
        cands = rep["candidates"]
        parts.append("<section><h2>Which: the best candidates of the first step, refitted</h2><figure>"
                     + bars("Held-out RMS [mm]", [_clip(c["label"], 56) for c in cands[:12]],
                            [c["holdout_rms_mm"] for c in cands[:12]], line=floor, line_label="noise floor")
                     + "</figure>")
        parts.append(_table(["candidate", "cross-validated RMS [mm]", "held-out RMS [mm]", "parameters", "p"],
                            [[c["label"], _mm(c.get("cv_rms_mm")), f"{c['holdout_rms_mm']:.4f}",
                              c.get("n_parameters", ""), _p(c)] for c in cands], {1, 2, 3, 4})
                     + "<p class=meta>The cross-validated RMS over the training poses chose; the held-out RMS is "
                       "reported only.</p></section>")
    return parts


def _residual_plots(diag: Diagnosis, hold: Dataset, rep: dict[str, Any]) -> list[str]:
    """Residual plots against the strongest factors, before and after, on one scale."""
    robot = diag.model.robot
    parts: list[str] = []
    e_before = residuals(diag.baseline, hold, jacobian=False).r.reshape(-1, 3) * 1e3
    e_after = residuals(diag.model, hold, jacobian=False).r.reshape(-1, 3) * 1e3
    lim = float(np.percentile(np.abs(np.concatenate([e_before, e_after])), 99.5)) * 1.1 or 1.0
    shown: list[str] = []
    figs = []
    for w in rep["where"]:
        if w["factor"] in shown or len(shown) >= 4:
            continue
        fv = factor_values(w["factor"], hold, robot)
        if fv is None:
            continue
        shown.append(w["factor"])
        x, xl = fv
        pair = [scatter(f"against {w['factor']}: {name}", xl, "residual [mm]", x,
                        [(a, e[:, i]) for i, a in enumerate("xyz")], ylim=lim)
                for name, e in (("current model", e_before), ("after the added effects", e_after))]
        figs.append('<div class="pair">' + "".join(f"<figure>{s}</figure>" for s in pair) + "</div>")
    if figs:
        parts.append("<section><h2>Held-out residuals per tracker axis (x, y, z)</h2>"
                     f"<p class=meta>One scale for both columns (±{lim:.3f} mm, the 99.5th percentile; "
                     "points beyond are not drawn).</p>" + "".join(figs) + "</section>")
    return parts


def render(diag: Diagnosis, hold: Dataset, title: str) -> str:
    """The report page for ``diag`` (held-out residual plots from ``hold``)."""
    rep = diag.report
    floor = float(rep["noise_floor_mm"])
    parts = _summary(rep, diag.model.robot.name, title, floor)
    parts.extend(_sources(rep))
    parts.extend(_how_far(rep, floor))
    parts.extend(_breakdown(rep["verdict"]))
    parts.extend(_where(rep))
    parts.extend(_which(rep, floor))
    parts.extend(_residual_plots(diag, hold, rep))
    parts.append("<section><h2>Parameters of the final model</h2><p class=meta>values in display units; fixed "
                 "parameters (greyed) keep their nominal value</p>" + _param_table(diag) + "</section>")
    if rep.get("final_model"):
        parts.append("<section><h2>Final model</h2><ul class=model>"
                     + "".join(f"<li>{_esc(m)}</li>" for m in rep["final_model"]) + "</ul></section>")
    return (f"<!doctype html><html lang=en><head><meta charset='utf-8'><title>{_esc(title)}</title>"
            f"<style>{STYLE}</style></head><body>{''.join(parts)}</body></html>\n")
