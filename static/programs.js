// Robot programs: "Robot program" (the Pose set card) downloads the measurement program of the open pose set
// (POST /api/programs/measurement: KRL, RAPID, URScript, G-code); "Filter a program" (the Compensate card) sends a
// robot program through the open calibration (POST /api/programs/filter) and lists what happened to each target;
// the filtered files are downloads (kept in the history). Every value reaches the page as text (dom.js).
import { $, h, fillTable, show, fmt } from "./dom.js";
import { upload } from "./api.js";

/** What the page has open (the address keeps it: #…&ps=ID&cal=ID). */
const opened = (key) => new URLSearchParams(location.hash.slice(1)).get(key);

/** A download of ``blob`` under ``name`` (a link clicked, never a navigation away from the cockpit). */
function save(blob, name) {
  const a = h("a", { href: URL.createObjectURL(blob), download: name });
  document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10_000);
}

async function measurementProgram() {
  const poseset = opened("ps"), format = $("prog-format").value;
  if (!poseset) { show("prog-out", "make or open a pose set first", true); return; }
  show("prog-out", "writing the program…");
  try {
    const r = await fetch("/api/programs/measurement", {
      method: "POST", credentials: "same-origin", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ poseset, format, settle_s: Number($("prog-settle").value || 1) }),
    });
    if (!r.ok) {
      const body = await r.json().catch(() => ({}));
      throw new Error(typeof body.detail === "string" ? body.detail : `HTTP ${r.status}`);
    }
    const name = (/filename="([^"]+)"/.exec(r.headers.get("content-disposition") || "") || [])[1] || "program";
    save(await r.blob(), name);
    show("prog-out", `${name}: the pose set's poses in collection order, a settle and a marker at each`);
  } catch (e) { show("prog-out", e.message, true); }
}

function showFilter(r) {
  const head = ["file", "line", "status", "correction [mm]", "[deg]", "outside the envelope", "why not"];
  fillTable("filt-table", head, r.rows.map((x) => [x.file, String(x.line), x.status, fmt(x.correction_mm, 3),
    fmt(x.correction_deg, 4), x.outside || "", x.reason || ""]));
  const links = Object.keys(r.files).map((n) => h("a", {
    href: `/api/programs/filtered/${encodeURIComponent(r.id)}/files/${encodeURIComponent(n)}`, download: n,
  }, `download ${n}`));
  const lines = [`${r.program}: ${r.targets} targets, ${r.corrected} corrected, ${r.not_corrected} not corrected, `
    + `${r.outside} outside the calibration's envelope`, ...r.warnings.map((w) => `warning: ${w}`)];
  show("filt-out", [lines.join("\n"), h("div", {}, ...links.flatMap((a) => [a, " "]))], r.not_corrected > 0);
}

async function filterProgram() {
  const calibration = opened("cal"), file = $("filt-file").files[0], dat = $("filt-dat").files[0];
  if (!calibration) { show("filt-out", "open a calibration first: the program is filtered through it", true); return; }
  if (!file) { show("filt-out", "choose the program (KRL .src + its .dat, RAPID .mod, URScript, G-code)", true); return; }
  show("filt-out", "filtering…");
  try {
    const r = await upload("/programs/filter", { file, dat, calibration, tcp: $("comp-tcp").value || undefined });
    showFilter(r);
    window.dispatchEvent(new Event("cockpit:history"));  // the history lists it now
  } catch (e) { show("filt-out", e.message, true); }
}

$("btn-prog").onclick = measurementProgram;
$("btn-filt").onclick = filterProgram;
