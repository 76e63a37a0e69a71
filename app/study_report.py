"""Self-contained HTML pages of a study (accuracy vs poses per design, the accuracy map; drawn with plotly, whose
plotly.js is inlined from the installed package, so the page needs no network) and of a fleet (the summary table:
no script at all), and the fleet's table as ``cockpit fleet`` prints it.
"""

from __future__ import annotations

import html

import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

COLORS = {"random": "#1f77b4", "optimal": "#d62728"}


def curve_figure(doc: dict) -> go.Figure:
    """Held-out 3σ against the pose count per method: the median, the 95th percentile with its distribution-free
    90 % interval (an arrow up where the runs cannot bound it: fewer than 59), and the mean RMS (dashed)."""
    fig = go.Figure()
    for method in dict.fromkeys(s["method"] for s in doc["summary"]):
        rows = sorted((s for s in doc["summary"] if s["method"] == method and s.get("runs")), key=lambda s: s["count"])
        if not rows:
            continue
        x = [r["count"] for r in rows]
        p50 = [r["p50_three_sigma_mm"] for r in rows]
        p95 = [r["p95_three_sigma_mm"] for r in rows]
        iv = [r.get("p95_interval_mm") or [None, None] for r in rows]
        c = COLORS.get(method, "#444")
        fig.add_trace(go.Scatter(x=x, y=p50, mode="lines+markers", name=f"{method}: median 3σ", line={"color": c}))
        fig.add_trace(go.Scatter(
            x=x, y=p95, mode="markers", name=f"{method}: p95 3σ (90 % interval)",
            marker={"color": c, "symbol": ["triangle-up" if b[1] is None else "diamond" for b in iv], "size": 9},
            error_y={"type": "data", "symmetric": False, "color": c,
                     "array": [0.0 if b[1] is None else b[1] - v for b, v in zip(iv, p95, strict=True)],
                     "arrayminus": [0.0 if b[0] is None else v - b[0] for b, v in zip(iv, p95, strict=True)]},
            text=[f"p95 {v:.4f} mm from {r['runs']} runs; 90 % interval "
                  + (f"{b[0]:.4f}" if b[0] is not None else "–") + " to "
                  + (f"{b[1]:.4f} mm" if b[1] is not None else "unbounded (fewer than 59 runs)")
                  for v, b, r in zip(p95, iv, rows, strict=True)], hoverinfo="text"))
        fig.add_trace(go.Scatter(x=x, y=[r["mean_rms_mm"] for r in rows], mode="lines+markers",
                                 name=f"{method}: mean RMS", line={"color": c, "dash": "dash"}))
    fig.update_layout(xaxis_title="poses", yaxis_title="held-out [mm] (test grid vs true robot)",
                      margin={"l": 60, "r": 20, "t": 70, "b": 50}, height=460,
                      legend={"orientation": "h", "yanchor": "bottom", "y": 1.02, "x": 0})
    return fig


def map_figure(doc: dict, design: str | None = None) -> go.Figure:
    """The test grid coloured by the 95th-percentile RMS error [mm], one map per design (a menu switches; the
    first shown: ``design``, default the first with runs)."""
    pts = doc["map"]["points_mm"]
    designs = [s["design"] for s in doc["summary"] if s.get("runs")]
    first = design if design in designs else (designs[0] if designs else None)
    fig = go.Figure()
    for d in designs:
        vals = doc["map"]["p95_mm"].get(d) or []
        fig.add_trace(go.Scatter3d(
            x=[p[0] for p in pts], y=[p[1] for p in pts], z=[p[2] for p in pts], mode="markers", name=d,
            visible=d == first,
            marker={"size": 6, "color": vals, "colorscale": "Turbo", "colorbar": {"title": "p95 [mm]", "len": 0.8}},
            text=[f"{d}: {v:.4f} mm" if v is not None else "-" for v in vals], hoverinfo="text"))
    buttons = [{"label": d, "method": "update", "args": [{"visible": [e == d for e in designs]},
                                                          {"title": f"accuracy map, {d}"}]} for d in designs]
    n_un = doc["map"].get("unreachable_grid_points", 0)
    n_all = len(pts) + n_un
    fig.update_layout(scene={"xaxis_title": "x [mm]", "yaxis_title": "y [mm]", "zaxis_title": "z [mm]",
                             "aspectmode": "data"}, margin={"l": 0, "r": 0, "t": 60, "b": 40}, height=560,
                      title=f"accuracy map, {first}",
                      updatemenus=[{"buttons": buttons, "x": 0, "y": 1.08, "xanchor": "left"}] if len(designs) > 1
                      else [],
                      annotations=[{"text": f"{len(pts)} of {n_all} test-grid points scored; {n_un} unreachable "
                                            "with the tool facing the tracker (not drawn)", "showarrow": False,
                                    "xref": "paper", "yref": "paper", "x": 0, "y": -0.05, "xanchor": "left"}])
    return fig


def _table(header: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _page(title: str, body: str, plotly: bool = True) -> str:
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>" + html.escape(title) + "</title>"
            "<style>body{font-family:sans-serif;margin:1.5em;max-width:1100px}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#f3f3f3}"
            "td.warn{color:#a40;text-align:left}</style>"
            + ("<script>" + get_plotlyjs() + "</script>" if plotly else "") + "</head><body><h1>"
            + html.escape(title) + "</h1>" + body + "</body></html>")


def engine_text(e: dict) -> str:
    """An engine description as words: 'local (2 workers)', 'scheduler (3 workers at tcp://…)', 'serial (1 worker)'."""
    n = e.get("workers")
    return f"{e.get('kind', '?')} ({n} worker{'' if n == 1 else 's'}" + (f" at {e['address']})" if e.get("address")
                                                                          else ")")


def _fmt(v: object, nd: int = 4) -> str:
    return f"{v:.{nd}f}" if isinstance(v, float) else ("-" if v is None else str(v))


def _interval(iv: list | None) -> str:
    if not iv:
        return "-"
    lo, hi = iv
    return f"{_fmt(lo)} – " + (_fmt(hi) if hi is not None else "unbounded")


def render_study(doc: dict) -> str:
    c = doc["config"]
    rows = [[s["design"], str(s["runs"]), str(s["failed"]), _fmt(s.get("mean_rms_mm")), _fmt(s.get("p50_three_sigma_mm")),
             _fmt(s.get("p95_three_sigma_mm")), _interval(s.get("p95_interval_mm"))] for s in doc["summary"]]
    done = [s for s in doc["summary"] if s.get("runs")]
    best = min(done, key=lambda s: s["p95_three_sigma_mm"])["design"] if done else None
    eng = engine_text(doc["engine"])
    n_un = doc["map"].get("unreachable_grid_points", 0)
    unreach = (f"{n_un} of {len(doc['map']['points_mm']) + n_un} test-grid points are unreachable with the tool "
               "facing the tracker and not scored. " if n_un else "")
    body = (f"<p>robot {html.escape(str(c['robot']))}, volume {html.escape(str(c['volume_mm']))} mm, model "
            f"{html.escape(c['model'])}, truth {html.escape(c['truth'])}, {c['runs']} runs per design, seed {c['seed']}; "
            f"{doc['done']} of {doc['total']} runs on {html.escape(eng)}. {html.escape(doc['scoring'])}; pose sets "
            f"{html.escape(doc['pose_sets'])}. {unreach}A p95 from a few runs is noisy: its 90 % interval is shown "
            "(no upper bound from fewer than 59 runs).</p>"
            + _table(["design", "runs", "failed", "mean RMS [mm]", "median 3σ [mm]", "p95 3σ [mm]",
                      "p95 90 % interval [mm]"], rows)
            + curve_figure(doc).to_html(full_html=False, include_plotlyjs=False))
    if best:
        body += map_figure(doc, best).to_html(full_html=False, include_plotlyjs=False)
    return _page("Calibration study", body)


def _verdict(e: dict) -> str:
    """The diagnosis' verdict, marked when it warns (its warning is shown beside it)."""
    v = _fmt(e.get("verdict"))
    return f"{v} (warning)" if e.get("warning") else v


def render_fleet(doc: dict) -> str:
    """FLEET.html: the summary table, each entry's diagnosis warning or error beside it (no plotly: a table)."""
    head = ["entry", "robot", "model", "status", "held-out before [mm]", "after [mm]", "verdict", "top effect",
            "warning or error"]
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = ""
    for e in doc["entries"]:
        cells = [e["name"], e["robot"], e["model"], e["status"], _fmt(e.get("holdout_before_mm")),
                 _fmt(e.get("holdout_after_mm")), _verdict(e), _fmt(e.get("top_effect"))]
        note = e.get("warning") or e.get("error") or ""
        body += ("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells)
                 + f"<td class='warn'>{html.escape(note)}</td></tr>")
    stopped = f" Stopped: {html.escape(doc['stopped'])}." if doc.get("stopped") else ""
    return _page("Fleet calibration and diagnosis",
                 f"<p>{len(doc['entries'])} entries of {html.escape(doc['manifest'])} on "
                 f"{html.escape(engine_text(doc['engine']))}.{stopped}</p>"
                 f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>", plotly=False)


def fleet_lines(doc: dict) -> list[str]:
    """The table ``cockpit fleet`` prints: one line per entry, then each entry's diagnosis warning."""
    out = [f"{'entry':<22}{'robot':<12}{'model':<10}{'nominal':>9}{'before':>9}{'after':>9}  {'verdict':<27}top effect"]
    for r in doc["entries"]:
        if r["status"] != "done":
            out.append(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}  failed: {r['error']}")
            continue
        out.append(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}{r['holdout_nominal_mm']:>9.4f}"
                   f"{r['holdout_before_mm']:>9.4f}{r['holdout_after_mm']:>9.4f}  {_verdict(r):<27}"
                   f"{r['top_effect'] or '-'}")
    out += [f"  {r['name']}: warning: {r['warning']}" for r in doc["entries"] if r.get("warning")]
    return out
