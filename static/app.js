// The cockpit page: the operator's path over the REST API, a history of everything stored, and the open state in
// the address bar (#robot=…&cal=…&cmp=…&diag=…). Data only ever reaches the page as text (see dom.js).
import { $, h, clear, fillTable, show, fmt, when } from "./dom.js";
import { api, post, upload, blob } from "./api.js";
import { residualPlot, errorHistogram, shrinkChart, breakdownChart, compensationChart, purge } from "./charts.js";

const state = {
  robot: "kr360-rail", robots: [], poseset: null, dataset: null,
  cal: null, /* the open calibration's view */ calFailed: null, /* or the id of a failed one shown */ cmp: null, /* the one compared with it */
  diag: null, /* the open diagnosis job */ history: null, robotGen: 0,
};
const TERMINAL = ["done", "failed", "cancelled"];
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const robotInfo = () => state.robots.find((r) => r.name === state.robot);
/** A model spec short enough for a heading (the whole spec stays in the tooltip and the tables). */
const short = (spec) => (String(spec).length > 48 ? String(spec).slice(0, 45) + "…" : String(spec));
// Each tab has its own 3D scene (issue 22 #4): its scene frame connects naming this tab's id (viser's ?websocket=
// parameter: /scene?tab=…), and the tab's scene requests name it too (?client=…). Until the frame has connected
// the server answers 409 "… not connected": the request is retried; the requests keep their order.
const PAGE_ID = Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, "0")).join("");
document.body.dataset.page = PAGE_ID;
const sceneApi = (path) => `${path}${path.includes("?") ? "&" : "?"}client=${PAGE_ID}`;
const sceneFrameUrl = (url) => `${url}?websocket=${encodeURIComponent(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/scene?tab=${PAGE_ID}`)}`;
let sceneQueue = Promise.resolve();
function sceneFocus(body) {
  const run = async () => {
    for (let k = 0; ; k++) {
      try { return await post(sceneApi("/scene/focus"), body); } catch (e) {
        if (e.status !== 409 || !/not connected/.test(e.message) || k >= 60 || $("scene").hidden) throw e;
        await sleep(500);
      }
    }
  };
  const p = sceneQueue.then(run, run);
  sceneQueue = p.catch(() => {});
  return p;
}
const focus = (body) => sceneFocus(body).catch(() => {});

// ------------------------------------------------------------------------------------------ the address bar
function readHash() { return new URLSearchParams(location.hash.slice(1)); }
function writeHash() {
  const p = new URLSearchParams();
  p.set("robot", state.robot);
  if (state.poseset) p.set("ps", state.poseset.id);
  if (state.dataset) p.set("ds", state.dataset);
  if (state.cal || state.calFailed) p.set("cal", state.cal ? state.cal.id : state.calFailed);
  if (state.cmp) p.set("cmp", state.cmp.id);
  if (state.diag) p.set("diag", state.diag.id);
  if (modelChoice() && modelChoice() !== "seed") p.set("model", modelChoice());
  const next = "#" + p.toString();
  if (location.hash !== next) history.replaceState(null, "", location.pathname + location.search + next);
}

// ------------------------------------------------------------------------------------------ downloads
/** A link that downloads an API export (fetched, then saved or opened as a blob: never navigates the cockpit away). */
function download(text, path, filename, { open = false } = {}) {
  return h("a", { href: "#", class: "dl", onclick: async (ev) => {
    ev.preventDefault();
    try {
      const url = URL.createObjectURL(await blob(path));
      if (open) window.open(url, "_blank", "noopener");
      else { const a = h("a", { href: url, download: filename }); document.body.append(a); a.click(); a.remove(); }
      setTimeout(() => URL.revokeObjectURL(url), 60000);
    } catch (e) { show("exports", e.message, true); }
  } }, text);
}
function textDownload(text, content, filename) {
  const url = URL.createObjectURL(new Blob([content], { type: "text/csv" }));
  return h("a", { href: url, download: filename }, text);
}

// ------------------------------------------------------------------------------------------ jobs
/** Poll a job to its end; the line shows status and progress, and an ended job never keeps a stale message. */
async function poll(kind, id, bar, out, cancelBtn) {
  const gen = state.robotGen;
  cancelBtn.disabled = false;
  cancelBtn.onclick = async () => { try { await api(`/${kind}/${id}`, { method: "DELETE" }); } catch (e) { show(out, e.message, true); } };
  try {
    for (;;) {
      const j = await api(`/${kind}/${id}`);
      if (gen !== state.robotGen) return null; // the robot was switched: this job no longer belongs to the page
      $(bar).value = j.progress;
      if (TERMINAL.includes(j.status)) { if (j.status !== "done") $(bar).value = 0; return j; }
      let line = `${j.status} ${(100 * j.progress).toFixed(0)} %  ${j.message || ""}`;
      if (j.live && j.live.iteration !== undefined) {  // one line, the fit's RMS in mm (the message's cost is in m²)
        line = `${j.status} ${(100 * j.progress).toFixed(0)} %  iteration ${j.live.iteration}`
          + (typeof j.live.rms_mm === "number" ? `, training RMS ≈ ${fmt(j.live.rms_mm)} mm` : "");
      }
      if (kind === "measurements" && j.status === "running") api(`/scene/live?job=${id}`).catch(() => {});
      show(out, line);
      await sleep(400);
    }
  } finally { cancelBtn.disabled = true; }
}
/** What an ended job that did not finish says: "cancelled" once, a failure with its reason. */
function endText(kind, j) {
  if (j.status === "cancelled") return `${kind} ${j.id} cancelled`;
  return `${kind} ${j.id} failed: ${j.error || j.message || "no reason given"}`;
}
function startLine(out, bar, text) { $(bar).value = 0; show(out, text); }

// ------------------------------------------------------------------------------------------ robots
async function refreshRobots(select) {
  state.robots = await api("/robots");
  const sel = $("robot"); clear(sel);
  for (const r of state.robots) sel.append(h("option", { value: r.name }, `${r.name}${r.custom ? " (added)" : ""} — ${r.description || r.joints.length + " joints"}`));
  sel.value = select || state.robot;
}
function header() {
  const r = robotInfo();
  $("cell").textContent = r ? `${r.name}: ${r.description || ""} · ${state.cell || "simulated cell with a laser tracker"}` : state.robot;
  $("history-robot").textContent = `(${state.robot})`;
}
/** Everything of the previous robot leaves the steps: pose set, data, results, exports, plots, messages. */
function resetSteps() {
  state.robotGen++;
  state.poseset = state.dataset = state.cal = state.cmp = state.diag = state.calFailed = null;
  for (const id of ["poses-out", "scrub-out", "measure-out", "upload-out", "cal-out", "diag-out", "comp-out", "comp-cover", "robot-out", "ident", "diag-actions"]) show(id, "");
  for (const id of ["measure-progress", "cal-progress", "diag-progress"]) $(id).value = 0;
  $("scrub").hidden = true; $("btn-measure").disabled = true; $("btn-vectors").disabled = true; $("btn-comp").disabled = true;
  $("upload").value = ""; $("comp-file").value = ""; setModel("seed");
  closeCalibration(); closeCompare(); closeDiagnosis();
  show("exports", "Calibrate first.");
}
async function chooseRobot(name, { reset = true } = {}) {
  if (reset) resetSteps();
  state.robot = name;
  $("robot").value = name;
  header();
  const r = robotInfo();
  $("btn-robot-remove").hidden = !(r && r.custom);  // built-in robots stay (the server refuses them: 409)
  if (r) show("robot-out", `${r.joints.map((j) => `${j.name} [${j.unit}]`).join(", ")}; targets ${r.targets.map((t) => t.name).join(", ")}`);
  const tcp = $("comp-tcp"); clear(tcp);
  for (const t of (r && r.tcps) || []) tcp.append(h("option", { value: t.name }, `${t.name} (${t.position_mm.join(", ")} mm in the flange)`));
  try { const v = await api(`/robots/${encodeURIComponent(name)}/volume`); $("volume").value = v.volume.join(","); } catch (e) { show("robot-out", e.message, true); }
  focus({ kind: "robot", id: name }); // the scene shows this robot and frames it
  writeHash();
  await refreshHistory();
}
$("robot").onchange = () => chooseRobot($("robot").value);
$("btn-robot").onclick = async () => {
  const cell = $("robot-cell").files[0], urdf = $("robot-urdf").files[0];
  if (!cell) { show("robot-out", "choose a cell file (.toml) first", true); return; }
  try { const r = await upload("/robots", { cell, urdf }); await refreshRobots(r.name); await chooseRobot(r.name); }
  catch (e) { show("robot-out", e.message, true); }
};

$("btn-robot-remove").onclick = async () => {
  const name = state.robot, r = robotInfo();
  if (!r || !r.custom) return;  // its data sets and results stay; adding the files again brings it back
  try {
    await api(`/robots/${encodeURIComponent(name)}`, { method: "DELETE" });
    await refreshRobots(state.robots.find((x) => !x.custom) ? state.robots.find((x) => !x.custom).name : undefined);
    await chooseRobot($("robot").value);
    show("robot-out", `${name} removed (its data sets and results stay; add its cell file again to bring it back)`);
  } catch (e) { show("robot-out", e.message, true); }
};

// ------------------------------------------------------------------------------------------ history
async function refreshHistory() {
  const robot = state.robot;
  let hs;
  try { hs = await api(`/history?robot=${encodeURIComponent(robot)}`); } catch (e) { show("history", e.message, true); return; }
  if (robot !== state.robot) return;
  state.history = hs;
  fillDatasets();
  const box = $("history"); clear(box);
  const section = (title, items, row) => box.append(h("details", { open: true, class: "hist", "data-kind": title },
    h("summary", {}, `${title} (${items.length})`),
    items.length ? h("ul", {}, items.map(row)) : h("p", { class: "hint" }, "none yet")));
  const btn = (text, fn, attrs = {}) => h("button", { class: "mini", onclick: fn, ...attrs }, text);
  const status = (s) => h("span", { class: `st st-${s}` }, s);
  section("Pose sets", hs.posesets, (p) => h("li", { "data-id": p.id }, btn("open", () => openPoseset(p.id)),
    ` ${p.count} poses (${p.method}) · ${when(p.created)}`));
  section("Data sets", hs.datasets, (d) => h("li", { "data-id": d.id }, btn("open", () => openDataset(d.id)),
    ` ${d.name} · ${d.n_poses} poses, ${d.n_readings} readings · ${when(d.created)}`,
    d.duplicates.length ? h("span", { class: "dup" }, ` · uploaded ${d.duplicates.length + 1}× (same content)`) : ""));
  section("Calibrations", hs.calibrations, (c) => h("li", { "data-id": c.id, class: state.cal && state.cal.id === c.id ? "open" : "" },
    btn("open", () => openCalibration(c.id)),
    c.status === "done" ? btn("compare", () => openCompare(c.id), { disabled: !state.cal || state.cal.id === c.id }) : "",
    " ", status(c.status), h("span", { title: c.model }, ` ${short(c.model)}`), ` · ${datasetName(c.dataset)}`,
    c.holdout_rms_mm !== undefined ? ` · held-out RMS ${fmt(c.holdout_rms_mm)} mm` : "",
    c.converged === false ? h("span", { class: "err" }, " · NOT converged") : "",
    c.status === "failed" ? h("div", { class: "err small" }, c.error || "") : "", h("div", { class: "hint" }, when(c.created))));
  section("Diagnoses", hs.diagnoses, (d) => h("li", { "data-id": d.id, class: state.diag && state.diag.id === d.id ? "open" : "" },
    btn("open", () => openDiagnosis(d.id)), " ", status(d.status), ` ${d.model} · ${datasetName(d.dataset)}`,
    d.verdict ? ` · ${d.verdict}: ${fmt(d.baseline_rms_mm)} → ${fmt(d.remaining_rms_mm)} mm` : "",
    d.added && d.added.length ? h("div", { class: "hint" }, "added " + d.added.join(", ")) : "",
    d.status === "failed" ? h("div", { class: "err small" }, d.error || "") : "", h("div", { class: "hint" }, when(d.created))));
  section("Filtered programs", hs.programs || [], (g) => h("li", { "data-id": g.id }, `${g.program} (${g.format})`,
    ` · ${g.corrected}/${g.targets} corrected`, g.not_corrected ? h("span", { class: "err" }, `, ${g.not_corrected} not`) : "",
    ` · calibration ${g.calibration} `, ...Object.keys(g.encodings || {}).map((n) => h("a", {
      class: "mini", download: n, href: `/api/programs/filtered/${encodeURIComponent(g.id)}/files/${encodeURIComponent(n)}` }, n)),
    h("div", { class: "hint" }, when(g.created))));
}
window.addEventListener("cockpit:history", () => refreshHistory());  // static/programs.js filtered one
function datasetName(id) {
  const d = state.history && state.history.datasets.find((x) => x.id === id || x.duplicates.includes(id));
  return d ? d.name : `dataset ${id}`;
}
function fillDatasets() {
  const ds = state.history ? state.history.datasets : [];
  const sel = $("dataset"), keep = state.dataset || sel.value; clear(sel);
  for (const d of ds) sel.append(h("option", { value: d.id }, `${d.name} · ${d.n_poses} poses, ${d.n_readings} readings`));
  const canon = ds.find((d) => d.id === keep || d.duplicates.includes(keep));
  if (canon) sel.value = canon.id;
  $("btn-cal").disabled = $("btn-diag").disabled = ds.length === 0;
}
$("dataset").onchange = () => { state.dataset = $("dataset").value; writeHash(); };

// ------------------------------------------------------------------------------------------ warm-up
/** While the server compiles its kernels (a fresh install's first start), the header says "preparing". */
let warming = false;
async function watchWarmup() {
  for (;;) {
    let w;
    try { w = await api("/warmup"); } catch { return; }
    warming = w.status === "preparing";
    $("warm").hidden = !warming;
    $("warm").textContent = warming ? "preparing: compiling the solver's kernels (the first start of an install: up to a minute)…" : "";
    if (!warming) return;
    await sleep(1000);
  }
}

// ------------------------------------------------------------------------------------------ pose sets
$("btn-poses").onclick = async () => {
  show("poses-out", warming ? "generating… (the server is still preparing its kernels: this first pose set waits for them)" : "generating…");
  try {
    const volume = $("volume").value.split(",").map(Number);
    const ps = await post("/posesets", { robot: state.robot, volume, count: Number($("count").value), method: $("method").value, orientation_deg: Number($("orient").value),
      repeats: Number($("repeats").value || 0) });
    showPoseset(ps);
    focus({ kind: "poseset", id: ps.id });  // this tab's scene shows it
    await refreshHistory();
  } catch (e) { show("poses-out", e.message, true); }
};
async function openPoseset(id) {
  try {
    const p = await api(`/posesets/${id}`);
    if (p.robot !== state.robot) { show("poses-out", `pose set ${id} belongs to ${p.robot}, not ${state.robot}`, true); return; }
    const lines = p.csv.trim().split("\n"), head = lines[0].split(",");
    const poses = lines.slice(1).map((l) => { const f = l.split(","); return { pose: f[0], joints: Object.fromEntries(head.slice(1).map((n, i) => [n, Number(f[i + 1])])) }; });
    showPoseset({ id: p.id, ...p.summary, poses });
    focus({ kind: "poseset", id });
  } catch (e) { show("poses-out", e.message, true); }
}
function showPoseset(ps) {
  state.poseset = ps;
  show("poses-out", [`pose set ${ps.id}: ` + (ps.revisits ? `${ps.count} poses in all: ${ps.count - ps.revisits} (${ps.method}) + ${ps.revisits} revisits of repeated configurations`
    : `${ps.count} poses (${ps.method})`)
    + (ps.visible !== undefined ? `, ${ps.visible} SMR readings expected` : "")
    + (ps.collection_time_s ? `, collection ≈ ${(ps.collection_time_s / 3600).toFixed(2)} h` : "")
    + (ps.condition_number ? `, condition number ${ps.condition_number.toFixed(1)}` : "") + "\nshown as ghosts in the 3D scene · ",
  download("save CSV", `/posesets/${ps.id}/csv`, `poses_${ps.id}.csv`)]);
  $("btn-measure").disabled = false;
  const s = $("scrub"); s.hidden = false; s.max = ps.count; s.value = 1; scrub();
  writeHash();
}
function scrub() {
  const ps = state.poseset; if (!ps || !ps.poses) return;
  const p = ps.poses[Number($("scrub").value) - 1];
  $("scrub-out").textContent = `pose ${p.pose}: ` + Object.entries(p.joints).map(([k, v]) => `${k} ${v}`).join("  ");
  focus({ kind: "pose", joints: p.joints });
}
$("scrub").oninput = scrub;

// ------------------------------------------------------------------------------------------ measure / upload
$("btn-measure").onclick = async () => {
  $("btn-measure").disabled = true;
  const gen = state.robotGen;
  startLine("measure-out", "measure-progress", "queued");
  try {
    const job = await post("/measurements", { poseset: state.poseset.id });
    const j = await poll("measurements", job.id, "measure-progress", "measure-out", $("btn-measure-cancel"));
    if (j && j.status === "done") {
      state.dataset = j.result.dataset;
      show("measure-out", `measured: dataset ${j.result.dataset}, ${j.result.poses} poses, ${j.result.readings} readings`);
      await refreshHistory(); writeHash();
    } else if (j) show("measure-out", endText("measurement", j), j.status === "failed");
  } catch (e) { show("measure-out", e.message, true); }
  if (gen === state.robotGen) $("btn-measure").disabled = !state.poseset;
};
$("upload").onchange = async () => {
  const f = $("upload").files[0]; if (!f) return;
  show("upload-out", `reading ${f.name}…`);
  try {
    const r = await upload("/datasets", { file: f, robot: state.robot });
    await refreshHistory();
    const canon = state.history.datasets.find((d) => d.duplicates.includes(r.id));
    state.dataset = canon ? canon.id : r.id;
    fillDatasets(); writeHash();
    show("upload-out", (canon ? `the same file as data set ${canon.id} (${canon.name}, uploaded before): using that one; `
      : `dataset ${r.id}: `) + `${r.poses} poses, ${r.readings} readings` + (r.warnings.length ? `\nwarning: ${r.warnings.join("\nwarning: ")}` : ""));
    if (r.warnings.length) $("upload-out").classList.add("warn"); else $("upload-out").classList.remove("warn");
  } catch (e) { show("upload-out", e.message, true); }
};
async function openDataset(id) {
  state.dataset = id; fillDatasets(); writeHash();
  try {
    const d = await api(`/datasets/${id}`);
    if (d.source === "cell") show("measure-out", `measured: dataset ${d.id}, ${d.n_poses} poses, ${d.n_readings} readings`);
    show("upload-out", [`data set ${d.id}: ${d.name}, ${d.n_poses} poses, ${d.n_readings} readings (${d.source}) · `, download("CSV", `/datasets/${id}/csv`, `measurements_${id}.csv`)]);
  } catch (e) { show("upload-out", e.message, true); }
}

// ------------------------------------------------------------------------------------------ calibrate
// The model: one source of truth. The dropdown shows what is used: a preset, or "spec:" with the spec typed beside
// it (typing a spec selects "spec:", choosing a preset clears the spec); opening a calibration shows its model.
const PRESETS = ["seed", "rigid", "full"];
function modelChoice() { return $("model").value === "spec" ? $("spec").value.trim() : $("model").value; }
function setModel(spec) {
  const s = String(spec || "seed");
  if (PRESETS.includes(s)) { $("model").value = s; $("spec").value = ""; } else { $("model").value = "spec"; $("spec").value = s; }
  showModelUsed();
}
function showModelUsed() {
  const m = modelChoice();
  $("model-used").textContent = m ? `calibrates with ${short(m)}` : "type a spec (or choose a preset)";
  $("model-used").title = m;
}
$("model").onchange = () => { if ($("model").value !== "spec") $("spec").value = ""; showModelUsed(); writeHash(); };
$("spec").oninput = () => { if ($("spec").value.trim()) $("model").value = "spec"; showModelUsed(); writeHash(); };
async function runCalibration(model, dataset) {
  const gen = state.robotGen;
  startLine("cal-out", "cal-progress", "queued");
  const job = await post("/calibrations", { dataset, robot: state.robot, model });
  const j = await poll("calibrations", job.id, "cal-progress", "cal-out", $("btn-cal-cancel"));
  if (gen !== state.robotGen || !j) return null;
  await refreshHistory();
  await showCalibrationJob(j);
  return j;
}
$("btn-cal").onclick = async () => {
  $("btn-cal").disabled = true;
  const model = modelChoice();
  try { if (!model) throw new Error("no model: type a spec, or choose a preset"); await runCalibration(model, $("dataset").value); }
  catch (e) { show("cal-out", e.message, true); }
  $("btn-cal").disabled = !$("dataset").value;
};
async function openCalibration(id) {
  try { await showCalibrationJob(await api(`/calibrations/${id}`)); } catch (e) { show("cal-out", e.message, true); }
}
/** A done calibration opens (plots, tables, exports, 3D); a failed or absurd one is shown as a failure with its hint. */
async function showCalibrationJob(j) {
  if (j.params && j.params.robot && j.params.robot !== state.robot) { show("cal-out", `calibration ${j.id} is of ${j.params.robot}: switch the robot to open it`, true); return; }
  if (j.status !== "done") {
    closeCalibration();
    state.calFailed = j.id; // a failed calibration stays open (and in the address) as a failure
    show("cal-out", TERMINAL.includes(j.status) ? endText("calibration", j) : `calibration ${j.id} is ${j.status}`, j.status === "failed");
    show("exports", "Calibrate first.");
    focus({ kind: "robot", id: state.robot }).then(() => focus({ kind: "clear" })); // no old vectors under a failure
    writeHash(); markOpen();
    return;
  }
  const v = await api(`/views/calibrations/${j.id}`);
  state.calFailed = null;
  if (state.cmp && state.cmp.id === v.id) closeCompare();
  state.cal = v; state.dataset = v.params.dataset; fillDatasets(); setModel(v.params.model);
  const t = v.training, bad = t.converged === false;
  show("cal-out", `calibration ${v.id} (${short(v.params.model)}): ${v.n_parameters_fitted} parameters, training RMS ${fmt(t.rms_mm)} mm, `
    + `${t.iterations} iterations${bad ? " — NOT converged" : ""}; ${v.outliers.length} outliers flagged`
    + (v.warnings.length ? `\nwarning: ${v.warnings.join("\nwarning: ")}` : ""), bad);
  renderInspect();
  renderExports();
  $("btn-comp").disabled = false;
  show("comp-out", ""); restoreCompensation(v.id);
  focus({ kind: "calibration", id: v.id });
  writeHash(); markOpen();
  if (state.cmp) renderCompare();
}
function markOpen() {
  for (const li of document.querySelectorAll("#history li")) {
    const id = li.dataset.id;
    li.classList.toggle("open", !!((state.cal && state.cal.id === id) || (state.diag && state.diag.id === id) || (state.cmp && state.cmp.id === id)));
    for (const b of li.querySelectorAll("button")) if (b.textContent === "compare") b.disabled = !state.cal || state.cal.id === id;
  }
}
function closeCalibration() {
  state.cal = null;
  for (const id of ["plot-res", "plot-hist"]) purge($(id));
  clear("stats"); clear("params"); show("ident", ""); $("inspect-title").textContent = "";
  const xs = $("res-x"); clear(xs); xs.append(h("option", { value: "index" }, "reading"));
  const ps = $("res-pose"); clear(ps); ps.append(h("option", { value: "" }, "all"));
  $("btn-vectors").disabled = true; $("btn-comp").disabled = true;
  clear("comp-table"); $("plot-comp").hidden = true; clear("comp-sigma"); show("comp-cover", "");
}

// ------------------------------------------------------------------------------------------ inspect
function withUnits(R) { const r = robotInfo(); R.units = R.joints.map((n) => { const j = r && r.joints.find((x) => x.name === n); return j ? j.unit : "deg"; }); return R; }
function renderInspect() {
  const v = state.cal, R = withUnits(v.residuals);
  $("inspect-title").textContent = `calibration ${v.id} · ${short(v.params.model)} · ${datasetName(v.params.dataset)}`;
  $("inspect-title").title = v.params.model;
  const xs = $("res-x"), keepX = xs.value; clear(xs);
  xs.append(h("option", { value: "index" }, "reading"), ...R.joints.map((n, i) => h("option", { value: String(i) }, n)));
  if (R.time_s.some((x) => x !== null)) xs.append(h("option", { value: "time_s" }, "time"));
  if (R.temp_c.some((x) => x !== null)) xs.append(h("option", { value: "temp_c" }, "temperature"));
  if ([...xs.options].some((o) => o.value === keepX)) xs.value = keepX;
  const ps = $("res-pose"); clear(ps); ps.append(h("option", { value: "" }, "all"), ...[...new Set(R.pose)].map((p) => h("option", { value: p }, p)));
  $("btn-vectors").disabled = false;
  drawResiduals();
  statsTable("stats", [["nominal", v.holdout && v.holdout.nominal], ["calibrated", v.holdout && v.holdout.calibrated]], v.holdout ? `held-out (${v.holdout.poses} poses) [mm]` : "no held-out data");
  identTable(v.identifiability);
  paramTable();
}
function drawResiduals() {
  const v = state.cal; if (!v) return;
  residualPlot($("plot-res"), v.residuals, $("res-which").value, $("res-x").value, { pose: $("res-pose").value, onPick: pickPose });
  errorHistogram($("plot-hist"), [{ name: $("res-which").value === "nominal_mm" ? "nominal" : "calibrated", values: v.residuals[$("res-which").value] }]);
}
function pickPose(pose) { $("res-pose").value = pose; drawResiduals(); showVectors(); }
$("res-which").onchange = drawResiduals; $("res-x").onchange = () => { drawResiduals(); if (state.cmp) renderCompare(); };
$("res-pose").onchange = () => { drawResiduals(); showVectors(); };
function showVectors() {
  if (!state.cal) return;
  const pose = $("res-pose").value;
  sceneFocus(Object.assign({ kind: "calibration", id: state.cal.id }, pose ? { pose } : {})).catch((e) => { if (e.status !== 409) show("cal-out", e.message, true); });
}
$("btn-vectors").onclick = showVectors;

const STAT_ROWS = [["SMR 3D RMS", (e) => e.targets.rms_mm], ["SMR 3D max", (e) => e.targets.max_mm], ["SMR 3D 3σ", (e) => e.targets.three_sigma_mm],
  ["x 3σ", (e) => e.targets.per_axis_three_sigma_mm.x], ["y 3σ", (e) => e.targets.per_axis_three_sigma_mm.y], ["z 3σ", (e) => e.targets.per_axis_three_sigma_mm.z],
  ["TCP 3σ (triad)", (e) => e.tcp.three_sigma_mm], ["two TCPs 150 mm, 3σ", (e) => e.two_tcp_150mm.three_sigma_mm]];
const pick = (f, e) => { try { return f(e); } catch { return null; } };
function statsTable(id, cols, title, diff = false) {
  const head = [title, ...cols.map((c) => c[0])]; if (diff) head.push("difference (2nd − 1st)");
  fillTable(id, head, STAT_ROWS.map(([name, f]) => {
    const vals = cols.map((c) => (c[1] ? pick(f, c[1]) : null));
    const row = [name, ...vals.map((x) => fmt(x))];
    if (diff) row.push(vals[0] !== null && vals[1] !== null ? (vals[1] - vals[0] >= 0 ? "+" : "") + fmt(vals[1] - vals[0]) : "–");
    return row;
  }));
}
function identTable(id) {
  const box = $("ident"); clear(box);
  if (!id) { box.textContent = "no identifiability analysis in this report"; return; }
  box.append(h("div", {}, `condition number ${Number(id.condition_number).toPrecision(4)} · ${id.n_identifiable ?? "?"} identifiable parameters`));
  if (id.dependent && id.dependent.length) {
    box.append(h("details", { class: "dep" }, h("summary", {}, `${id.dependent.length} dependent parameters (fixed at their nominal value; each is a combination of others)`),
      h("ul", { class: "dep" }, id.dependent.map((d) => h("li", {}, d.parameter, " ← ",
        (d.depends_on || []).map((x) => `${x.parameter} (${Number(x.coefficient).toFixed(3)})`).join(", ") || "—")))));
  } else box.append(h("div", {}, "no dependent parameters"));
  if (id.unobservable && id.unobservable.length) box.append(h("div", {}, `unobservable: ${id.unobservable.join(", ")}`));
}
function paramTable() {
  const v = state.cal; if (!v) return;
  const q = $("param-filter").value.trim().toLowerCase();
  const rows = v.parameters.filter((p) => !q || `${p.name} ${p.effect} ${p.location}`.toLowerCase().includes(q));
  fillTable("params", ["parameter", "value", "σ", "unit", "state", "strongest correlations"], rows.map((p) => [
    p.name, fmt(p.value, 5), p.sigma === null || p.sigma === undefined ? "–" : fmt(p.sigma, 5), p.unit,
    p.active === false ? (p.fixed_reason === "dependent" ? "fixed (dependent)" : "fixed") : "active",
    p.correlations.map((c) => `${c.with} ${Number(c.correlation).toFixed(3)}`).join("; ") || ""]));
}
$("param-filter").oninput = paramTable;

// ------------------------------------------------------------------------------------------ compare
async function openCompare(id) {
  if (!state.cal) { show("cal-out", "open a calibration first, then compare another with it", true); return; }
  try {
    const v = await api(`/views/calibrations/${id}`);
    state.cmp = v; renderCompare(); writeHash(); markOpen();
  } catch (e) { show("cal-out", e.message, true); }
}
function closeCompare() { state.cmp = null; $("compare").hidden = true; for (const id of ["plot-cmp-a", "plot-cmp-b", "plot-cmp-hist"]) purge($(id)); }
$("btn-compare-close").onclick = () => { closeCompare(); writeHash(); markOpen(); };
function renderCompare() {
  const a = state.cal, b = state.cmp; if (!a || !b) return;
  $("compare").hidden = false;
  const name = (v) => `${short(v.params.model)} (${v.id})`;
  statsTable("compare-stats", [[name(a), a.holdout && a.holdout.calibrated], [name(b), b.holdout && b.holdout.calibrated]], "held-out, calibrated [mm]", true);
  const xsel = $("res-x").value;
  const ok = (R) => xsel === "index" || xsel === "time_s" || xsel === "temp_c" || Number(xsel) < R.joints.length;
  const xa = ok(a.residuals) ? xsel : "index", xb = ok(b.residuals) ? xsel : "index";
  const lim = Math.max(...[a, b].map((v) => robust(v.residuals.calibrated_mm.flat())));
  residualPlot($("plot-cmp-a"), withUnits(a.residuals), "calibrated_mm", xa, { title: `1st: ${name(a)}`, range: [-lim, lim] });
  residualPlot($("plot-cmp-b"), withUnits(b.residuals), "calibrated_mm", xb, { title: `2nd: ${name(b)}`, range: [-lim, lim] });
  errorHistogram($("plot-cmp-hist"), [{ name: name(a), values: a.residuals.calibrated_mm }, { name: name(b), values: b.residuals.calibrated_mm }], "3D error of the held-out readings, both calibrations");
  const pa = new Map(a.parameters.map((p) => [p.name, p])), pb = new Map(b.parameters.map((p) => [p.name, p]));
  const names = [...new Set([...pa.keys(), ...pb.keys()])];
  const cell = (p) => (p ? `${fmt(p.value, 5)}${p.sigma !== null && p.sigma !== undefined ? " ± " + fmt(p.sigma, 5) : ""}${p.active === false ? " (fixed)" : ""}` : "not in the model");
  fillTable("compare-params", ["parameter", "unit", `1st: ${name(a)}`, `2nd: ${name(b)}`, "difference"], names.map((n) => {
    const x = pa.get(n), y = pb.get(n);
    return [n, (x || y).unit, cell(x), cell(y), x && y ? fmt(y.value - x.value, 5) : "–"];
  }));
}
function robust(vals) { const s = vals.map(Math.abs).sort((p, q) => p - q); return (s[Math.floor(0.99 * (s.length - 1))] || 1e-3) * 1.15; }

// ------------------------------------------------------------------------------------------ exports
function renderExports() {
  const box = $("exports"); clear(box);
  const links = [];
  if (state.cal) {
    const id = state.cal.id;
    links.push(download("PARAMS.json", `/calibrations/${id}/params`, `calibration_${id}_params.json`),
      download("calibrated URDF", `/calibrations/${id}/urdf`, `calibration_${id}_calibrated.urdf`),
      download("REPORT.json", `/calibrations/${id}/report`, `calibration_${id}_report.json`));
  }
  if (state.diag && state.diag.status === "done") {
    const id = state.diag.id;
    links.push(download("diagnosis REPORT.json", `/diagnoses/${id}/report`, `diagnosis_${id}_report.json`),
      download("diagnosis report (HTML)", `/diagnoses/${id}/html`, `diagnosis_${id}_report.html`),
      download("diagnosed PARAMS.json", `/diagnoses/${id}/params`, `diagnosis_${id}_params.json`));
  }
  if (!links.length) { box.textContent = "Calibrate first."; return; }
  links.forEach((l, i) => { if (i) box.append(" · "); box.append(l); });
  box.classList.remove("err");
}

// ------------------------------------------------------------------------------------------ diagnose
$("btn-diag").onclick = async () => {
  $("btn-diag").disabled = true;
  const gen = state.robotGen;
  startLine("diag-out", "diag-progress", "queued");
  try {
    const body = { dataset: $("dataset").value, robot: state.robot, model: $("diag-model").value };
    const noise = $("diag-noise").value.trim();
    if (noise) {  // "abc" went as NaN → null: silently "from the data"
      const v = Number(noise);
      if (!(v > 0 && v <= 10)) throw new Error(`noise σ: give mm per axis, > 0 and ≤ 10 (or leave it empty: from the data), not ${JSON.stringify(noise)}`);
      body.noise_mm = v;
    }
    const job = await post("/diagnoses", body);
    const j = await poll("diagnoses", job.id, "diag-progress", "diag-out", $("btn-diag-cancel"));
    if (j && gen === state.robotGen) { await refreshHistory(); showDiagnosis(j); }
  } catch (e) { show("diag-out", e.message, true); }
  $("btn-diag").disabled = !$("dataset").value;
};
async function openDiagnosis(id) {
  try { showDiagnosis(await api(`/diagnoses/${id}`)); } catch (e) { show("diag-out", e.message, true); }
}
function closeDiagnosis() {
  state.diag = null; $("diag-body").hidden = true; $("diag-title").textContent = "";
  for (const id of ["plot-shrink", "plot-breakdown"]) purge($(id));
  clear("diag-where"); clear("diag-steps"); clear("diag-breakdown"); show("diag-actions", ""); show("diag-remaining", "");
}
function showDiagnosis(j) {
  if (j.params && j.params.robot && j.params.robot !== state.robot) { show("diag-out", `diagnosis ${j.id} is of ${j.params.robot}: switch the robot to open it`, true); return; }
  closeDiagnosis();
  state.diag = j; writeHash(); markOpen(); renderExports();
  if (j.status !== "done") { show("diag-out", TERMINAL.includes(j.status) ? endText("diagnosis", j) : `diagnosis ${j.id} is ${j.status}`, j.status === "failed"); return; }
  const r = j.result.report, v = r.verdict;
  $("diag-title").textContent = `diagnosis ${j.id} · ${j.params.model} · ${datasetName(j.params.dataset)}`;
  show("diag-out", `${v.status}: held-out ${fmt(r.baseline.holdout_rms_mm)} → ${fmt(v.remaining_rms_mm)} mm; noise floor ${fmt(r.noise_floor_mm)} mm `
    + `(${r.noise_floor_source || "?"}); remaining ${fmt(v.remaining_vs_floor, 2)}× the floor`, v.status === "unexplained");
  if (typeof v.remaining_text === "string") show("diag-remaining", v.remaining_text + (typeof v.warning === "string" ? ` · warning: ${v.warning}` : ""), typeof v.warning === "string");  // "0.12 mm left: 0.03 repeatability, …"
  $("diag-body").hidden = false;
  shrinkChart($("plot-shrink"), r);
  const bd = v.remaining_breakdown;
  $("plot-breakdown").hidden = !bd;
  if (bd) {
    breakdownChart($("plot-breakdown"), bd);
    const where = (bd.pose_dependent_where || []).filter((w) => w && typeof w === "object");
    if (where.length) fillTable("diag-breakdown", ["pose-dependent part: joint", "share of it", "largest in", "RMS there [mm]"], where.map((w) => [
      w.factor ?? "", typeof (w.share ?? w.strength) === "number" ? `${(100 * (w.share ?? w.strength)).toFixed(0)} %` : "",
      Array.isArray(w.range) && w.range.length === 2 ? `${Number(w.range[0]).toFixed(0)} … ${Number(w.range[1]).toFixed(0)} ${w.unit || ""}` : "",
      typeof w.range_rms_mm === "number" ? fmt(w.range_rms_mm) : ""]));
  }
  fillTable("diag-where", ["factor", "what", "strength", "log₁₀ p"], (r.where || []).slice(0, 10).map((w) =>
    [w.factor, w.what, `${(100 * w.strength).toFixed(1)} %`, fmt(w.log10_p, 1)]));
  fillTable("diag-steps", ["added effect", "held-out before [mm]", "after [mm]", "gap closed", "log₁₀ p"], r.steps.length ? r.steps.map((s) =>
    [`${s.effect}@${s.location}`, fmt(s.holdout_rms_mm_before), fmt(s.holdout_rms_mm_after), `${(100 * s.gap_closed).toFixed(0)} %`, fmt(s.log10_p, 1)]) : [["none", "", "", "", ""]]);
  const act = $("diag-actions"); clear(act);
  act.append(download("open the full report (HTML)", `/diagnoses/${j.id}/html`, `diagnosis_${j.id}.html`, { open: true }));
  // only the effects that lowered the held-out RMS (REPORT.json recommended): never a model worse than the current one
  const rec = recommendedSteps(r);
  if (rec.length) act.append(" · ", h("button", { id: "btn-adopt", onclick: () => adopt(j) }, rec.length === r.steps.length
    ? "Add the effects to the model and recalibrate" : `Add the ${rec.length} effect${rec.length > 1 ? "s" : ""} that lowered the held-out RMS and recalibrate`));
  else if (r.steps.length) act.append(" · the added effects did not lower the held-out RMS: keep the current model");
  const enough = r.data && r.data.enough;
  if (enough && typeof enough.text === "string") act.append(" · ", h("span", { class: "warn" }, enough.text));
}
/** The steps worth adopting: those the report recommends (older reports: every step). */
function recommendedSteps(r) {
  return Array.isArray(r.recommended) ? r.steps.filter((s) => r.recommended.includes(s.label)) : r.steps;
}
/** Recalibrate with the diagnosed model; the diagnosis stays open and the calibration before it is compared. */
async function adopt(j) {
  // the current model and the added effects (the report's final model, written the way the operator wrote it)
  const dataset = j.params.dataset, base = j.params.model;
  const opts = (o) => { const kv = Object.entries(o || {}); return kv.length ? `(${kv.map(([k, v]) => `${k}=${v}`).join(";")})` : ""; };
  const model = [base, ...recommendedSteps(j.result.report).map((s) => `${s.effect}@${s.location}${opts(s.options)}`)].join("+");
  setModel(model);
  try {
    let before = state.cal && state.cal.params.dataset === dataset ? state.cal.id : null;
    if (!before) {
      const old = state.history.calibrations.find((c) => c.status === "done" && c.dataset === dataset && c.model === base);
      before = old ? old.id : (await runCalibration(base, dataset) || {}).id;
    }
    const after = await runCalibration(model, dataset);
    if (after && after.status === "done" && before) await openCompare(before);
  } catch (e) { show("cal-out", e.message, true); }
}

// ------------------------------------------------------------------------------------------ compensate
$("btn-comp").onclick = async () => {
  const f = $("comp-file").files[0];
  if (!state.cal) { show("comp-out", "open a calibration first", true); return; }
  if (!f) { show("comp-out", "choose a target file first", true); return; }
  show("comp-out", `compensating ${f.name} with calibration ${state.cal.id}…`);
  try {
    const out = await upload(sceneApi("/compensations"), { file: f, calibration: state.cal.id, frame: $("comp-frame").value, tcp: $("comp-tcp").value || undefined });
    renderCompensation(out, state.cal.id);
    try { sessionStorage.setItem(`cockpit.comp.${state.cal.id}`, JSON.stringify(out)); } catch { /* too large to keep: not restored */ }
  } catch (e) { show("comp-out", e.message, true); }
};
/** The compensation's result: its line, chart and table (also restored from this tab's storage on a reload). */
function renderCompensation(out, calId) {
  const tcp = out.tcp === "TCP" ? "TCP" : `TCP ${out.tcp}`;
  show("comp-out", [`${out.targets} targets (${tcp}), IK residual max ${fmt(out.max_pos_err_um, 3)} µm / ${fmt(out.max_rot_err_urad, 3)} µrad`
    + " (how closely the joint commands put the calibrated model on the targets, not its accuracy)"
    + (out.not_reached ? `; ${out.not_reached} NOT reached within tolerance and limits` : "; all reached")
    + (out.outside ? `; ${out.outside} outside the calibration's envelope (the model was not measured there: see the last column)` : "") + " · ",
  textDownload("joint commands CSV", out.csv, `joints_${calId}.csv`)], out.not_reached > 0);
  $("plot-comp").hidden = false; compensationChart($("plot-comp"), out);
  const unit = (n) => { const j = robotInfo() && robotInfo().joints.find((x) => x.name === n); return j ? ` [${j.unit}]` : ""; };
  // a target not reached has no joint command (joints null): its cells stay empty, as in the CSV
  const bands = Array.isArray(out.sigma_bands_mm) ? out.sigma_bands_mm : null;
  fillTable("comp-table", ["pose", ...out.joints.map((n) => n + unit(n)), "pos err [µm]", "rot err [µrad]", "converged", "within limits", "why not reached", "σ [mm]", "outside the calibration"], out.rows.map((r) =>
    [r.pose, ...out.joints.map((n) => (r.joints ? fmt(r.joints[n], 4) : "")), fmt(r.pos_err_um, 4), fmt(r.rot_err_urad, 4), r.converged ? "yes" : "NO", r.within_limits ? "yes" : "NO", r.reason || "",
      typeof r.sigma_mm === "number" ? h("span", { class: `sig sig-${sigmaBand(r.sigma_mm, bands)}` }, fmt(r.sigma_mm, 4)) : "",
      r.outside ? `${r.outside} (${r.outside_by})` : ""]));
  sigmaLegend(bands);
  coverOffer(out, calId);
}
/** 0 green, 1 amber, 2 red: a σ [mm] against the calibration's bands (the scene colours the TCPs the same way). */
function sigmaBand(s, bands) { return !bands ? 0 : s <= bands[0] ? 0 : s <= bands[1] ? 1 : 2; }
function sigmaLegend(bands) {
  const box = $("comp-sigma"); clear(box);
  if (!bands) return;
  const dot = (b) => h("span", { class: `sig sig-${b}` }, "●");
  box.append("σ per axis of the compensated TCP, in the table and in the 3D scene: ", dot(0), ` ≤ ${fmt(bands[0], 3)} mm (1.5× the median σ at the calibration's own poses) · `,
    dot(1), ` ≤ ${fmt(bands[1], 3)} mm (3×) · `, dot(2), " beyond");
}
/** "This program lies X % outside the calibration's envelope — measure N more poses there", and the button that
 * makes that pose set (POST /api/posesets/cover with the compensation's joint commands) and opens it. */
function coverOffer(out, calId) {
  const box = $("comp-cover"); show(box, "");
  const joints = out.rows.filter((r) => r.joints).map((r) => r.joints);
  if (!(out.outside > 0 && out.cover_poses > 0 && joints.length)) return;
  const pct = (100 * out.outside_share).toFixed(0);
  const btn = h("button", { id: "btn-cover", onclick: async () => {
    btn.disabled = true;
    show(box, `making the ${out.cover_poses} poses…`);
    try {
      const ps = await post("/posesets/cover", { calibration: calId, joints });
      showPoseset(ps);
      focus({ kind: "poseset", id: ps.id });
      show(box, `pose set ${ps.id}: ${ps.count} poses covering the ${ps.outside} of ${ps.targets} targets outside calibration ${ps.calibration}'s envelope`
        + ` (${(100 * ps.left_outside).toFixed(0)} % of them still outside the new poses' envelope); it is the open pose set: measure it (step 3), then calibrate on both data sets`);
      await refreshHistory();
    } catch (e) { show(box, e.message, true); btn.disabled = false; }
  } }, `Make these ${out.cover_poses} poses`);
  show(box, [`this program lies ${pct} % outside the calibration's envelope — measure ${out.cover_poses} more poses there `, btn]);
  box.classList.add("warn");
}
function restoreCompensation(calId) {
  let out = null;
  try { out = JSON.parse(sessionStorage.getItem(`cockpit.comp.${calId}`) || "null"); } catch { out = null; }
  if (out && Array.isArray(out.rows)) renderCompensation(out, calId);
}

$("btn-scene-full").onclick = () => {
  const f = $("scene");
  (f.requestFullscreen ? f.requestFullscreen() : Promise.reject(new Error("no full screen in this browser"))).catch((e) => show("robot-out", `full screen: ${e.message}`, true));
};

// ------------------------------------------------------------------------------------------ a click in the 3D scene
/** The pose last clicked in the scene (``/scene/state``'s ``selected``) becomes the pose of the plots. */
let sceneSeq = null;
async function watchScene() {
  for (;;) {
    await sleep(1500);
    if (document.hidden || !state.cal || $("scene").hidden) continue;
    try {
      const st = await api(sceneApi("/scene/state"));
      const sel = st.selected;
      if (sceneSeq === null) { sceneSeq = sel ? sel.seq : 0; continue; }
      if (sel && sel.seq !== sceneSeq) {
        sceneSeq = sel.seq;
        if (state.cal && state.cal.residuals.pose.includes(sel.pose)) { $("res-pose").value = sel.pose; drawResiduals(); }
      }
    } catch { /* headless or busy: try again */ }
  }
}

// ------------------------------------------------------------------------------------------ start: restore the address
// A link pasted into this tab (only the part after # changes) opens what it names, as a fresh load does.
window.addEventListener("hashchange", () => location.reload());
(async () => {
  try {
    const hh = await api("/health"); $("health").textContent = hh.status;
    watchWarmup();
    const c = await api("/cell");
    state.cell = c.description;  // the cell the server drives (cockpit serve --cell), named in the header
    if (c.headless) { $("scene").hidden = true; $("scene-off").hidden = false; }
    else $("scene").src = sceneFrameUrl(c.scene_url);  // this tab's 3D scene through this server (behind the token)
    const want = readHash();
    setModel(want.get("model") || "seed");
    await refreshRobots(want.get("robot") || undefined);
    const robot = state.robots.some((r) => r.name === want.get("robot")) ? want.get("robot") : state.robot;
    await chooseRobot(robot, { reset: false });
    if (!want.get("cal")) focus({ kind: "clear" });  // no error vectors left in the scene by another page
    if (want.get("ps")) await openPoseset(want.get("ps"));
    if (want.get("ds")) await openDataset(want.get("ds"));
    if (want.get("cal")) await openCalibration(want.get("cal"));
    if (want.get("cmp") && state.cal) await openCompare(want.get("cmp"));
    if (want.get("diag")) await openDiagnosis(want.get("diag"));
    document.body.dataset.ready = "1";
    if (!c.headless) watchScene();
  } catch (e) { $("health").textContent = e.message; $("health").classList.add("bad"); document.body.dataset.ready = "error"; }
})();
