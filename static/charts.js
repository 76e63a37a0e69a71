// Charts with plotly.js (served from the installed plotly Python package): axes with units, legends, zoom, hover.
import { plain } from "./dom.js";

const P = () => window.Plotly;
const CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ["select2d", "lasso2d", "toImage"] };
const AXES = ["x", "y", "z"], COLORS = ["#d62728", "#2ca02c", "#1f77b4"];
const base = (title, xt, yt, extra = {}) => ({
  title: { text: title, font: { size: 13 }, x: 0.01, xanchor: "left" },
  margin: { l: 64, r: 16, t: 36, b: 48 }, height: 300, hovermode: "closest",
  legend: { orientation: "h", x: 1, xanchor: "right", y: 1.12 },
  xaxis: { title: { text: xt }, zeroline: false, automargin: true },
  yaxis: { title: { text: yt }, zeroline: true, automargin: true }, ...extra });

/** The x values and label of a residual plot: reading index, a joint, time or temperature. */
export function xOf(R, xsel) {
  if (xsel === "index") return { x: R.pose.map((_, i) => i + 1), label: "reading (held-out, in file order)" };
  if (xsel === "time_s") return { x: R.time_s.map((t) => (t === null ? null : t / 3600)), label: "time since collection start [h]" };
  if (xsel === "temp_c") return { x: R.temp_c, label: "temperature [°C]" };
  const k = Number(xsel), name = R.joints[k];
  return { x: R.q.map((q) => q[k]), label: `${name} [${R.units ? R.units[k] : (name.startsWith("e") ? "mm" : "deg")}]` };
}

/** Robust y range: outliers stay plotted (zoom out or double-click to see all) but do not squeeze the rest. */
function robustRange(values) {
  const a = values.map(Math.abs).filter(Number.isFinite).sort((p, q) => p - q);
  if (!a.length) return undefined;
  const p99 = a[Math.min(a.length - 1, Math.floor(0.99 * a.length))], top = a[a.length - 1];
  const lim = (top > 3 * p99 ? p99 : top) * 1.15 || 1e-3;
  return [-lim, lim];
}

/** Residual x/y/z [mm] against ``xsel``; ``pose`` highlights one pose. Returns the clipped-outlier count. */
export function residualPlot(div, R, key, xsel, { title = "", pose = "", range = null, onPick = null } = {}) {
  const { x, label } = xOf(R, xsel), e = R[key];
  const hover = R.pose.map((p, i) => `pose ${plain(p)} · ${plain(R.target[i])}`);
  const traces = AXES.map((a, k) => ({
    type: "scatter", mode: "markers", name: `${a} [mm]`, x, y: e.map((v) => v[k]), text: hover,
    hovertemplate: `%{text}<br>${a} %{y:.4f} mm<br>${plain(label)} %{x}<extra></extra>`,
    marker: { size: 5, color: COLORS[k], opacity: pose ? R.pose.map((p) => (p === pose ? 1 : 0.15)) : 0.8 } }));
  const yr = range || robustRange(e.flat());
  const which = key === "nominal_mm" ? "nominal" : "calibrated";
  P().react(div, traces, base(title || `Residual (measured − ${which} model) x / y / z of the held-out readings`,
    label, "residual [mm]", { yaxis: { title: { text: "residual [mm]" }, range: yr, zeroline: true, automargin: true } }), CONFIG);
  if (onPick && !div.__picked) {
    div.__picked = true;
    div.on("plotly_click", (ev) => { const pt = ev.points && ev.points[0]; if (pt) onPick(div.__R.pose[pt.pointIndex]); });
  }
  div.__R = R;
  return yr;
}

/** Histogram of the 3D error [mm] with counts; several series overlay (e.g. two calibrations). */
export function errorHistogram(div, series, title = "Histogram of the 3D error of the held-out readings") {
  const norms = series.map((s) => s.values.map((v) => Math.hypot(v[0], v[1], v[2])));
  const top = Math.max(1e-6, ...norms.flat()), size = top / 40; // the same 40 bins for every series
  const traces = series.map((s, k) => ({
    type: "histogram", name: plain(s.name), x: norms[k], opacity: series.length > 1 ? 0.6 : 0.9,
    marker: { color: ["#1f77b4", "#ff7f0e"][k % 2] }, xbins: { start: 0, end: top + size, size },
    hovertemplate: "%{x} mm: %{y} readings<extra></extra>" }));
  P().react(div, traces, base(title, "3D error |e| [mm]", "count [readings]", { barmode: "overlay", height: 240 }), CONFIG);
}

/** The diagnosis shrink: held-out RMS before and after each added effect, against the noise floor. */
export function shrinkChart(div, rep) {
  const labels = ["baseline: " + plain(rep.baseline.model)], rms = [rep.baseline.holdout_rms_mm];
  for (const s of rep.steps) { labels.push("+ " + plain(`${s.effect}@${s.location}`)); rms.push(s.holdout_rms_mm_after); }
  const floor = `noise floor ${rep.noise_floor_mm.toFixed(4)} mm`;
  const traces = [
    { type: "bar", name: "held-out RMS [mm]", x: labels, y: rms, marker: { color: "#1f77b4" }, hovertemplate: "%{x}<br>%{y:.4f} mm<extra></extra>",
      text: rms.map((v) => v.toFixed(3)), textposition: "outside", cliponaxis: false },
    { type: "scatter", mode: "lines", name: floor, x: labels, y: labels.map(() => rep.noise_floor_mm),
      line: { color: "#d62728", dash: "dash" }, hoverinfo: "skip" }];
  // no legend: in the half-width card it wrapped onto the plot and its box hid the top of the last bars (a step that
  // raised the held-out RMS 0.455 -> 0.500 mm read as 0.445); the floor is named above the plot, each bar carries its value
  P().react(div, traces, base("The gap shrinking with each added effect", "model (effects added in order)", "held-out RMS [mm]",
    { height: 260, showlegend: false,
      // short tick labels (a step's full name in its hover and in the table below): long rotated ones squeezed the plot
      xaxis: { title: { text: "model (effects added in order)" }, automargin: true, tickvals: labels,
        ticktext: labels.map((l, k) => (k === 0 ? l : `${k}: ${l.slice(2).length > 22 ? l.slice(2, 21) + "…" : l.slice(2)}`)) },
      annotations: [{ xref: "paper", x: 1, xanchor: "right", yref: "paper", y: 1, yanchor: "bottom",
      text: `– – ${floor}`, showarrow: false, font: { size: 11, color: "#d62728" } }] }), CONFIG);
}

/** What the remaining gap is made of (``verdict.remaining_breakdown``: parts that add up in quadrature) [mm]. */
export const BREAKDOWN_PARTS = [["noise_mm", "measurement noise"], ["repeatability_mm", "repeatability"],
  ["time_temperature_mm", "time / temperature (upper bound)"], ["pose_dependent_mm", "pose-dependent"], ["other_mm", "other"]];
/** The remaining held-out RMS by source; a part the data cannot measure (repeatability where no configuration
 * repeats: null) is named "not measured" with no bar, never left out without a word. */
export function breakdownChart(div, bd) {
  const parts = BREAKDOWN_PARTS.filter(([k]) => typeof bd[k] === "number" || bd[k] === null);
  const label = ([k, l]) => (bd[k] === null ? `${l}: not measured` : l);
  const total = typeof bd.remaining_rms_mm === "number" ? ` to ${bd.remaining_rms_mm.toFixed(4)} mm` : "";
  P().react(div, [{ type: "bar", name: "RMS [mm]", x: parts.map(label), y: parts.map(([k]) => bd[k] ?? 0), marker: { color: "#ff7f0e" },
    customdata: parts.map(([k]) => (bd[k] === null ? "not measured: no configuration repeats in the held-out poses" : "")),
    hovertemplate: "%{x}<br>%{y:.4f} mm %{customdata}<extra></extra>" }],
  base("What the remaining gap is made of", `source (parts add up in quadrature${total})`, "RMS [mm]", { height: 260, showlegend: false }), CONFIG);
}

/** Compensation: the TCP position error each target reaches [µm]. */
export function compensationChart(div, out) {
  P().react(div, [{ type: "bar", name: "reached TCP position error [µm]", x: out.rows.map((r) => plain(r.pose)), y: out.rows.map((r) => r.pos_err_um),
    marker: { color: out.rows.map((r) => (r.converged && r.within_limits ? "#2ca02c" : "#d62728")) },
    hovertemplate: "target %{x}<br>%{y:.4f} µm<extra></extra>" }],
  base("Compensated joint commands: remaining TCP error of the calibrated model", "target pose", "position error [µm]",
    { height: 240, xaxis: { title: { text: "target pose" }, type: "category", automargin: true } }), CONFIG);
}

export function purge(div) { if (window.Plotly && div.data) P().purge(div); div.__picked = false; }
