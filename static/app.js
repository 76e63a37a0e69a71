// The cockpit page: the operator's path over the REST API. No libraries, no network beyond this server.
"use strict";
const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const TOKEN = params.get("token");
const state = { robot: "kr360-rail", poseset: null, dataset: null, calibration: null, diagnosis: null, residuals: null };

async function api(path, opts = {}) {
  opts.headers = Object.assign({}, opts.headers || {}, TOKEN ? { "X-Cockpit-Token": TOKEN } : {});
  const r = await fetch("/api" + path, opts);
  const text = await r.text();
  let body; try { body = JSON.parse(text); } catch { body = text; }
  if (!r.ok) throw new Error((body && body.detail) ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)) : r.statusText);
  return body;
}
const post = (path, body) => api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
function show(id, text, err = false) { const el = $(id); el.textContent = text; el.classList.toggle("err", err); }
const fmt = (v, d = 4) => (v === null || v === undefined || Number.isNaN(v)) ? "–" : Number(v).toFixed(d);

async function poll(kind, id, bar, out, onDone, cancelBtn) {
  cancelBtn.disabled = false;
  cancelBtn.onclick = async () => { try { await api(`/${kind}/${id}`, { method: "DELETE" }); } catch (e) { show(out, e.message, true); } };
  for (;;) {
    const j = await api(`/${kind}/${id}`);
    $(bar).value = j.progress;
    let line = `${j.status} ${(100 * j.progress).toFixed(0)} %  ${j.message || ""}`;
    if (j.live && j.live.iteration !== undefined) line += `\niteration ${j.live.iteration}, cost ${Number(j.live.cost).toExponential(3)} m²`;
    if (kind === "measurements" && j.status === "running") api(`/scene/live?job=${id}`).catch(() => {});
    show(out, line);
    if (["done", "failed", "cancelled"].includes(j.status)) {
      cancelBtn.disabled = true;
      if (j.status === "done") onDone(j); else show(out, `${j.status}: ${j.error || j.message}`, j.status === "failed");
      return j;
    }
    await new Promise((r) => setTimeout(r, 400));
  }
}

async function refreshRobots(select) {
  const rs = await api("/robots");
  const sel = $("robot"); sel.innerHTML = "";
  for (const r of rs) { const o = document.createElement("option"); o.value = r.name; o.textContent = `${r.name}${r.custom ? " (added)" : ""} — ${r.description || r.joints.length + " joints"}`; sel.appendChild(o); }
  sel.value = select || state.robot;
}
async function chooseRobot(name) {
  state.robot = name;
  const r = (await api("/robots")).find((x) => x.name === name);
  show("robot-out", `${name}: ${r.joints.map((j) => `${j.name} [${j.unit}]`).join(", ")}; targets ${r.targets.map((t) => t.name).join(", ")}`);
  try { const v = await api(`/robots/${encodeURIComponent(name)}/volume`); $("volume").value = v.volume.join(","); } catch (e) { show("robot-out", e.message, true); }
  post("/scene/focus", { kind: "robot", id: name }).catch(() => {});
  await refreshDatasets();
}
$("robot").onchange = () => chooseRobot($("robot").value);
$("btn-robot").onclick = async () => {
  const cell = $("robot-cell").files[0], urdf = $("robot-urdf").files[0];
  if (!cell) { show("robot-out", "choose a cell file (.toml) first", true); return; }
  const fd = new FormData(); fd.append("cell", cell); if (urdf) fd.append("urdf", urdf);
  try { const r = await api("/robots", { method: "POST", body: fd }); await refreshRobots(r.name); await chooseRobot(r.name); }
  catch (e) { show("robot-out", e.message, true); }
};

async function refreshDatasets(select) {
  const ds = (await api("/datasets")).filter((d) => d.robot === state.robot);
  const sel = $("dataset"); sel.innerHTML = "";
  for (const d of ds) { const o = document.createElement("option"); o.value = d.id; o.textContent = `${d.name} · ${d.n_poses} poses, ${d.n_readings} readings`; sel.appendChild(o); }
  if (select) sel.value = select;
  $("btn-cal").disabled = $("btn-diag").disabled = ds.length === 0;
}

$("btn-poses").onclick = async () => {
  show("poses-out", "generating…");
  try {
    const volume = $("volume").value.split(",").map(Number);
    const ps = await post("/posesets", { robot: state.robot, volume, count: Number($("count").value), method: $("method").value, orientation_deg: Number($("orient").value) });
    state.poseset = ps;
    show("poses-out", `pose set ${ps.id}: ${ps.count} poses (${ps.method}), ${ps.visible} SMR readings expected, `
      + `collection ≈ ${(ps.collection_time_s / 3600).toFixed(2)} h` + (ps.condition_number ? `, condition number ${ps.condition_number.toFixed(1)}` : "")
      + `\nshown as ghosts in the 3D scene  ·  `);
    const a = document.createElement("a"); a.href = `/api/posesets/${ps.id}/csv`; a.textContent = "save CSV"; $("poses-out").appendChild(a);
    $("btn-measure").disabled = false;
    const s = $("scrub"); s.hidden = false; s.max = ps.count; s.value = 1; scrub();
  } catch (e) { show("poses-out", e.message, true); }
};
function scrub() {
  const ps = state.poseset; if (!ps) return;
  const p = ps.poses[Number($("scrub").value) - 1];
  $("scrub-out").textContent = `pose ${p.pose}: ` + Object.entries(p.joints).map(([k, v]) => `${k} ${v}`).join("  ");
  post("/scene/focus", { kind: "pose", joints: p.joints }).catch(() => {});
}
$("scrub").oninput = scrub;

$("btn-measure").onclick = async () => {
  $("btn-measure").disabled = true;
  try {
    const job = await post("/measurements", { poseset: state.poseset.id });
    await poll("measurements", job.id, "measure-progress", "measure-out", async (j) => {
      state.dataset = j.result.dataset;
      show("measure-out", `dataset ${j.result.dataset}: ${j.result.poses} poses, ${j.result.readings} readings`);
      await refreshDatasets(j.result.dataset);
    }, $("btn-measure-cancel"));
  } catch (e) { show("measure-out", e.message, true); }
  $("btn-measure").disabled = false;
};

$("upload").onchange = async () => {
  const f = $("upload").files[0]; if (!f) return;
  const fd = new FormData(); fd.append("file", f); fd.append("robot", state.robot);
  try {
    const r = await api("/datasets", { method: "POST", body: fd });
    show("upload-out", `dataset ${r.id}: ${r.poses} poses, ${r.readings} readings` + (r.warnings.length ? `\n${r.warnings.join("\n")}` : ""));
    await refreshDatasets(r.id);
  } catch (e) { show("upload-out", e.message, true); }
};

$("btn-cal").onclick = async () => {
  $("btn-cal").disabled = true;
  try {
    const model = $("spec").value.trim() || $("model").value;
    const job = await post("/calibrations", { dataset: $("dataset").value, robot: state.robot, model });
    await poll("calibrations", job.id, "cal-progress", "cal-out", (j) => calibrated(j), $("btn-cal-cancel"));
  } catch (e) { show("cal-out", e.message, true); }
  $("btn-cal").disabled = false;
};

function calibrated(j) {
  state.calibration = j.id; state.residuals = j.result.residuals;
  const t = j.result.training, h = j.result.holdout;
  show("cal-out", `calibration ${j.id}: ${j.result.report.n_parameters_fitted} parameters, training RMS ${fmt(t.rms_mm)} mm, `
    + `${t.iterations} iterations; ${j.result.report.outliers.length} outliers flagged`);
  const xs = $("res-x"); xs.innerHTML = '<option value="index">reading</option>' + state.residuals.joints.map((n, i) => `<option value="${i}">${n}</option>`).join("");
  $("btn-vectors").disabled = false;
  const poses = [...new Set(state.residuals.pose)];
  $("res-pose").innerHTML = '<option value="">all</option>' + poses.map((p) => `<option>${p}</option>`).join("");
  statsTable(h);
  drawResiduals();
  $("exports").innerHTML = ["params", "urdf", "report"].map((a) => `<a href="/api/calibrations/${j.id}/${a}${TOKEN ? "?token=" + TOKEN : ""}" download>${a === "params" ? "PARAMS.json" : a === "urdf" ? "calibrated URDF" : "REPORT.json"}</a>`).join(" · ");
  post("/scene/focus", { kind: "calibration", id: j.id }).catch(() => {});
}

function statsTable(h) {
  const rows = [["SMR 3D RMS", (e) => e.targets.rms_mm], ["SMR 3D max", (e) => e.targets.max_mm], ["SMR 3D 3σ", (e) => e.targets.three_sigma_mm],
    ["x 3σ", (e) => e.targets.per_axis_three_sigma_mm.x], ["y 3σ", (e) => e.targets.per_axis_three_sigma_mm.y], ["z 3σ", (e) => e.targets.per_axis_three_sigma_mm.z],
    ["TCP 3σ (triad)", (e) => e.tcp.three_sigma_mm], ["two TCPs 150 mm, 3σ", (e) => e.two_tcp_150mm.three_sigma_mm]];
  let html = `<tr><th>held-out (${h.poses} poses) [mm]</th><th>nominal</th><th>calibrated</th></tr>`;
  for (const [name, f] of rows) { let a, b; try { a = f(h.nominal); } catch { a = null; } try { b = f(h.calibrated); } catch { b = null; } html += `<tr><td>${name}</td><td>${fmt(a)}</td><td>${fmt(b)}</td></tr>`; }
  $("stats").innerHTML = html;
}

function drawResiduals() {
  const R = state.residuals; if (!R) return;
  const key = $("res-which").value, xsel = $("res-x").value;
  const e = R[key], n = e.length;
  const x = xsel === "index" ? e.map((_, i) => i) : R.q.map((q) => q[Number(xsel)]);
  const c = $("plot-res"), g = c.getContext("2d"); g.clearRect(0, 0, c.width, c.height);
  const pad = 40, W = c.width - pad - 10, H = c.height - 30;
  const lim = Math.max(1e-6, ...e.flat().map(Math.abs));
  const x0 = Math.min(...x), x1 = Math.max(...x) || 1;
  g.strokeStyle = "#999"; g.strokeRect(pad, 10, W, H);
  g.beginPath(); g.moveTo(pad, 10 + H / 2); g.lineTo(pad + W, 10 + H / 2); g.stroke();
  g.fillStyle = "#333"; g.font = "11px sans-serif";
  g.fillText(`${lim.toFixed(3)} mm`, 2, 18); g.fillText(`-${lim.toFixed(3)}`, 2, 10 + H);
  g.fillText(`residual x / y / z (${key.replace("_mm", "")}) against ${xsel === "index" ? "reading" : R.joints[Number(xsel)]}`, pad + 6, 24);
  const colors = ["#d62728", "#2ca02c", "#1f77b4"];
  for (let a = 0; a < 3; a++) {
    g.fillStyle = colors[a];
    for (let i = 0; i < n; i++) { const px = pad + (x[i] - x0) / ((x1 - x0) || 1) * W, py = 10 + H / 2 - e[i][a] / lim * H / 2; g.fillRect(px - 1.5, py - 1.5, 3, 3); }
  }
  // histogram of the 3D error
  const h = $("plot-hist"), hg = h.getContext("2d"); hg.clearRect(0, 0, h.width, h.height);
  const norms = e.map((v) => Math.hypot(v[0], v[1], v[2])), top = Math.max(1e-9, ...norms), bins = new Array(40).fill(0);
  for (const v of norms) bins[Math.min(39, Math.floor(v / top * 40))]++;
  const bmax = Math.max(...bins), bw = (h.width - pad - 10) / 40;
  hg.fillStyle = "#1f77b4";
  bins.forEach((b, i) => hg.fillRect(pad + i * bw, h.height - 20 - b / bmax * (h.height - 40), bw - 1, b / bmax * (h.height - 40)));
  hg.fillStyle = "#333"; hg.font = "11px sans-serif"; hg.fillText(`histogram of the 3D error, 0 … ${top.toFixed(3)} mm`, pad + 6, 14);
}
$("res-which").onchange = drawResiduals; $("res-x").onchange = drawResiduals;
function showVectors() {
  const pose = $("res-pose").value;
  post("/scene/focus", Object.assign({ kind: "calibration", id: state.calibration }, pose ? { pose } : {})).catch((e) => show("cal-out", e.message, true));
}
$("btn-vectors").onclick = showVectors; $("res-pose").onchange = showVectors;

$("btn-diag").onclick = async () => {
  $("btn-diag").disabled = true;
  try {
    const body = { dataset: $("dataset").value, robot: state.robot, model: $("diag-model").value };
    if ($("diag-noise").value.trim()) body.noise_mm = Number($("diag-noise").value);
    const job = await post("/diagnoses", body);
    await poll("diagnoses", job.id, "diag-progress", "diag-out", (j) => diagnosed(j), $("btn-diag-cancel"));
  } catch (e) { show("diag-out", e.message, true); }
  $("btn-diag").disabled = false;
};

function diagnosed(j) {
  const r = j.result.report, v = r.verdict;
  const out = $("diag-out"); out.classList.remove("err");
  let html = `<b>${v.status}</b>: held-out ${fmt(r.baseline.holdout_rms_mm)} → ${fmt(v.remaining_rms_mm)} mm; noise floor ${fmt(r.noise_floor_mm)} mm (remaining ${v.remaining_vs_floor.toFixed(2)}× floor)<br>`;
  html += "<b>where</b>: " + r.where.slice(0, 5).map((w) => `${w.factor} — ${w.what} (${(100 * w.strength).toFixed(0)} %)`).join("; ") + "<br>";
  html += "<b>steps</b>: " + (r.steps.map((s) => `+${s.effect}@${s.location} ${fmt(s.holdout_rms_mm_before)} → ${fmt(s.holdout_rms_mm_after)} mm`).join(", ") || "none") + "<br>";
  html += `<a href="/api/diagnoses/${j.id}/html${TOKEN ? "?token=" + TOKEN : ""}" target="_blank">full report with plots</a> · `;
  html += r.steps.length ? `<button id="btn-adopt">Add the effects to the model and recalibrate</button>` : "";
  out.innerHTML = html;
  const adopt = $("btn-adopt");
  if (adopt) adopt.onclick = () => { $("spec").value = r.final_model.join("+"); $("btn-cal").click(); };
  $("exports").innerHTML += ` · <a href="/api/diagnoses/${j.id}/report">diagnosis REPORT.json</a>`;
}

(async () => {
  try {
    const h = await api("/health"); $("health").textContent = h.status;
    const c = await api("/cell");
    if (c.headless) { $("scene").hidden = true; $("scene-off").hidden = false; }
    else $("scene").src = c.scene_url;  // the 3D scene through this server (behind the token)
    await refreshRobots();
    await refreshDatasets();
  } catch (e) { $("health").textContent = e.message; $("health").style.background = "#b00020"; }
})();
