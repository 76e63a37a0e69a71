"""Self-contained HTML pages of a study (accuracy vs poses per design, the accuracy map) and of a fleet (the
summary table), drawn with plotly; plotly.js is inlined from the installed package, so the page needs no network.
"""

from __future__ import annotations

import html

import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

COLORS = {"random": "#1f77b4", "optimal": "#d62728"}


def curve_figure(doc: dict) -> go.Figure:
    """Held-out 3σ (median, with the 95th percentile above it) and mean RMS against the pose count, per method."""
    fig = go.Figure()
    for method in dict.fromkeys(s["method"] for s in doc["summary"]):
        rows = sorted((s for s in doc["summary"] if s["method"] == method and s.get("runs")), key=lambda s: s["count"])
        if not rows:
            continue
        x = [r["count"] for r in rows]
        p50 = [r["p50_three_sigma_mm"] for r in rows]
        p95 = [r["p95_three_sigma_mm"] for r in rows]
        c = COLORS.get(method, "#444")
        up = [b - a for a, b in zip(p50, p95, strict=True)]
        fig.add_trace(go.Scatter(x=x, y=p50, mode="lines+markers", name=f"{method}: median 3σ", line={"color": c},
                                 error_y={"type": "data", "symmetric": False, "array": up,
                                          "arrayminus": [0.0] * len(x), "color": c}))
        fig.add_trace(go.Scatter(x=x, y=p95, mode="markers", name=f"{method}: 95th percentile 3σ",
                                 marker={"color": c, "symbol": "triangle-up"}))
    fig.update_layout(xaxis_title="poses", yaxis_title="held-out 3σ [mm] (test grid vs true robot)",
                      margin={"l": 60, "r": 20, "t": 30, "b": 50}, height=420, legend={"orientation": "h"})
    return fig


def map_figure(doc: dict, design: str) -> go.Figure:
    """The test grid coloured by the 95th-percentile RMS error of ``design`` [mm]."""
    pts = doc["map"]["points_mm"]
    vals = doc["map"]["p95_mm"].get(design) or []
    fig = go.Figure(go.Scatter3d(
        x=[p[0] for p in pts], y=[p[1] for p in pts], z=[p[2] for p in pts], mode="markers",
        marker={"size": 6, "color": vals, "colorscale": "Turbo", "colorbar": {"title": "p95 [mm]"}},
        text=[f"{v:.4f} mm" if v is not None else "-" for v in vals], hoverinfo="text"))
    fig.update_layout(scene={"xaxis_title": "x [mm]", "yaxis_title": "y [mm]", "zaxis_title": "z [mm]",
                             "aspectmode": "data"}, margin={"l": 0, "r": 0, "t": 30, "b": 0}, height=480,
                      title=f"accuracy map, {design}")
    return fig


def _table(header: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _page(title: str, body: str) -> str:
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>" + html.escape(title) + "</title>"
            "<style>body{font-family:sans-serif;margin:1.5em;max-width:1100px}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#f3f3f3}</style>"
            "<script>" + get_plotlyjs() + "</script></head><body><h1>" + html.escape(title) + "</h1>"
            + body + "</body></html>")


def _fmt(v: object, nd: int = 4) -> str:
    return f"{v:.{nd}f}" if isinstance(v, float) else ("-" if v is None else str(v))


def render_study(doc: dict) -> str:
    c = doc["config"]
    rows = [[s["design"], str(s["runs"]), str(s["failed"]), _fmt(s.get("mean_rms_mm")), _fmt(s.get("p50_three_sigma_mm")),
             _fmt(s.get("p95_three_sigma_mm"))] for s in doc["summary"]]
    done = [s for s in doc["summary"] if s.get("runs")]
    best = min(done, key=lambda s: s["p95_three_sigma_mm"])["design"] if done else None
    e = doc["engine"]
    eng = f"{e['kind']} ({e['workers']} workers" + (f" at {e['address']})" if "address" in e else ")")
    body = (f"<p>robot {html.escape(str(c['robot']))}, volume {html.escape(str(c['volume_mm']))} mm, model "
            f"{html.escape(c['model'])}, truth {html.escape(c['truth'])}, {c['runs']} runs per design, seed {c['seed']}; "
            f"{doc['done']} of {doc['total']} runs on {html.escape(eng)}. {html.escape(doc['scoring'])}; pose sets "
            f"{html.escape(doc['pose_sets'])}.</p>"
            + _table(["design", "runs", "failed", "mean RMS [mm]", "median 3σ [mm]", "p95 3σ [mm]"], rows)
            + curve_figure(doc).to_html(full_html=False, include_plotlyjs=False))
    for design in [best] if best else []:
        body += map_figure(doc, design).to_html(full_html=False, include_plotlyjs=False)
    return _page("Calibration study", body)


def render_fleet(doc: dict) -> str:
    rows = [[e["name"], e["robot"], e["model"], e["status"], _fmt(e.get("holdout_before_mm")),
             _fmt(e.get("holdout_after_mm")), _fmt(e.get("verdict")), _fmt(e.get("top_effect")),
             e.get("error", "")] for e in doc["entries"]]
    return _page("Fleet calibration and diagnosis",
                 f"<p>{len(rows)} entries of {html.escape(doc['manifest'])} on {html.escape(str(doc['engine']))}.</p>"
                 + _table(["entry", "robot", "model", "status", "held-out before [mm]", "after [mm]", "verdict",
                           "top effect", "error"], rows))
