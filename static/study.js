// The study card: "how many poses, which design, what accuracy where" as a background job (POST /api/studies),
// the accuracy-vs-poses curve per design (plotly, when the page has loaded it) and the accuracy map in the 3D
// scene (POST /api/studies/{id}/scene) with its legend in mm. DOM nodes and textContent only; no HTML from data.
"use strict";
(() => {
  const qs = new URLSearchParams(location.search);
  const TOKEN = qs.get("token");
  const TURBO = ["rgb(48,18,59)", "rgb(40,150,240)", "rgb(60,220,120)", "rgb(240,220,40)", "rgb(200,30,20)"];

  async function call(path, opts = {}) {
    opts.headers = Object.assign({}, opts.headers || {}, TOKEN ? { "X-Cockpit-Token": TOKEN } : {});
    const r = await fetch("/api" + path, opts);
    const text = await r.text();
    let body; try { body = JSON.parse(text); } catch { body = text; }
    if (!r.ok) {
      const d = body && body.detail;
      throw new Error(typeof d === "string" ? d : (Array.isArray(d) ? d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ") : r.statusText));
    }
    return body;
  }
  const postJSON = (path, body) => call(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });

  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k === "text") e.textContent = v; else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c);
    return e;
  }
  const field = (label, input) => el("label", {}, label + " ", input);
  const num = (v, d = 4) => (v === null || v === undefined) ? "–" : Number(v).toFixed(d);

  const inputs = {
    volume: el("input", { id: "study-volume", value: "0,1500,300,4000,3200,2300", size: "28" }),
    counts: el("input", { id: "study-counts", value: "40,60,100,200", size: "16" }),
    random: el("input", { id: "study-random", type: "checkbox" }),
    optimal: el("input", { id: "study-optimal", type: "checkbox" }),
    model: el("input", { id: "study-model", value: "seed", size: "12" }),
    truth: el("input", { id: "study-truth", value: "seed", size: "12" }),
    runs: el("input", { id: "study-runs", type: "number", value: "10", min: "1", max: "5000" }),
    seed: el("input", { id: "study-seed", type: "number", value: "0" }),
    workers: el("input", { id: "study-workers", type: "number", value: "1", min: "1", max: "64" }),
  };
  inputs.random.checked = true;
  inputs.optimal.checked = true;
  const runBtn = el("button", { id: "btn-study", text: "Run study" });
  const cancelBtn = el("button", { id: "btn-study-cancel", text: "Cancel" });
  cancelBtn.disabled = true;
  const bar = el("progress", { id: "study-progress", max: "1", value: "0" });
  const out = el("div", { id: "study-out", class: "out" });
  const plot = el("div", { id: "plot-study" });
  const table = el("table", { id: "study-table" });
  const designSel = el("select", { id: "study-design" });
  const mapBtn = el("button", { id: "btn-study-map", text: "Show the accuracy map in 3D" });
  mapBtn.disabled = true;
  const legend = el("div", { id: "study-legend", class: "hint" });
  const card = el("div", { class: "card wide", id: "study-card" },
    el("h2", { text: "Study · how many poses, which design, what accuracy where" }),
    el("p", { class: "hint", text: "Simulated calibrations of hidden robots with realistic errors: each run draws a robot, a pose set and its collection, calibrates the model and scores it on a grid of test poses over the volume (held-out 3σ, noise-free, vs the true robot)." }),
    el("div", { class: "row" }, field("Volume [mm]", inputs.volume), field("Pose counts", inputs.counts)),
    el("div", { class: "row" }, field("random", inputs.random), field("optimal", inputs.optimal),
      field("Model", inputs.model), field("Truth", inputs.truth)),
    el("div", { class: "row" }, field("Runs per design", inputs.runs), field("Seed", inputs.seed),
      field("Local worker processes", inputs.workers)),
    runBtn, cancelBtn, bar, out, plot, table,
    el("div", { class: "row" }, field("Map of design", designSel), mapBtn), legend);

  let plotlyAsked = false;
  function curve(doc) {
    if (!window.Plotly) {  // the page loads plotly.js from the installed package; ask for it once if it has not
      if (!plotlyAsked) {
        plotlyAsked = true;
        const s = el("script", { src: "/vendor/plotly.min.js" });
        s.onload = () => curve(doc);
        document.head.append(s);
      }
      return;
    }
    const traces = [];
    for (const method of ["random", "optimal"]) {
      const rows = doc.summary.filter((s) => s.method === method && s.runs > 0).sort((a, b) => a.count - b.count);
      if (!rows.length) continue;
      const color = method === "random" ? "#1f77b4" : "#d62728";
      traces.push({ x: rows.map((r) => r.count), y: rows.map((r) => r.p50_three_sigma_mm), mode: "lines+markers", name: `${method}: median 3σ`,
        line: { color }, error_y: { type: "data", symmetric: false, array: rows.map((r) => r.p95_three_sigma_mm - r.p50_three_sigma_mm), arrayminus: rows.map(() => 0), color } });
      // the p95's distribution-free 90 % interval (no upper bound from fewer than 59 runs: an arrow up, no bar)
      const iv = rows.map((r) => r.p95_interval_mm || [null, null]);
      traces.push({ x: rows.map((r) => r.count), y: rows.map((r) => r.p95_three_sigma_mm), mode: "markers", name: `${method}: p95 3σ (90 % interval)`,
        marker: { color, size: 9, symbol: iv.map((b) => (b[1] === null ? "triangle-up" : "diamond")) },
        error_y: { type: "data", symmetric: false, color, array: rows.map((r, k) => (iv[k][1] === null ? 0 : iv[k][1] - r.p95_three_sigma_mm)),
          arrayminus: rows.map((r, k) => (iv[k][0] === null ? 0 : r.p95_three_sigma_mm - iv[k][0])) },
        text: rows.map((r, k) => `p95 from ${r.runs} runs; 90 % interval ${num(iv[k][0])} to ${iv[k][1] === null ? "unbounded (fewer than 59 runs)" : num(iv[k][1]) + " mm"}`),
        hoverinfo: "text" });
      traces.push({ x: rows.map((r) => r.count), y: rows.map((r) => r.mean_rms_mm), mode: "lines+markers", name: `${method}: mean RMS`,
        line: { color, dash: "dash" } });
    }
    window.Plotly.react(plot, traces, { height: 360, margin: { l: 60, r: 10, t: 60, b: 45 },
      legend: { orientation: "h", yanchor: "bottom", y: 1.02, x: 0 },  // above the plot: never over the x title
      xaxis: { title: { text: "poses" } }, yaxis: { title: { text: "held-out [mm]" } } }, { responsive: true, displaylogo: false });
  }

  function summaryTable(doc) {
    table.replaceChildren(el("tr", {}, ...["design", "runs", "failed", "mean RMS [mm]", "median 3σ [mm]", "p95 3σ [mm]", "p95 90 % interval [mm]"].map((h) => el("th", { text: h }))));
    for (const s of doc.summary) {
      const iv = s.p95_interval_mm || [null, null];
      const ivText = s.runs ? `${num(iv[0])} – ${iv[1] === null ? "unbounded" : num(iv[1])}` : "–";
      table.append(el("tr", {}, ...[s.design, String(s.runs), String(s.failed), num(s.mean_rms_mm), num(s.p50_three_sigma_mm), num(s.p95_three_sigma_mm), ivText].map((c) => el("td", { text: c }))));
    }
    designSel.replaceChildren(...doc.summary.filter((s) => s.runs > 0).map((s) => el("option", { value: s.design, text: s.design })));
    const best = doc.summary.filter((s) => s.runs > 0).sort((a, b) => a.p95_three_sigma_mm - b.p95_three_sigma_mm)[0];
    if (best) designSel.value = best.design;
  }

  let current = null;
  function showDone(j) {
    current = j.id;
    const doc = j.result;
    summaryTable(doc);
    curve(doc);
    mapBtn.disabled = false;
    const un = (doc.map && doc.map.unreachable_grid_points) || 0;
    const grid = doc.map ? doc.map.points_mm.length + un : 0;
    out.textContent = `study ${j.id}: ${doc.done} runs on ${doc.engine.kind} (${doc.engine.workers} workers) in ${num(doc.wall_time_s, 1)} s`
      + (un ? `; ${un} of ${grid} test-grid points unreachable with the tool facing the tracker (not scored)` : "")
      + (doc.stopped ? `; stopped: ${doc.stopped}` : "")
      + "; a p95 from a few runs is noisy (its 90 % interval is drawn)";
  }

  async function poll(id) {
    cancelBtn.disabled = false;
    cancelBtn.onclick = () => call(`/studies/${id}`, { method: "DELETE" }).catch((e) => { out.textContent = e.message; });
    for (;;) {
      const j = await call(`/studies/${id}`);
      bar.value = j.progress;
      out.textContent = `${j.status} ${(100 * j.progress).toFixed(0)} %  ${j.message || ""}`;
      if (["done", "failed", "cancelled"].includes(j.status)) {
        cancelBtn.disabled = true;
        runBtn.disabled = false;
        if (j.status === "done") showDone(j); else out.classList.toggle("err", j.status === "failed");
        return;
      }
      await new Promise((r) => setTimeout(r, 500));
    }
  }

  runBtn.onclick = async () => {
    out.classList.remove("err");
    const methods = ["random", "optimal"].filter((m) => inputs[m].checked);
    const robotSel = document.getElementById("robot");
    const body = {
      robot: robotSel && robotSel.value ? robotSel.value : "kr360-rail",
      volume: inputs.volume.value.split(",").map(Number), counts: inputs.counts.value.split(",").map((v) => parseInt(v, 10)),
      methods, model: inputs.model.value, truth: inputs.truth.value, runs: parseInt(inputs.runs.value, 10),
      seed: parseInt(inputs.seed.value, 10), workers: parseInt(inputs.workers.value, 10),
    };
    try {
      runBtn.disabled = true;
      const j = await postJSON("/studies", body);
      await poll(j.id);
    } catch (e) {
      runBtn.disabled = false;
      out.textContent = e.message;
      out.classList.add("err");
    }
  };

  mapBtn.onclick = async () => {
    if (!current) return;
    try {
      const m = await postJSON(`/studies/${current}/scene`, { design: designSel.value });
      const bar = el("span", { class: "legend-bar" });
      bar.style.display = "inline-block"; bar.style.width = "160px"; bar.style.height = "10px"; bar.style.margin = "0 6px";
      bar.style.background = `linear-gradient(to right, ${TURBO.join(", ")})`;
      legend.replaceChildren(el("span", { text: `${m.design}, p95 per test pose: ${num(m.min_mm, 3)} mm` }), bar,
        el("span", { text: `${num(m.max_mm, 3)} mm (${m.points} test poses)` }));
    } catch (e) {
      legend.textContent = e.message;
    }
  };

  function mount() {
    (document.getElementById("steps") || document.body).append(card);
    call("/studies").then((rows) => {  // show the latest finished study
      const done = rows.filter((r) => r.status === "done");
      if (done.length) return call(`/studies/${done[done.length - 1].id}`).then(showDone);
      return null;
    }).catch(() => {});
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", mount); else mount();
})();
