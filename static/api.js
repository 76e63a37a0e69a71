// The REST API of this server (and nothing else). The token never lives in the page's script: the server turns
// /?token=… into an HttpOnly cookie that every same-origin request carries, and the page drops it from the address.
const url = new URL(location.href);
if (url.searchParams.has("token")) {
  url.searchParams.delete("token");
  history.replaceState(null, "", url.pathname + url.search + url.hash);
}

export async function api(path, opts = {}) {
  const r = await fetch("/api" + path, { credentials: "same-origin", ...opts });
  const text = await r.text();
  let body; try { body = JSON.parse(text); } catch { body = text; }
  if (!r.ok) {
    const d = body && body.detail;
    const msg = typeof d === "string" ? d : Array.isArray(d) ? d.map((e) => `${(e.loc || []).slice(1).join(".")}: ${e.msg}`).join("; ") : (r.statusText || `HTTP ${r.status}`);
    const err = new Error(msg); err.status = r.status; throw err;
  }
  return body;
}
export const post = (path, body) => api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
export const upload = (path, fields) => {
  const fd = new FormData();
  for (const [k, v] of Object.entries(fields)) if (v !== undefined && v !== null) fd.append(k, v);
  return api(path, { method: "POST", body: fd });
};
/** An API export as a Blob (for a download link that never navigates the cockpit away). */
export async function blob(path) {
  const r = await fetch("/api" + path, { credentials: "same-origin" });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.blob();
}
