// DOM helpers: every piece of data reaches the page as text (textContent, DOM nodes), never as HTML.
export const $ = (id) => document.getElementById(id);

/** An element with attributes (strings or handlers for on*) and children (nodes or text). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) if (c !== undefined && c !== null && c !== false) el.append(c instanceof Node ? c : String(c));
  return el;
}

export function clear(el) { (typeof el === "string" ? $(el) : el).replaceChildren(); }

/** A table: head (list of header cells) and rows (lists of cells: text or nodes). */
export function fillTable(el, head, rows) {
  const t = typeof el === "string" ? $(el) : el;
  t.replaceChildren();
  if (head) t.append(h("thead", {}, h("tr", {}, head.map((c) => h("th", {}, c)))));
  t.append(h("tbody", {}, rows.map((r) => h("tr", {}, r.map((c) => h("td", {}, c))))));
}

/** Text of a message element; ``err`` marks it as a failure (red), anything else clears that mark. */
export function show(id, text, err = false) {
  const el = typeof id === "string" ? $(id) : id;
  el.replaceChildren(...(Array.isArray(text) ? text : [text]));
  el.classList.toggle("err", err);
}

export const fmt = (v, d = 4) => (v === null || v === undefined || Number.isNaN(Number(v))) ? "–" : Number(v).toFixed(d);
export const when = (t) => new Date(t * 1000).toLocaleString();

/** Text for plotly, which reads a small HTML-like markup in labels and hover text: escape it to plain text. */
export const plain = (s) => String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
