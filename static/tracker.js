// "Import a tracker export" (the Measure card): the tracker software's text export and its mapping (TOML) matched
// to the open pose set by POST /api/datasets/import — first a preview (the first mapped rows, every unmatched row),
// then Accept stores the dataset and opens it. Every cell reaches the page as text (dom.js), never as HTML.
import { $, h, fillTable, show, fmt } from "./dom.js";
import { upload, api } from "./api.js";

/** The pose set open in the page (the address keeps it: #…&ps=ID). */
const openPoseset = () => new URLSearchParams(location.hash.slice(1)).get("ps");

function fields(preview) {
  const file = $("imp-file").files[0], mapping = $("imp-mapping").files[0], poseset = openPoseset();
  if (!poseset) throw new Error("make or open a pose set first: the export is matched to its poses");
  if (!file || !mapping) throw new Error("choose the export and its mapping (TOML)");
  return { file, mapping, poseset, preview: preview ? "true" : "false" };
}

function showResult(r) {
  fillTable("imp-rows", ["line", "pose", "target", "x [mm]", "y [mm]", "z [mm]", "t [s]", "°C"],
    r.rows.map((x) => [x.line, x.pose, x.target, fmt(x.x, 3), fmt(x.y, 3), fmt(x.z, 3), fmt(x.time_s, 1), fmt(x.temp_c, 1)]));
  const more = r.n_unmatched > r.unmatched.length ? [h("li", {}, `… ${r.n_unmatched - r.unmatched.length} more`)] : [];
  $("imp-unmatched").replaceChildren(...r.unmatched.map((u) => h("li", {}, u)), ...more);
  $("imp-unmatched-head").hidden = !r.n_unmatched;
}

async function run(preview) {
  show("imp-out", preview ? "reading the export…" : "storing…");
  $("btn-import-accept").disabled = true;
  try {
    const r = await upload("/datasets/import", fields(preview));
    showResult(r);
    const what = `${r.name}: ${r.poses} poses, ${r.readings} readings, ${r.n_unmatched} rows unmatched`
      + (r.warnings.length ? `\nwarning: ${r.warnings.join("\nwarning: ")}` : "");
    if (preview) {
      show("imp-out", `${what} (first ${r.rows.length} rows below; nothing stored yet)`);
      $("btn-import-accept").disabled = false;
    } else {
      show("imp-out", `dataset ${r.id} stored: ${what}`);
      const p = new URLSearchParams(location.hash.slice(1));
      p.set("ds", r.id);
      location.hash = p.toString();  // the page opens what the address names (the new dataset)
    }
  } catch (e) { show("imp-out", e.message, true); }
}

$("btn-import-preview").onclick = () => run(true);
$("btn-import-accept").onclick = () => run(false);
for (const id of ["imp-file", "imp-mapping"]) $(id).onchange = () => { $("btn-import-accept").disabled = true; };
// the measure button names the cell the server drives (cockpit serve --cell)
api("/cell").then((c) => { if (!c.simulated) $("btn-measure").textContent = `Measure on the ${c.description}`; })
  .catch(() => {});
