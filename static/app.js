// afdi web page: cases, trained classifiers with their confusion matrices, ROC curves and accuracy
// per test design, and forms that start training and design jobs with live progress (server-sent
// events). Plain JS and inline SVG; everything comes from this server's JSON API.
//
// Deep link: `/#classifier=<id>` selects a classifier. Hooks for tests: the confusion matrix is
// `table[data-testid="confusion-matrix"][data-classifier-id]`, its cells
// `td[data-predicted][data-actual]` hold `.cm-rate` (the rate as `12.3%`, one decimal) and
// `.cm-count` (the count); `body[data-state]` is `loading`, then `ready` (or `error`), when
// `body[data-page-width]` and `[data-viewport-width]` say whether the page fits its window; a user
// case's report is `[data-testid="model-report"][data-case]`.
"use strict";

/* ------------------------------------------------------------------ DOM helpers */

const $ = (id) => document.getElementById(id);
const SVG_NS = "http://www.w3.org/2000/svg";

function appendChildren(parent, children) {
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    parent.append(c instanceof Node ? c : String(c));
  }
  return parent;
}

function setAttrs(e, attrs) {
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.setAttribute("class", v);
    else if (k === "dataset") Object.assign(e.dataset, v);
    else if (k.startsWith("on") && typeof v === "function") e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : String(v));
  }
  return e;
}

/** An HTML element: h("td", {class: "x"}, "text", child, …). */
const h = (tag, attrs, ...children) => appendChildren(setAttrs(document.createElement(tag), attrs), children);
/** An SVG element. */
const s = (tag, attrs, ...children) => appendChildren(setAttrs(document.createElementNS(SVG_NS, tag), attrs), children);

function show(e, visible = true) { e.hidden = !visible; }

/* ------------------------------------------------------------------ formatting */

const SUPERSCRIPT = { "-": "⁻", "+": "", 0: "⁰", 1: "¹", 2: "²", 3: "³", 4: "⁴", 5: "⁵", 6: "⁶", 7: "⁷", 8: "⁸", 9: "⁹" };
const sup = (text) => [...String(text)].map((c) => SUPERSCRIPT[c] ?? c).join("");
const trimMantissa = (m) => (m.includes(".") ? m.replace(/0+$/, "").replace(/\.$/, "") : m);
const NBSP = "\u00a0";

/** A number for reading: 3 significant digits, scientific (× 10ⁿ) when very small or large. */
function fmtNum(v, sig = 3) {
  if (typeof v !== "number" || Number.isNaN(v)) return "–";
  if (!Number.isFinite(v)) return v > 0 ? "∞" : "−∞";
  if (v === 0) return "0";
  const a = Math.abs(v);
  let text;
  if (a >= 1e-3 && a < 1e5) {
    text = String(Number(v.toPrecision(sig)));
  } else {
    const [m, e] = v.toExponential(sig - 1).split("e");
    text = `${trimMantissa(m)}${NBSP}×${NBSP}10${sup(Number(e))}`;
  }
  return text.replace(/^-/, "−");
}

/** An SI unit as written by the API (`m^3/s`) for reading (`m³/s`); `1` (dimensionless) is empty. */
function fmtUnit(unit) {
  if (!unit || unit === "1" || unit === "-") return "";
  return unit.replace(/\^\(?(-?\d+)\)?/g, (_, e) => sup(e)).replace(/\*/g, "·");
}

function fmtQty(v, unit) {
  const u = fmtUnit(unit);
  return u ? `${fmtNum(v)}${NBSP}${u}` : fmtNum(v);
}

/** A rate in [0, 1] as a percentage with one decimal: `91.0%` (the confusion-matrix format). */
const fmtPct = (r, digits = 1) => `${(100 * r).toFixed(digits)}%`;
const fmtAuc = (x) => (Number.isFinite(x) ? x.toFixed(3) : "–");
const fmtInt = (n) => (Number.isFinite(n) ? n.toLocaleString("en-US") : "–");
const shortId = (id) => String(id).slice(0, 8);

/** An RFC 3339 time as local `YYYY-MM-DD HH:MM`, in a <time> element. */
function fmtWhen(iso) {
  if (!iso) return h("span", {}, "–");
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return h("span", {}, iso);
  const p = (n) => String(n).padStart(2, "0");
  const text = `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}`;
  return h("time", { datetime: iso, title: d.toString() }, text);
}

/** The value to put in a number input: exact, exponent form for small magnitudes (`1e-5`). */
function inputValue(v) {
  if (!Number.isFinite(v)) return "";
  if (v === 0) return "0";
  const a = Math.abs(v);
  return a < 1e-3 || a >= 1e6 ? v.toExponential() : String(v);
}

/* ------------------------------------------------------------------ API */

class ApiError extends Error {
  constructor(status, problem) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.title = problem.title || "";
    this.detail = problem.detail || "";
    this.field = problem.field || null;
    this.retryAfter = problem.retryAfter || null;
  }
}

const TOKEN_KEY = "afdi-token";
function token() {
  try { return sessionStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}

async function api(path, { method = "GET", body } = {}) {
  const headers = { Accept: "application/json, application/problem+json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const t = token();
  if (t) headers.Authorization = `Bearer ${t}`;
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new ApiError(0, { title: "Network error", detail: `the server did not answer (${e.message})` });
  }
  const text = await response.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = null; }
  }
  if (!response.ok) {
    const p = data && typeof data === "object" ? data : {};
    const problem = {
      title: p.title || response.statusText || "Error",
      detail: p.detail || (data === null && text ? text.slice(0, 300) : `HTTP ${response.status}`),
      field: p.field,
      retryAfter: response.headers.get("Retry-After"),
    };
    if (response.status === 401 && !p.detail) problem.detail = "this server needs an access token (see the bottom of the page)";
    throw new ApiError(response.status, problem);
  }
  if (data === null && text) throw new ApiError(response.status, { title: "Bad answer", detail: `${path} did not return JSON` });
  return data;
}

/** An error as DOM content: title, detail, the field at fault, and what to do. */
function errorContent(err, context) {
  const parts = [];
  if (context) parts.push(h("strong", {}, `${context}: `));
  if (err instanceof ApiError) {
    const status = err.status ? ` (${err.status})` : "";
    parts.push(h("span", { class: "problem-title" }, `${err.title || "Error"}${status}: `));
    parts.push(h("span", { class: "problem-detail", "data-testid": "problem-detail" }, err.detail));
    if (err.field) parts.push(" ", h("span", { class: "problem-field" }, "Field: ", h("code", {}, err.field)));
    if (err.status === 429) parts.push(` Try again in ${err.retryAfter || "a few"} s.`);
    if (err.status === 401 || err.status === 403) parts.push(" Check the access token at the bottom of the page.");
  } else {
    parts.push(h("span", { class: "problem-detail" }, String(err && err.message ? err.message : err)));
  }
  return parts;
}

function showError(box, err, context) {
  box.replaceChildren(...errorContent(err, context));
  show(box, true);
}

function clearError(box) {
  box.replaceChildren();
  show(box, false);
}

/* ------------------------------------------------------------------ state */

const state = {
  cases: [],
  caseById: new Map(),
  classifiers: [], // summaries, newest first
  details: new Map(), // id → full classifier (immutable once trained)
  selected: null, // selected classifier id
  excluded: new Set(), // classifier ids not drawn in the comparison
  seenCases: new Set(), // cases whose default comparison set was chosen
  jobs: [],
  jobsTimer: null,
  jobsLoaded: false,
  selectSeq: 0,
};

const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);
const PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000"];
const DASHES = ["", "6 3", "2 2.5", "8 3 2 3"];
const MAX_DEFAULT_COMPARED = 8;

function inputsOf(caseId) {
  const c = state.caseById.get(caseId);
  return c ? c.inputs : [];
}

/** Every design the page knows of for a case (its classifiers' and design jobs'). */
function knownDesigns(caseId) {
  const designs = [];
  for (const c of state.classifiers || []) if (c.case === caseId && c.design) designs.push(c.design);
  for (const j of state.jobs || []) {
    if (j.case !== caseId) continue;
    if (j.result && j.result.design) designs.push(j.result.design);
    if (j.request && j.request.design) designs.push(j.request.design);
  }
  return designs;
}

/**
 * Significant digits for input `name` of a case: 4 at least, more until the case's distinct
 * designs read differently (a 1514 rpm design must not read as 1510 rpm), at most 8.
 */
function designDigits(caseId, name) {
  const values = [...new Set(knownDesigns(caseId).map((d) => d[name]).filter((v) => typeof v === "number"))];
  for (let sig = 4; sig < 8; sig++) {
    if (new Set(values.map((v) => fmtNum(v, sig))).size === values.length) return sig;
  }
  return 8;
}

/** The inputs of a design in the case's order: {name, value, text: `name = value unit`}. */
function designEntries(caseId, design) {
  const inputs = inputsOf(caseId);
  const names = inputs.length ? inputs.map((i) => i.name) : Object.keys(design || {});
  const extra = Object.keys(design || {}).filter((k) => !names.includes(k));
  return [...names, ...extra]
    .filter((n) => design && n in design)
    .map((n) => {
      const input = inputs.find((i) => i.name === n);
      const u = fmtUnit(input ? input.unit : "");
      const v = fmtNum(design[n], designDigits(caseId, n));
      return { name: n, value: design[n], text: `${n} = ${u ? `${v}${NBSP}${u}` : v}` };
    });
}

const designLines = (caseId, design) => designEntries(caseId, design).map((e) => e.text);

/** A design as a list, one input a line (the exact value in the tooltip). */
function designList(caseId, design) {
  return h("ul", { class: "design" }, designEntries(caseId, design).map((e) => h("li", { title: `${e.name} = ${e.value}` }, e.text)));
}

function scenarioName(caseId, id) {
  const c = state.caseById.get(caseId);
  const sc = c && c.scenarios.find((x) => x.id === id);
  return sc ? sc.name : id;
}

/* ------------------------------------------------------------------ loading */

async function loadCases() {
  const list = await api("/cases");
  state.cases = list.items;
  state.caseById = new Map(list.items.map((c) => [c.id, c]));
  // a user case's report (GET /cases/{id}); one that cannot be read shows its error
  state.reports = new Map(await Promise.all(list.items.filter((c) => c.source === "user").map(async (c) => {
    try { return [c.id, (await api(`/cases/${encodeURIComponent(c.id)}`)).report]; } catch (err) { return [c.id, err]; }
  })));
  renderCases();
  fillCaseSelects();
  renderClassifierFilter();
}

async function loadClassifiers() {
  const list = await api("/classifiers");
  state.classifiers = list.items;
  const ids = new Set(list.items.map((c) => c.id));
  for (const id of state.details.keys()) if (!ids.has(id)) state.details.delete(id);
  renderClassifierTable();
  return list.items;
}

async function classifierDetail(id) {
  if (state.details.has(id)) return state.details.get(id);
  const c = await api(`/classifiers/${encodeURIComponent(id)}`);
  state.details.set(c.id, c);
  return c;
}

async function loadHealth() {
  try {
    const hth = await api("/health");
    $("server-version").textContent = `afdi ${hth.version} · ${hth.status}`;
  } catch {
    $("server-version").textContent = "afdi (health unknown)";
  }
}

/* ------------------------------------------------------------------ classifiers table */

function renderClassifierFilter() {
  const select = $("classifier-filter");
  const previous = select.value;
  select.replaceChildren(h("option", { value: "" }, "all cases"), ...state.cases.map((c) => h("option", { value: c.id }, c.id)));
  select.value = state.cases.some((c) => c.id === previous) ? previous : "";
}

function renderClassifierTable() {
  const body = $("classifiers").tBodies[0];
  body.replaceChildren();
  const filter = $("classifier-filter").value;
  const shown = state.classifiers.filter((c) => !filter || c.case === filter);
  $("classifier-count").textContent = state.classifiers.length === 0 ? ""
    : `${shown.length} of ${state.classifiers.length} classifier${state.classifiers.length === 1 ? "" : "s"}`;
  if (state.classifiers.length === 0) {
    body.append(h("tr", {}, h("td", { colspan: 9, class: "placeholder" },
      "No classifier yet. ", h("a", { href: "#jobs-section" }, "Train one"), " with the form below.")));
    return;
  }
  if (shown.length === 0) {
    body.append(h("tr", {}, h("td", { colspan: 9, class: "placeholder" }, `No classifier of ${filter} yet.`)));
    return;
  }
  for (const c of shown) {
    const selected = c.id === state.selected;
    const tr = h("tr", { class: selected ? "selected" : null, "data-classifier-id": c.id },
      h("td", {}, h("a", {
        href: `#classifier=${c.id}`, "aria-current": selected ? "true" : null,
        "aria-label": `Classifier ${c.id}`, "data-testid": "classifier-link",
      }, h("code", {}, shortId(c.id)))),
      h("td", { title: (state.caseById.get(c.case) || {}).title || "" }, c.case),
      h("td", {}, designList(c.case, c.design)),
      h("td", { class: "num" }, fmtPct(c.accuracy)),
      h("td", { class: "num" }, String(c.k)),
      h("td", { class: "num" }, String(c.components)),
      h("td", { class: "num" }, fmtInt(c.runs_per_scenario)),
      h("td", {}, fmtWhen(c.created_at)),
      h("td", {}, c.active ? h("span", { class: "badge active" }, "active") : makeActiveButton(c)));
    // a click anywhere on the row selects it too (the link is the keyboard way)
    tr.addEventListener("click", (ev) => {
      if (ev.target.closest("a, button")) return;
      location.hash = `classifier=${c.id}`;
    });
    body.append(tr);
  }
  // keep the selected row in view inside the scrolling table (without scrolling the page)
  const row = body.querySelector("tr.selected");
  const box = $("classifiers-scroll");
  if (row && box.scrollHeight > box.clientHeight) {
    const r = row.getBoundingClientRect(), b = box.getBoundingClientRect();
    const head = $("classifiers").tHead.getBoundingClientRect().height;
    if (r.top < b.top + head || r.bottom > b.bottom) box.scrollTop += r.top - b.top - head;
  }
}

/** A button that makes classifier `c` (not active) its case's active one: `PUT /cases/{case}/active`. */
function makeActiveButton(c) {
  const b = h("button", {
    type: "button", class: "secondary small", "data-testid": "make-active", "data-classifier-id": c.id,
    "aria-label": `Make classifier ${shortId(c.id)} the active classifier of ${c.case}`,
    title: `POST /diagnose on ${c.case} will use this classifier`,
  }, "Make active");
  b.addEventListener("click", async (ev) => {
    ev.stopPropagation();
    b.disabled = true;
    clearError($("global-error"));
    try {
      await api(`/cases/${encodeURIComponent(c.case)}/active`, { method: "PUT", body: { classifier_id: c.id } });
    } catch (err) {
      showError($("global-error"), err, `Cannot make classifier ${shortId(c.id)} active`);
      b.disabled = false;
      return;
    }
    await refreshActive();
  });
  return b;
}

/** Reloads what shows which classifier is active: the list, the cases and the selected detail. */
async function refreshActive() {
  try {
    await Promise.all([loadClassifiers(), loadCases()]);
  } catch (err) {
    showError($("global-error"), err, "Cannot refresh the classifiers");
    return;
  }
  const selected = state.selected && state.details.get(state.selected);
  if (selected && $("detail-section").dataset.classifierId === selected.id) renderDetail(selected);
}

/* ------------------------------------------------------------------ classifier detail */

function metaRow(dl, term, ...value) {
  dl.append(h("dt", {}, term), h("dd", {}, ...value));
}

function renderDetail(c) {
  const caseView = state.caseById.get(c.case);
  const a = c.assessment;
  $("detail-heading").replaceChildren(`Classifier `, h("code", {}, shortId(c.id)), ` · ${caseView ? caseView.title : c.case}`);
  $("detail-section").dataset.classifierId = c.id;

  const dl = $("detail-meta");
  dl.replaceChildren();
  const totalRuns = a.counts.flat().reduce((x, y) => x + y, 0);
  metaRow(dl, "Id", h("code", { class: "wrap" }, c.id));
  const summary = state.classifiers.find((x) => x.id === c.id);
  const active = summary ? summary.active : c.active; // the cached detail may predate a newer choice
  metaRow(dl, "Case", `${c.case}`, " ", active ? h("span", { class: "badge active" }, "active") : makeActiveButton(c));
  metaRow(dl, "Test design", designList(c.case, c.design), staircaseChart(c.case, c.profiles));
  metaRow(dl, "Accuracy", h("strong", {}, fmtPct(a.accuracy)), ` of ${fmtInt(totalRuns)} test runs`);
  metaRow(dl, h("abbr", { title: "neighbours of the k-NN vote" }, "k"), String(a.k));
  metaRow(dl, h("abbr", { title: "principal components kept" }, "N′"), `${c.components}`, c.standardised ? " (standardised features)" : "");
  metaRow(dl, "Runs per scenario", `${fmtInt(c.runs_per_scenario)} in each of the training, validation and test sets`);
  metaRow(dl, "Seed", String(c.seed));
  if (c.layout) {
    const outs = c.layout.outputs.map((o, i) => {
      const u = fmtUnit(c.layout.units[i]);
      return u ? `${o} [${u}]` : o;
    }).join(", ");
    metaRow(dl, "Measurement", `${c.layout.samples} ${c.mode === "dynamic" ? "samples in time" : "samples"} of ${outs}`);
    // several tests: where each test's samples lie in what POST /diagnose takes
    if ((c.layout.tests || []).length > 1) {
      metaRow(dl, "Tests", h("ol", { class: "test-layout", "data-testid": "test-layout" }, c.layout.tests.map((t, k) =>
        h("li", {}, `test ${k + 1} (${t.kind}): samples ${t.first_sample + 1}–${t.first_sample + t.samples}` +
          (t.sample_times_s.length ? ` at ${fmtNum(t.sample_times_s[0])}–${fmtNum(t.sample_times_s[t.sample_times_s.length - 1])} s of its own clock` : "")))));
    }
  }
  if (c.failed_runs) metaRow(dl, "Failed runs", String(c.failed_runs));
  metaRow(dl, "Trained", fmtWhen(c.created_at));

  const vt = $("detail-validation").querySelector("table");
  vt.replaceChildren(
    h("thead", {}, h("tr", {}, h("th", { scope: "col", class: "num" }, "N′"), h("th", { scope: "col", class: "num" }, "k"),
      h("th", { scope: "col", class: "num" }, "Sum of CCRs"), h("th", { scope: "col", class: "num" }, "Accuracy"))),
    h("tbody", {}, (c.validation || []).map((v) => h("tr", {
      class: v.components === c.components && v.k === a.k ? "selected" : null,
    }, h("td", { class: "num" }, String(v.components)), h("td", { class: "num" }, String(v.k)),
    h("td", { class: "num" }, v.ccr_sum.toFixed(3)), h("td", { class: "num" }, fmtPct(v.accuracy))))));
  show($("detail-validation"), (c.validation || []).length > 0);

  // per-class T²/Q control limits that POST /diagnose applies (absent for older classifiers)
  const limits = a.limits;
  const lt = $("detail-limits").querySelector("table");
  if (limits) {
    $("detail-limits-note").textContent =
      `Each limit is the ${fmtPct(limits.confidence)} empirical quantile of the statistic over the class's own training runs. ` +
      `A measurement beyond the T² or Q limit of every class is diagnosed unknown (out of distribution). ` +
      `The last columns: how often each scenario's test runs fall outside its own limits, and outside every class's.`;
    const num = (x) => (Number.isFinite(x) ? x.toPrecision(4) : "–");
    lt.replaceChildren(
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Class"), h("th", { scope: "col", class: "num" }, "N′"),
        h("th", { scope: "col", class: "num" }, "T² limit"), h("th", { scope: "col", class: "num" }, "Q limit"),
        h("th", { scope: "col", class: "num" }, "Test runs outside (T² / Q / either)"),
        h("th", { scope: "col", class: "num" }, "Test runs unknown"))),
      h("tbody", {}, limits.classes.map((k) => h("tr", { "data-scenario": k.class },
        h("td", {}, k.class), h("td", { class: "num" }, String(k.components)),
        h("td", { class: "num", "data-t2-limit": String(k.t2_limit) }, num(k.t2_limit)),
        h("td", { class: "num", "data-q-limit": String(k.q_limit) }, num(k.q_limit)),
        h("td", { class: "num" }, `${fmtPct(k.test_outside_t2)} / ${fmtPct(k.test_outside_q)} / ${fmtPct(k.test_outside_either)}`),
        h("td", { class: "num" }, fmtPct(k.test_unknown))))));
  } else {
    $("detail-limits-note").textContent = "This classifier was trained before the limits existed: POST /diagnose reports none for it and never answers unknown.";
    lt.replaceChildren();
  }

  $("confusion-matrix-caption").textContent =
    `Confusion matrix of ${shortId(c.id)} on the independent test set: rows are the predicted scenario, ` +
    `columns the actual one; each column sums to 100%. The small number is the count of runs.`;
  $("confusion-matrix-holder").replaceChildren(confusionMatrix(c));
}

/** Cell colour: blue for the diagonal (correct), red off it (confused); darker for larger rates. */
function cellColour(rate, diagonal) {
  const r = Math.min(1, Math.max(0, rate));
  const lightness = diagonal ? 97 - 62 * r : 97 - 57 * r;
  return { bg: diagonal ? `hsl(211 80% ${lightness}%)` : `hsl(4 78% ${lightness}%)`, dark: lightness < 50 };
}

function confusionMatrix(c) {
  const a = c.assessment;
  const names = new Map((c.classes || []).map((k) => [k.id, k.name]));
  const classes = a.classes.map((id) => ({ id, name: names.get(id) || scenarioName(c.case, id) }));
  const n = classes.length;
  const totals = classes.map((_, j) => a.counts.reduce((sum, row) => sum + (row[j] || 0), 0));
  const label = (k) => [h("span", { class: "sid" }, k.id), k.name && k.name !== k.id ? h("span", { class: "sname" }, k.name) : null];

  const head = h("thead", {},
    h("tr", {}, h("td", { class: "corner", colspan: 2, rowspan: 2 }),
      h("th", { scope: "colgroup", colspan: n, class: "axis" }, "Actual scenario")),
    h("tr", {}, classes.map((k) => h("th", { scope: "col", "data-scenario": k.id }, label(k)))));
  const body = h("tbody", {});
  a.confusion.forEach((row, i) => {
    const tr = h("tr", {});
    if (i === 0) tr.append(h("th", { scope: "rowgroup", rowspan: n, class: "axis axis-predicted" }, h("span", {}, "Predicted scenario")));
    tr.append(h("th", { scope: "row", "data-scenario": classes[i].id }, label(classes[i])));
    row.forEach((rate, j) => {
      const count = a.counts[i][j];
      const { bg, dark } = cellColour(rate, i === j);
      const td = h("td", {
        class: `${i === j ? "diag" : "off"}${dark ? " dark" : ""}`,
        "data-predicted": classes[i].id, "data-actual": classes[j].id,
        "data-rate": String(rate), "data-count": String(count),
        title: `${count} of ${totals[j]} runs of “${classes[j].name}” classified as “${classes[i].name}”`,
      }, h("span", { class: "cm-rate" }, fmtPct(rate)), h("span", { class: "cm-count" }, String(count)));
      td.style.backgroundColor = bg;
      tr.append(td);
    });
    body.append(tr);
  });
  const foot = h("tfoot", {}, h("tr", {}, h("th", { scope: "row", colspan: 2 }, "Runs of each scenario"),
    totals.map((t) => h("td", {}, fmtInt(t)))));
  return h("table", { class: "cm", "data-testid": "confusion-matrix", "data-classifier-id": c.id, "aria-describedby": "confusion-matrix-caption" },
    head, body, foot);
}

/* ------------------------------------------------------------------ selection and routing */

function hashClassifier() {
  const hash = location.hash.replace(/^#/, "");
  if (!hash.includes("=")) return null;
  const id = new URLSearchParams(hash).get("classifier");
  return id ? id.trim() : null;
}

async function selectClassifier(id, { focus = false } = {}) {
  const seq = ++state.selectSeq;
  state.selected = id;
  renderClassifierTable();
  show($("detail-section"), true);
  const errorBox = $("detail-error");
  let c;
  try {
    c = await classifierDetail(id);
  } catch (err) {
    if (seq !== state.selectSeq) return;
    $("detail-heading").replaceChildren("Classifier ", h("code", {}, id));
    delete $("detail-section").dataset.classifierId;
    show($("detail-body"), false);
    showError(errorBox, err, `Cannot show classifier ${id}`);
    return;
  }
  if (seq !== state.selectSeq) return;
  clearError(errorBox);
  show($("detail-body"), true);
  renderDetail(c);
  await renderComparison(c.case);
  if (focus) {
    $("detail-section").scrollIntoView({ block: "start" });
    $("detail-heading").focus({ preventScroll: true });
  }
}

async function route({ focus = false } = {}) {
  const id = hashClassifier();
  if (id) return selectClassifier(id, { focus });
  if (state.selected && state.classifiers.some((c) => c.id === state.selected)) return selectClassifier(state.selected);
  if (state.classifiers.length > 0) return selectClassifier(state.classifiers[0].id);
  state.selected = null;
  show($("detail-section"), false);
  show($("compare-body"), false);
  $("compare-empty").textContent = "Train classifiers at different test designs of a case to compare them here.";
  show($("compare-empty"), true);
  return undefined;
}

/* ------------------------------------------------------------------ charts */

const CHART = { w: 280, h: 268, l: 42, r: 8, t: 8, b: 38 };

/** An accessible chart: an <svg> (width w, height H) labelled by its title and description. */
function chartSvg(w, H, cls, title, desc) {
  const uid = `chart-${Math.random().toString(36).slice(2, 9)}`;
  return s("svg", { viewBox: `0 0 ${w} ${H}`, class: cls, role: "img", "aria-labelledby": `${uid}-t ${uid}-d` },
    s("title", { id: `${uid}-t` }, title), s("desc", { id: `${uid}-d` }, desc));
}

/** Vertical gridlines with percentage ticks at 0, 25, 50, 75 and 100 % of a bar chart's x axis. */
function percentGrid(svg, X, top, height) {
  for (let i = 0; i <= 4; i += 1) {
    const v = i / 4;
    svg.append(s("line", { class: "gridline", x1: X(v), y1: top, x2: X(v), y2: top + height }),
      s("text", { class: "tick", x: X(v), y: top + height + 12, "text-anchor": "middle" }, `${100 * v}%`));
  }
}

function chartFrame({ xLabel, yLabel, title, desc }) {
  const { w, h: H, l, r, t, b } = CHART;
  const pw = w - l - r, ph = H - t - b;
  const X = (x) => l + Math.min(1, Math.max(0, x)) * pw;
  const Y = (y) => t + (1 - Math.min(1, Math.max(0, y))) * ph;
  const svg = chartSvg(w, H, "chart", title, desc);
  const grid = s("g", { class: "grid" });
  const ticks = s("g", { class: "ticks" });
  for (let i = 0; i <= 5; i += 1) {
    const v = i / 5;
    const label = v === 0 ? "0" : v === 1 ? "1" : v.toFixed(1);
    grid.append(s("line", { x1: X(v), y1: t, x2: X(v), y2: t + ph }), s("line", { x1: l, y1: Y(v), x2: l + pw, y2: Y(v) }));
    ticks.append(s("text", { x: X(v), y: t + ph + 12, "text-anchor": "middle" }, label),
      s("text", { x: l - 5, y: Y(v) + 3.5, "text-anchor": "end" }, label));
  }
  svg.append(grid, ticks,
    s("rect", { class: "frame", x: l, y: t, width: pw, height: ph }),
    s("text", { class: "axis-label", x: l + pw / 2, y: H - 6, "text-anchor": "middle" }, xLabel),
    s("text", { class: "axis-label", x: 0, y: 0, transform: `translate(11 ${t + ph / 2}) rotate(-90)`, "text-anchor": "middle" }, yLabel));
  return { svg, X, Y, pw, ph };
}

/** Curves in [0,1]²: series = [{key, label, colour, dash, selected, points: [[x, y]], value}]. */
function lineChart({ title, desc, xLabel, yLabel, series, diagonal, valueName }) {
  const { svg, X, Y, pw, ph } = chartFrame({ title, desc, xLabel, yLabel });
  if (diagonal) svg.append(s("line", { class: "chance", x1: X(0), y1: Y(0), x2: X(1), y2: Y(1) }));
  const ordered = [...series].sort((p, q) => Number(p.selected) - Number(q.selected));
  for (const sr of ordered) {
    const pts = sr.points.map(([x, y]) => `${X(x).toFixed(2)},${Y(y).toFixed(2)}`).join(" ");
    svg.append(s("polyline", {
      class: `curve${sr.selected ? " selected" : ""}`, points: pts, stroke: sr.colour,
      "stroke-dasharray": sr.dash || null, "data-classifier-id": sr.key,
    }, s("title", {}, `${sr.label}: ${valueName} ${fmtAuc(sr.value)}`)));
  }
  // legend in the lower right of the plot, where the curves rarely go
  const rowH = Math.min(13, (ph - 30) / Math.max(1, series.length));
  const lw = 104, lh = series.length * rowH + 18;
  const lx = CHART.l + pw - lw - 4, ly = CHART.t + ph - lh - 4;
  const legend = s("g", { class: "legend", "data-testid": "chart-legend" },
    s("rect", { x: lx, y: ly, width: lw, height: lh, rx: 3 }),
    s("text", { class: "legend-title", x: lx + 6, y: ly + 12 }, valueName));
  series.forEach((sr, i) => {
    const y = ly + 18 + i * rowH + 6;
    legend.append(
      s("line", { x1: lx + 6, y1: y - 3.5, x2: lx + 24, y2: y - 3.5, stroke: sr.colour, "stroke-dasharray": sr.dash || null, class: `swatch${sr.selected ? " selected" : ""}` }),
      s("text", { x: lx + 29, y, class: sr.selected ? "selected" : null }, sr.label),
      s("text", { x: lx + lw - 6, y, "text-anchor": "end", class: `legend-value${sr.selected ? " selected" : ""}`, "data-classifier-id": sr.key, "data-value": String(sr.value) },
        fmtAuc(sr.value)));
  });
  svg.append(legend);
  return svg;
}

/**
 * The input profiles of a design's dynamic tests (the server's `profiles`), as staircases: the
 * pre-test phase at the nominal inputs, then each level at its switching times, every input drawn
 * as a share of its range [lower, upper]. Null when no test is dynamic.
 */
function staircaseChart(caseId, profiles) {
  const c = state.caseById.get(caseId);
  if (!c || !profiles || !profiles.length) return null;
  // the case's design variables carry level and test marks (`u1[2]`, `test2.u1`): the ranges
  // are the input's own
  const base = (name) => name.replace(/^test\d+\./, "").replace(/\[\d+\]$/, "");
  const range = new Map();
  for (const i of c.inputs) if (!range.has(base(i.name))) range.set(base(i.name), i);
  const box = h("div", { class: "staircases" });
  for (const p of profiles) box.append(profileFigure(p, range, profiles.length > 1));
  return box;
}

function profileFigure(p, range, several) {
  const levels = p.levels;
  const end = levels[levels.length - 1].end_s;
  const pre = levels.find((l) => l.pre_test);
  const switchAt = pre ? pre.end_s : levels[0].start_s;
  const inputs = p.inputs.map((name) => {
    const r = range.get(name) || { unit: "", lower: 0, upper: 1 };
    return { name, unit: r.unit, lower: r.lower, upper: r.upper };
  });
  const share = (inp, v) => (inp.upper > inp.lower ? (v - inp.lower) / (inp.upper - inp.lower) : 0);
  const desc = inputs.map((inp, n) => `${inp.name}: ` + levels.map((l) =>
    `${fmtNum(l.inputs[n])} from ${fmtNum(l.start_s)} s${l.pre_test ? " (pre-test, nominal)" : ""}`).join(", ")).join("; ");
  const title = several ? `Input profile of test ${p.test}` : "Input profile";
  const { svg, X, Y } = chartFrame({ title, desc, xLabel: `time / ${fmtNum(end)} s`, yLabel: "share of input range" });
  inputs.forEach((inp, n) => {
    const pts = [];
    for (const l of levels) {
      const y = share(inp, l.inputs[n]);
      pts.push([l.start_s / end, y], [l.end_s / end, y]);
    }
    svg.append(s("polyline", { class: "curve staircase", "data-input": inp.name, "data-test": String(p.test), stroke: PALETTE[n % PALETTE.length],
      points: pts.map(([x, y]) => `${X(x).toFixed(2)},${Y(y).toFixed(2)}`).join(" ") }, s("title", {}, inp.name)));
  });
  svg.append(s("line", { class: "chance", x1: X(switchAt / end), y1: Y(0), x2: X(switchAt / end), y2: Y(1) }));
  const key = h("ul", { class: "design-key" }, inputs.map((inp, n) => h("li", { style: `color: ${PALETTE[n % PALETTE.length]}` },
    `${inp.name} (${fmtNum(inp.lower)} – ${fmtNum(inp.upper)}${inp.unit ? ` ${fmtUnit(inp.unit)}` : ""})`)));
  const fig = chartFigure(`${title} (staircase; dashed: the switch)`, svg);
  fig.dataset.testid = "staircase";
  fig.dataset.test = String(p.test);
  fig.append(key);
  return fig;
}

/** Horizontal bars of accuracy per design. */
function barChart({ title, desc, rows }) {
  const w = CHART.w, l = 34, r = 46, t = 6, b = 36, rowH = 24;
  const pw = w - l - r;
  const H = t + b + Math.max(1, rows.length) * rowH;
  const X = (x) => l + Math.min(1, Math.max(0, x)) * pw;
  const svg = chartSvg(w, H, "chart bars", title, desc);
  const ph = H - t - b;
  percentGrid(svg, X, t, ph);
  rows.forEach((row, i) => {
    const y = t + i * rowH;
    svg.append(
      s("text", { class: `bar-label${row.selected ? " selected" : ""}`, x: l - 5, y: y + rowH / 2 + 4, "text-anchor": "end" }, row.label),
      s("rect", { class: `bar${row.selected ? " selected" : ""}`, x: X(0), y: y + 4, width: Math.max(0.5, X(row.value) - X(0)), height: rowH - 8, fill: row.colour, "data-classifier-id": row.key },
        s("title", {}, `${row.label}: accuracy ${fmtPct(row.value)}`)),
      s("text", { class: "bar-value", x: X(row.value) + 4, y: y + rowH / 2 + 4 }, fmtPct(row.value)));
  });
  svg.append(s("line", { class: "axis-line", x1: X(0), y1: t, x2: X(0), y2: t + ph }),
    s("text", { class: "axis-label", x: l + pw / 2, y: H - 6, "text-anchor": "middle" }, "Accuracy on the test set"));
  return svg;
}

/** Horizontal bars grouped by scenario: the correct classification rate of each design. */
function groupedBarChart({ title, desc, groups }) {
  const w = CHART.w, l = 8, r = 40, t = 4, b = 36, barH = 8, gap = 3, groupPad = 20;
  const pw = w - l - r;
  const groupH = (g) => groupPad + g.bars.length * (barH + gap);
  const H = t + b + groups.reduce((sum, g) => sum + groupH(g), 0);
  const X = (x) => l + Math.min(1, Math.max(0, x)) * pw;
  const svg = chartSvg(w, H, "chart bars", title, desc);
  const ph = H - t - b;
  percentGrid(svg, X, t, ph);
  let y = t;
  for (const g of groups) {
    svg.append(s("text", { class: "group-label", x: l, y: y + 13 }, g.label));
    y += groupPad - 2;
    for (const bar of g.bars) {
      svg.append(
        s("rect", { class: `bar${bar.selected ? " selected" : ""}`, x: X(0), y, width: Math.max(0.5, X(bar.value) - X(0)), height: barH, fill: bar.colour, "data-classifier-id": bar.key },
          s("title", {}, `${bar.label}, ${g.label}: ${fmtPct(bar.value)}`)),
        s("text", { class: `bar-value${bar.selected ? " selected" : ""}`, x: X(bar.value) + 3, y: y + barH - 0.5 }, `${bar.label} ${fmtPct(bar.value, 0)}`));
      y += barH + gap;
    }
    y += 2;
  }
  svg.append(s("line", { class: "axis-line", x1: X(0), y1: t, x2: X(0), y2: t + ph }),
    s("text", { class: "axis-label", x: l + pw / 2, y: H - 6, "text-anchor": "middle" }, "Correct classification rate (test set)"));
  return svg;
}

function chartFigure(caption, svg, extraClass) {
  return h("figure", { class: `chart-card${extraClass ? ` ${extraClass}` : ""}` }, h("figcaption", {}, caption), svg);
}

/* ------------------------------------------------------------------ comparison of designs */

async function renderComparison(caseId) {
  const members = state.classifiers.filter((c) => c.case === caseId)
    .sort((p, q) => String(p.created_at).localeCompare(String(q.created_at)) || String(p.id).localeCompare(String(q.id)));
  if (!state.seenCases.has(caseId)) {
    state.seenCases.add(caseId);
    members.slice(0, Math.max(0, members.length - MAX_DEFAULT_COMPARED)).forEach((c) => state.excluded.add(c.id));
  }
  if (state.selected) state.excluded.delete(state.selected);
  const caseView = state.caseById.get(caseId);
  $("compare-heading").textContent = `Compare designs · ${caseView ? caseView.title : caseId}`;
  show($("compare-empty"), members.length === 0);
  show($("compare-body"), members.length > 0);
  if (members.length === 0) return;

  let details;
  try {
    details = await Promise.all(members.map((m) => classifierDetail(m.id)));
  } catch (err) {
    showError($("global-error"), err, "Cannot load the classifiers to compare");
    return;
  }
  const entries = details.map((d, i) => ({
    c: d, label: `D${i + 1}`, colour: PALETTE[i % PALETTE.length],
    dash: DASHES[Math.floor(i / PALETTE.length) % DASHES.length], selected: d.id === state.selected,
  }));
  const drawn = entries.filter((e) => !state.excluded.has(e.c.id));
  const reference = entries.find((e) => e.selected) || entries[entries.length - 1];
  const faults = reference.c.assessment.roc.map((r) => r.fault);
  const name = (id) => {
    const k = (reference.c.classes || []).find((x) => x.id === id);
    return k ? k.name : scenarioName(caseId, id);
  };

  const charts = $("compare-charts");
  charts.replaceChildren();
  charts.style.setProperty("--faults", String(Math.max(1, faults.length)));
  charts.classList.toggle("many", faults.length > 4);
  const drawnText = drawn.map((e) => e.label).join(", ") || "none";
  charts.append(chartFigure("Accuracy per design", barChart({
    title: "Accuracy per design",
    desc: `Accuracy on the independent test set of ${drawnText}: ${drawn.map((e) => `${e.label} ${fmtPct(e.c.assessment.accuracy)}`).join("; ")}.`,
    rows: drawn.map((e) => ({ key: e.c.id, label: e.label, value: e.c.assessment.accuracy, colour: e.colour, selected: e.selected })),
  }), "accuracy-card"));
  const key = h("ul", { class: "design-key", "aria-label": "Designs drawn" }, drawn.map((e) => h("li", { class: e.selected ? "selected" : null },
    h("span", { class: "swatch", "aria-hidden": "true", "data-colour": e.colour }), h("strong", {}, e.label), " ",
    designLines(caseId, e.c.design).join(", "), e.selected ? " (selected)" : "")));
  charts.lastElementChild.append(key);
  for (const sw of key.querySelectorAll(".swatch[data-colour]")) sw.style.backgroundColor = sw.dataset.colour;
  const classes = reference.c.assessment.classes;
  charts.append(chartFigure("Correct classification rate per scenario", groupedBarChart({
    title: "Correct classification rate per scenario and design",
    desc: classes.map((k, j) => `${name(k)}: ${drawn.map((e) => `${e.label} ${fmtPct(e.c.assessment.ccr[e.c.assessment.classes.indexOf(k)] ?? NaN)}`).join(", ")}`).join("; "),
    groups: classes.map((k) => ({
      label: name(k),
      bars: drawn.map((e) => {
        const idx = e.c.assessment.classes.indexOf(k);
        return { key: e.c.id, label: e.label, value: idx >= 0 ? e.c.assessment.ccr[idx] : 0, colour: e.colour, selected: e.selected };
      }),
    })),
  }), "ccr-class-card"));

  const curve = (e, fault) => e.c.assessment.roc.find((r) => r.fault === fault);
  faults.forEach((fault, fi) => {
    const withCurve = drawn.map((e) => ({ e, r: curve(e, fault) })).filter((x) => x.r);
    const roc = lineChart({
      title: `ROC for ${name(fault)}`,
      desc: `True positive rate against false positive rate for ${name(fault)}; areas under the curves: ${withCurve.map(({ e, r }) => `${e.label} ${fmtAuc(r.auc)}`).join("; ")}.`,
      xLabel: "FPR: faulty runs declared healthy", yLabel: "TPR: healthy runs declared healthy", diagonal: true, valueName: "AUC",
      series: withCurve.map(({ e, r }) => ({ key: e.c.id, label: e.label, colour: e.colour, dash: e.dash, selected: e.selected, value: r.auc, points: r.points.map((p) => [p.fpr, p.tpr]) })),
    });
    const ccr = lineChart({
      title: `CCR against the false-alarm rate for ${name(fault)}`,
      desc: `Correct classification rate of ${name(fault)} against the false-alarm rate; areas: ${withCurve.map(({ e, r }) => `${e.label} ${fmtAuc(r.auc_ccr)}`).join("; ")}.`,
      xLabel: "False alarms: healthy runs declared faulty", yLabel: `CCR: ${fault} runs isolated`, diagonal: false, valueName: "AUC (CCR)",
      series: withCurve.map(({ e, r }) => ({ key: e.c.id, label: e.label, colour: e.colour, dash: e.dash, selected: e.selected, value: r.auc_ccr, points: r.points.map((p) => [p.false_alarm, p.ccr]) })),
    });
    const rocFig = chartFigure(h("span", {}, "ROC (TPR vs FPR): ", h("strong", {}, name(fault))), roc, "roc-card");
    rocFig.dataset.testid = "roc-chart";
    rocFig.dataset.fault = fault;
    rocFig.style.gridColumn = String(fi + 2);
    rocFig.style.gridRow = "1";
    const ccrFig = chartFigure(h("span", {}, "CCR vs false-alarm rate: ", h("strong", {}, name(fault))), ccr, "ccr-card");
    ccrFig.dataset.testid = "ccr-chart";
    ccrFig.dataset.fault = fault;
    ccrFig.style.gridColumn = String(fi + 2);
    ccrFig.style.gridRow = "2";
    charts.append(rocFig, ccrFig);
  });

  renderCompareTable(caseId, entries, faults, name);
}

function renderCompareTable(caseId, entries, faults, name) {
  const table = $("compare-table");
  table.tHead.replaceChildren(h("tr", {},
    h("th", { scope: "col" }, "Draw"),
    h("th", { scope: "col" }, "Design"),
    h("th", { scope: "col" }, "Classifier"),
    h("th", { scope: "col" }, "Test design"),
    h("th", { scope: "col", class: "num" }, "Accuracy"),
    h("th", { scope: "col", class: "num" }, "k"),
    h("th", { scope: "col", class: "num" }, "N′"),
    h("th", { scope: "col", class: "num" }, "Runs"),
    faults.map((f) => h("th", { scope: "col", class: "num", title: `areas under the ROC and CCR curves of ${name(f)}` }, `AUC / AUC (CCR)`, h("br"), h("span", { class: "sub" }, f))),
    h("th", { scope: "col" }, "Trained")));
  table.tBodies[0].replaceChildren(...[...entries].reverse().map((e) => {
    const c = e.c;
    const box = h("input", {
      type: "checkbox", id: `cmp-${c.id}`, checked: !state.excluded.has(c.id), disabled: e.selected,
      "aria-label": `Draw ${e.label} (classifier ${shortId(c.id)})${e.selected ? ", the selected classifier" : ""}`,
    });
    box.addEventListener("change", () => {
      if (box.checked) state.excluded.delete(c.id); else state.excluded.add(c.id);
      renderComparison(caseId);
    });
    return h("tr", { class: e.selected ? "selected" : null },
      h("td", {}, box),
      h("td", {}, h("span", { class: "swatch", "aria-hidden": "true", "data-colour": e.colour }), h("label", { for: `cmp-${c.id}` }, e.label)),
      h("td", {}, h("a", { href: `#classifier=${c.id}`, "aria-current": e.selected ? "true" : null }, h("code", {}, shortId(c.id)))),
      h("td", {}, designList(caseId, c.design)),
      h("td", { class: "num" }, fmtPct(c.assessment.accuracy)),
      h("td", { class: "num" }, String(c.assessment.k)),
      h("td", { class: "num" }, String(c.components)),
      h("td", { class: "num" }, fmtInt(c.runs_per_scenario)),
      faults.map((f) => {
        const r = c.assessment.roc.find((x) => x.fault === f);
        return h("td", { class: "num" }, r ? `${fmtAuc(r.auc)} / ${fmtAuc(r.auc_ccr)}` : "–");
      }),
      h("td", {}, fmtWhen(c.created_at)));
  }));
  // swatch colours through the CSSOM (the page's policy forbids inline style attributes)
  for (const sw of table.querySelectorAll(".swatch[data-colour]")) sw.style.backgroundColor = sw.dataset.colour;
  const selectedEntry = entries.find((e) => e.selected);
  const dashed = entries.some((e) => e.dash);
  table.caption.textContent = `The ${entries.length} design${entries.length === 1 ? "" : "s"} of the case, newest first` +
    `${selectedEntry ? ` (${selectedEntry.label} is the selected classifier)` : ""}. Tick the ones to draw.` +
    `${dashed ? " Designs past the seventh are dashed." : ""}`;
}

/* ------------------------------------------------------------------ cases */

function renderCases() {
  const box = $("cases");
  box.replaceChildren();
  for (const c of state.cases) {
    const test = c.test.kind === "dynamic"
      ? `Dynamic test: the inputs switch from the nominal to the design at t = ${fmtNum(c.test.switch_time_s)} s; ` +
        `${c.test.samples} samples of each output${c.test.sample_times_s.length ? ` from ${fmtNum(c.test.sample_times_s[0])} to ${fmtNum(c.test.sample_times_s[c.test.sample_times_s.length - 1])} s` : ""}.`
      : `Steady-state test: ${c.test.samples} repeated samples of each output at the steady state.`;
    const active = c.active_classifier_id
      ? h("a", { href: `#classifier=${c.active_classifier_id}` }, h("code", {}, shortId(c.active_classifier_id)))
      : "none yet";
    const source = c.source === "user"
      ? h("span", { class: "badge user", title: `defined as data (definition ${String(c.definition_hash || "").slice(0, 12)})` }, "user-defined")
      : h("span", { class: "badge builtin" }, "built-in");
    const report = c.source === "user" ? reportDetails(c) : null;
    box.append(h("article", { class: "case card", "data-case": c.id, "data-source": c.source || "builtin" },
      h("h3", {}, c.title, " ", h("code", { class: "case-id" }, c.id), " ", source),
      h("p", {}, test, " Active classifier: ", active, "."),
      report,
      h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
        h("caption", {}, "Design inputs"),
        h("thead", {}, h("tr", {}, ["Input", "What", "Lower", "Upper", "Nominal"].map((t, i) => h("th", { scope: "col", class: i > 1 ? "num" : null }, t)))),
        h("tbody", {}, c.inputs.map((i) => h("tr", {},
          h("th", { scope: "row" }, i.name), h("td", {}, i.description),
          h("td", { class: "num" }, fmtQty(i.lower, i.unit)), h("td", { class: "num" }, fmtQty(i.upper, i.unit)),
          h("td", { class: "num" }, fmtQty(i.nominal, i.unit))))))),
      h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
        h("caption", {}, "Scenarios (the classes of a diagnosis)"),
        h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Id"), h("th", { scope: "col" }, "Name"))),
        h("tbody", {}, c.scenarios.map((sc) => h("tr", {}, h("th", { scope: "row" }, h("code", {}, sc.id)),
          h("td", {}, sc.name, sc.fault_free && !/fault.free/i.test(sc.name) ? " (fault-free)" : "")))))),
      h("details", {}, h("summary", {}, "Outputs, parameters ξ and criteria"),
        h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
          h("caption", {}, "Measured outputs"),
          h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Output"), h("th", { scope: "col" }, "What"), h("th", { scope: "col", class: "num" }, "Noise σ"))),
          h("tbody", {}, c.outputs.map((o) => h("tr", {}, h("th", { scope: "row" }, o.name), h("td", {}, o.description),
            h("td", { class: "num" }, fmtQty(o.noise_sd, o.unit))))))),
        h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
          h("caption", {}, "Parameters ξ"),
          h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "ξ"), h("th", { scope: "col" }, "Role"), h("th", { scope: "col" }, "What"), h("th", { scope: "col", class: "num" }, "Anticipated ξ̃"))),
          h("tbody", {}, c.xi.map((x) => h("tr", {}, h("th", { scope: "row" }, x.name), h("td", {}, x.role), h("td", {}, x.description),
            h("td", { class: "num" }, fmtQty(x.anticipated, x.unit))))))),
        h("ul", { class: "criteria" }, c.criteria.map((k) => h("li", {}, h("code", {}, k.id), `: ${k.description}`))))));
  }
}

/** The model report of a user case, read with the cases. */
function reportDetails(c) {
  const r = state.reports && state.reports.get(c.id);
  const body = r instanceof Error
    ? [h("p", { class: "error" }, `Cannot read the report: ${r.message}`)]
    : renderReport(r);
  return h("details", { class: "report-box" }, h("summary", {}, "Model report: what the nominal test can tell apart"),
    h("div", { class: "report", "data-testid": "model-report", "data-case": c.id }, body));
}

function directionItem(d) {
  return h("li", {}, d.description,
    h("span", { class: "hint" }, ` (${d.weights.map((w) => `${w.name} ${fmtNum(w.weight, 2)}`).join(", ")}; relative eigenvalue ${fmtNum(d.relative_eigenvalue, 2)})`));
}

/** Rank, eigenvalues, confounded directions, correlated pairs and warnings of a model report. */
function renderReport(r) {
  if (!r) return [h("p", {}, "No report.")];
  const parts = [];
  const rows = r.information.map((i) => h("tr", {},
    h("th", { scope: "row" }, !i.prior ? "data only" : i.prior_kind === "uncertain" ? "with the uncertain parameters' prior" : "with every element's prior"),
    h("td", { class: "num", "data-testid": i.prior ? "rank-prior" : "rank-data" }, `${i.rank} of ${i.size}`),
    h("td", {}, i.eigenvalues.map((v) => fmtNum(v)).join(", ")),
    h("td", {}, i.correlated_pairs.length ? i.correlated_pairs.map((p) => `${p.a}–${p.b} ${fmtNum(p.correlation, 4)}`).join("; ") : "none above 0.99")));
  parts.push(h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
    h("caption", {}, `Fisher information at the nominal design (rank threshold ${fmtNum(r.rank_tolerance, 2)} of the largest eigenvalue)`),
    h("thead", {}, h("tr", {}, ["Information", "Rank", "Eigenvalues", "Correlated pairs"].map((t) => h("th", { scope: "col" }, t)))),
    h("tbody", {}, rows))));
  if (r.confounded.length) {
    parts.push(h("p", {}, "What the test cannot tell apart:"), h("ul", { class: "confounded" }, r.confounded.map(directionItem)));
  } else if (r.null_space.length) {
    parts.push(h("p", {}, "Directions the test does not see:"), h("ul", { class: "confounded" }, r.null_space.map(directionItem)));
  } else {
    parts.push(h("p", {}, "The test informs every element of ξ."));
  }
  parts.push(h("p", {}, `Sensitivities: forward AD agrees with central differences to ${fmtNum(r.sensitivities.largest_relative_gap, 2)} (largest relative gap, in the column of ${r.sensitivities.worst_element}).`));
  if (r.warnings.length) {
    parts.push(h("p", {}, "Warnings:"), h("ul", { class: "warnings" }, r.warnings.map((w) => h("li", {}, h("code", {}, w.kind), " ", w.message))));
  }
  return parts;
}

/* ------------------------------------------------------------------ forms: shared */

function fillCaseSelects() {
  for (const id of ["train-case", "design-case"]) {
    const select = $(id);
    const previous = select.value;
    select.replaceChildren(...state.cases.map((c) => h("option", { value: c.id }, `${c.title} (${c.id})`)));
    if (state.cases.some((c) => c.id === previous)) select.value = previous;
  }
  if (!$("train-inputs").childElementCount) renderTrainInputs();
  renderCriteria();
}

function fieldError(input, message) {
  const err = $(`${input.id}-error`);
  input.setAttribute("aria-invalid", "true");
  if (err) { err.textContent = message; show(err, true); }
}

function clearFieldErrors(form) {
  for (const i of form.querySelectorAll("[aria-invalid]")) i.removeAttribute("aria-invalid");
  for (const e of form.querySelectorAll(".field-error")) { e.textContent = ""; show(e, false); }
}

/** A whole number from an input, or an error message. Blank gives `undefined` when optional. */
function wholeNumber(input, { min = 0, max = Number.MAX_SAFE_INTEGER, optional = false, what }) {
  const raw = input.value.trim();
  if (raw === "") return optional ? { value: undefined } : { error: `${what} is required.` };
  const v = Number(raw);
  if (!Number.isInteger(v)) return { error: `${what} must be a whole number.` };
  if (v < min || v > max) return { error: `${what} must be between ${fmtInt(min)} and ${fmtInt(max)}.` };
  return { value: v };
}

/** Follows a job until it ends: server-sent events, falling back to polling if the stream fails. */
function followJob(job, onUpdate) {
  return new Promise((resolve) => {
    let done = false;
    const finish = (e) => { if (!done) { done = true; resolve(e); } };
    const poll = async (failures = 0) => {
      if (done) return;
      try {
        const j = await api(job.url);
        onUpdate(j);
        if (TERMINAL.has(j.status)) finish(j); else setTimeout(() => poll(0), 1000);
      } catch (err) {
        if (failures >= 5) finish({ status: "unknown", error: { message: err.message } });
        else setTimeout(() => poll(failures + 1), 2000);
      }
    };
    if (typeof EventSource === "undefined" || !job.events_url) { poll(); return; }
    const events = new EventSource(job.events_url);
    events.onmessage = (m) => {
      let e;
      try { e = JSON.parse(m.data); } catch { return; }
      onUpdate(e);
      if (TERMINAL.has(e.status)) { events.close(); finish(e); }
    };
    events.onerror = () => {
      if (done) return;
      events.close();
      poll();
    };
  });
}

/** The progress UI of a form: bar, percent, status line and cancel button. */
function progressUi(prefix) {
  const box = $(`${prefix}-job`), bar = $(`${prefix}-progress`), pct = $(`${prefix}-percent`);
  const status = $(`${prefix}-job-status`), cancel = $(`${prefix}-cancel`);
  let lastStatus = null;
  return {
    start(job, what) {
      show(box, true);
      bar.value = 0; pct.textContent = "0%";
      cancel.hidden = false; cancel.disabled = false;
      cancel.onclick = async () => {
        cancel.disabled = true;
        try { await api(`${job.url}/cancel`, { method: "POST" }); } catch (err) { showError($(`${prefix}-error`), err, "Cannot cancel"); cancel.disabled = false; }
      };
      lastStatus = null;
      this.what = what;
      this.update(job);
    },
    update(e) {
      const p = Math.round(100 * Math.min(1, Math.max(0, e.progress || 0)));
      bar.value = p;
      pct.textContent = `${p}%`;
      box.dataset.status = e.status;
      if (e.status !== lastStatus) {
        lastStatus = e.status;
        status.replaceChildren(`${this.what}: ${e.status}`);
      }
      if (TERMINAL.has(e.status)) cancel.hidden = true;
    },
    finish(...content) { status.replaceChildren(...content); cancel.hidden = true; },
  };
}

/* ------------------------------------------------------------------ training form */

let trainingSeq = 0;

function renderTrainInputs(values) {
  const c = state.caseById.get($("train-case").value);
  const box = $("train-inputs");
  box.replaceChildren();
  if (!c) return;
  c.inputs.forEach((i, n) => {
    const id = `train-in-${n}`;
    const unit = fmtUnit(i.unit);
    const value = values && Number.isFinite(values[i.name]) ? values[i.name] : i.nominal;
    box.append(h("div", { class: "field" },
      h("label", { for: id }, h("span", { class: "input-name" }, i.name), unit ? ` [${unit}]` : "", h("span", { class: "input-desc" }, ` ${i.description}`)),
      h("input", {
        id, type: "number", step: "any", min: inputValue(i.lower), max: inputValue(i.upper), value: inputValue(value),
        required: true, "data-input": i.name, "aria-describedby": `${id}-hint ${id}-error`,
      }),
      h("small", { id: `${id}-hint`, class: "hint" }, `${fmtQty(i.lower, i.unit)} to ${fmtQty(i.upper, i.unit)}; nominal ${fmtQty(i.nominal, i.unit)}`),
      h("small", { id: `${id}-error`, class: "field-error", hidden: true })));
  });
  const lim = c.training_limits;
  const runs = $("train-runs");
  runs.min = String(lim.min_runs_per_scenario);
  runs.max = String(lim.max_runs_per_scenario);
  const current = Number(runs.value);
  if (!runs.value || !Number.isInteger(current) || current < lim.min_runs_per_scenario || current > lim.max_runs_per_scenario) {
    runs.value = String(lim.default_runs_per_scenario);
  }
  $("train-runs-hint").textContent =
    `${fmtInt(lim.min_runs_per_scenario)} to ${fmtInt(lim.max_runs_per_scenario)} (default ${fmtInt(lim.default_runs_per_scenario)}), ` +
    `in each of the training, validation and test sets of all ${c.scenarios.length} scenarios.`;
}

/** Runs and seed of the training form, or null after marking the bad fields. */
function trainingOptions() {
  const form = $("train-form");
  const c = state.caseById.get($("train-case").value);
  const lim = c ? c.training_limits : { min_runs_per_scenario: 1, max_runs_per_scenario: Number.MAX_SAFE_INTEGER };
  const runs = wholeNumber($("train-runs"), { min: lim.min_runs_per_scenario, max: lim.max_runs_per_scenario, what: "Runs per scenario" });
  const seed = wholeNumber($("train-seed"), { optional: true, what: "The seed" });
  let ok = true;
  if (runs.error) { fieldError($("train-runs"), runs.error); ok = false; }
  if (seed.error) { fieldError($("train-seed"), seed.error); ok = false; }
  if (!ok) { const bad = form.querySelector("[aria-invalid]"); if (bad) bad.focus(); return null; }
  const options = { runs_per_scenario: runs.value };
  if (seed.value !== undefined) options.seed = seed.value;
  if ($("train-activate").checked) options.activate = true;
  return options;
}

function readTrainingForm() {
  const form = $("train-form");
  clearFieldErrors(form);
  const c = state.caseById.get($("train-case").value);
  if (!c) return null;
  const design = {};
  let ok = true;
  for (const input of $("train-inputs").querySelectorAll("input[data-input]")) {
    const spec = c.inputs.find((i) => i.name === input.dataset.input);
    const raw = input.value.trim();
    const v = Number(raw);
    if (raw === "" || !Number.isFinite(v)) { fieldError(input, `${spec.name} must be a number (e.g. 1e-5).`); ok = false; continue; }
    if (v < spec.lower || v > spec.upper) {
      fieldError(input, `${spec.name} must be between ${fmtQty(spec.lower, spec.unit)} and ${fmtQty(spec.upper, spec.unit)}.`);
      ok = false;
      continue;
    }
    design[spec.name] = v;
  }
  const options = ok ? trainingOptions() : (trainingOptions(), null);
  if (!ok || !options) {
    const bad = form.querySelector("[aria-invalid]");
    if (bad) bad.focus();
    return null;
  }
  return { case: c.id, design, ...options };
}

/** Marks the form field a problem names (`design.u1`, `runs_per_scenario`, `seed`, `case`). */
function markServerField(form, field, message) {
  if (!field) return;
  let input = null;
  if (form.id === "train-form") {
    if (field.startsWith("design.")) input = $("train-inputs").querySelector(`input[data-input="${CSS.escape(field.slice(7))}"]`);
    else if (field === "runs_per_scenario") input = $("train-runs");
    else if (field === "seed") input = $("train-seed");
    else if (field === "case") input = $("train-case");
  } else if (form.id === "design-form") {
    if (field === "seed") input = $("design-seed");
    else if (field === "criterion") input = $("design-criterion");
    else if (field === "case") input = $("design-case");
  }
  if (input) { fieldError(input, message); input.focus(); }
}

async function startTraining(body) {
  const seq = ++trainingSeq;
  const errorBox = $("train-error");
  clearError(errorBox);
  const submit = $("train-submit");
  submit.disabled = true;
  let job;
  try {
    job = await api("/trainings", { method: "POST", body });
  } catch (err) {
    showError(errorBox, err, "The training was not started");
    if (err instanceof ApiError) markServerField($("train-form"), err.field, err.detail);
    return;
  } finally {
    submit.disabled = false;
  }
  const ui = progressUi("train");
  ui.start(job, `Training ${shortId(job.id)} (${job.case})`);
  refreshJobs();
  const end = await followJob(job, (e) => { if (seq === trainingSeq) ui.update(e); });
  refreshJobs();
  if (seq !== trainingSeq) return; // a newer training took over the form
  if (end.status === "succeeded") {
    let record;
    try { record = await api(job.url); } catch (err) { showError(errorBox, err, "The training finished but its result could not be read"); return; }
    const id = record.result.classifier_id;
    await refreshAfterTraining();
    const summary = state.classifiers.find((x) => x.id === id);
    const role = summary && summary.active
      ? ` It is now the active classifier of ${job.case}.`
      : ` The active classifier of ${job.case} is unchanged (“Make active” in the list chooses this one).`;
    ui.finish(`Training ${shortId(job.id)} succeeded: classifier `, h("a", { href: `#classifier=${id}` }, h("code", {}, shortId(id))),
      `, accuracy ${fmtPct(record.result.assessment.accuracy)}.${role}`);
    if (hashClassifier() === id) await selectClassifier(id, { focus: true });
    else location.hash = `classifier=${id}`; // the hashchange handler selects and shows it
  } else if (end.status === "failed") {
    ui.finish(`Training ${shortId(job.id)} failed.`);
    showError(errorBox, new ApiError(0, { title: "Training failed", detail: end.error ? `${end.error.message}${end.error.reason ? ` (${end.error.reason})` : ""}` : "no reason given" }));
  } else if (end.status === "cancelled") {
    ui.finish(`Training ${shortId(job.id)} was cancelled.`);
  } else {
    ui.finish(`Lost track of training ${shortId(job.id)}; see the recent jobs.`);
  }
}

async function refreshAfterTraining() {
  try {
    await Promise.all([loadClassifiers(), loadCases()]);
    const selected = state.selected && state.details.get(state.selected);
    if (selected) await renderComparison(selected.case);
  } catch (err) {
    showError($("global-error"), err, "Cannot refresh the classifiers");
  }
}

/* ------------------------------------------------------------------ design form */

let designSeq = 0;

function criterionLabel(k) {
  const head = k.description.split(":")[0];
  return head.length < 60 ? head : k.id;
}

function renderCriteria() {
  const c = state.caseById.get($("design-case").value);
  const select = $("design-criterion");
  const previous = select.value;
  select.replaceChildren(...(c ? c.criteria : []).map((k) => h("option", { value: k.id }, `${criterionLabel(k)} [${k.id}]`)));
  const ids = c ? c.criteria.map((k) => k.id) : [];
  select.value = ids.includes(previous) ? previous : ids.includes("ds") ? "ds" : ids[0] || "";
  describeCriterion();
}

function describeCriterion() {
  const c = state.caseById.get($("design-case").value);
  const k = c && c.criteria.find((x) => x.id === $("design-criterion").value);
  $("design-criterion-hint").textContent = k ? k.description : "";
}

async function startDesign(event) {
  event.preventDefault();
  const form = $("design-form");
  clearFieldErrors(form);
  const errorBox = $("design-error");
  clearError(errorBox);
  const seed = wholeNumber($("design-seed"), { optional: true, what: "The seed" });
  if (seed.error) { fieldError($("design-seed"), seed.error); $("design-seed").focus(); return; }
  const body = {
    case: $("design-case").value, criterion: $("design-criterion").value,
    constraint: $("design-constraint").value, prior: $("design-prior").value,
  };
  if (seed.value !== undefined) body.seed = seed.value;
  const seq = ++designSeq;
  const submit = $("design-submit");
  submit.disabled = true;
  let job;
  try {
    job = await api("/designs", { method: "POST", body });
  } catch (err) {
    showError(errorBox, err, "The design was not started");
    if (err instanceof ApiError) markServerField(form, err.field, err.detail);
    return;
  } finally {
    submit.disabled = false;
  }
  show($("design-result"), false);
  const ui = progressUi("design");
  ui.start(job, `Design ${shortId(job.id)} (${job.case}, ${body.criterion})`);
  refreshJobs();
  const end = await followJob(job, (e) => { if (seq === designSeq) ui.update(e); });
  refreshJobs();
  if (seq !== designSeq) return;
  if (end.status === "succeeded") {
    let record;
    try { record = await api(job.url); } catch (err) { showError(errorBox, err, "The design finished but its result could not be read"); return; }
    ui.finish(`Design ${shortId(job.id)} succeeded.`);
    renderDesignResult(record);
  } else if (end.status === "failed") {
    ui.finish(`Design ${shortId(job.id)} failed.`);
    showError(errorBox, new ApiError(0, { title: "Design failed", detail: end.error ? end.error.message : "no reason given" }));
  } else if (end.status === "cancelled") {
    ui.finish(`Design ${shortId(job.id)} was cancelled.`);
  } else {
    ui.finish(`Lost track of design ${shortId(job.id)}; see the recent jobs.`);
  }
}

function criterionValueText(v) {
  if (!v) return "–";
  if (v.status === "finite") return fmtNum(v.value, 4);
  return `singular (rank ${v.rank} of ${v.size}): ${v.reason}`;
}

function renderDesignResult(record) {
  const r = record.result;
  const box = $("design-result");
  const caseView = state.caseById.get(record.case);
  const k = caseView && caseView.criteria.find((x) => x.id === r.criterion);
  const margins = h("details", {}, h("summary", {}, `State-bound margins (${r.feasible ? "all satisfied" : "some violated"})`),
    h("div", { class: "table-scroll" }, h("table", { class: "data compact" },
      h("thead", {}, h("tr", {}, ["State", "Bound", "Limit", "Worst", "Margin", "OK"].map((t, i) => h("th", { scope: "col", class: i > 1 && i < 5 ? "num" : null }, t)))),
      h("tbody", {}, r.margins.map((m) => {
        const st = caseView && caseView.states.find((x) => x.name === m.state);
        const unit = st ? st.unit : "";
        return h("tr", { class: m.satisfied ? null : "violated" }, h("th", { scope: "row" }, m.state), h("td", {}, m.side + (m.strict ? " (strict)" : "")),
          h("td", { class: "num" }, fmtQty(m.limit, unit)), h("td", { class: "num" }, fmtQty(m.worst, unit)),
          h("td", { class: "num" }, fmtQty(m.margin, unit)), h("td", {}, m.satisfied ? "yes" : "no"));
      })))));
  const train = h("button", { type: "button", "data-testid": "train-at-design" }, "Train at this design");
  train.addEventListener("click", () => trainAtDesign(record));
  box.replaceChildren(
    h("h4", {}, `Optimal design for ${record.case} (${k ? criterionLabel(k) : r.criterion})`),
    h("dl", { class: "meta" },
      h("dt", {}, "Design"), h("dd", {}, designList(record.case, r.design), staircaseChart(record.case, r.profiles)),
      h("dt", {}, "Criterion value"), h("dd", {}, criterionValueText(r.value)),
      h("dt", {}, "Feasible"), h("dd", {}, r.feasible ? "yes" : "no", ` (bounds ${r.constraint})`),
      h("dt", {}, "Prior used"), h("dd", {}, r.prior === "uncertain" ? "uncertain parameters only" : r.prior === "all" ? "every element of ξ" : "none"),
      h("dt", {}, "Information rank"), h("dd", {}, `${r.information.rank} of ${r.information.size} (data alone: ${r.information.data_rank})`),
      h("dt", {}, "Evaluations"), h("dd", {}, fmtInt(r.evaluations))),
    margins,
    h("p", { class: "actions" }, train, " ", h("small", { class: "hint" }, "uses the runs per scenario and seed of the training form")));
  show(box, true);
}

/** Starts a training at a succeeded design job (by `design_id`), showing it in the training form. */
function trainAtDesign(record) {
  const select = $("train-case");
  if (select.value !== record.case) select.value = record.case;
  renderTrainInputs(record.result.design);
  clearFieldErrors($("train-form"));
  const options = trainingOptions();
  $("train-form").scrollIntoView({ block: "start" });
  if (!options) return;
  startTraining({ case: record.case, design_id: record.id, ...options });
}

/* ------------------------------------------------------------------ recent jobs */

async function refreshJobs() {
  clearTimeout(state.jobsTimer);
  let trainings, designs;
  try {
    [trainings, designs] = await Promise.all([api("/trainings"), api("/designs")]);
  } catch (err) {
    const body = $("jobs").tBodies[0];
    body.replaceChildren(h("tr", {}, h("td", { colspan: 6 }, errorContent(err, "Cannot list the jobs"))));
    clearTimeout(state.jobsTimer);
    state.jobsTimer = setTimeout(refreshJobs, 30000);
    return;
  }
  const before = new Map(state.jobs.map((j) => [j.id, j.status]));
  const firstLoad = !state.jobsLoaded;
  state.jobsLoaded = true;
  const all = [...trainings.items.map((j) => ({ ...j, kind: "training" })), ...designs.items.map((j) => ({ ...j, kind: "design" }))]
    .sort((p, q) => String(q.created_at).localeCompare(String(p.created_at)));
  state.jobs = all;
  renderJobs(all.slice(0, 12));
  // a training that finished since the last look (started here, by curl or in another tab): list its classifier
  const newlyDone = !firstLoad && all.some((j) => j.kind === "training" && j.status === "succeeded" && before.get(j.id) !== "succeeded");
  if (newlyDone) await refreshAfterTraining();
  // poll fast while jobs run, slowly otherwise (to notice jobs submitted elsewhere)
  const busy = all.some((j) => !TERMINAL.has(j.status));
  const delay = busy ? 1500 : document.visibilityState === "hidden" ? 60000 : 10000;
  clearTimeout(state.jobsTimer);
  state.jobsTimer = setTimeout(refreshJobs, delay);
}

function renderJobs(jobs) {
  const body = $("jobs").tBodies[0];
  body.replaceChildren();
  if (jobs.length === 0) {
    body.append(h("tr", {}, h("td", { colspan: 6, class: "placeholder" }, "No jobs yet.")));
    return;
  }
  for (const j of jobs) {
    let outcome = "";
    if (j.status === "succeeded" && j.kind === "training" && j.result) {
      outcome = [h("a", { href: `#classifier=${j.result.classifier_id}` }, h("code", {}, shortId(j.result.classifier_id))),
        ` accuracy ${fmtPct(j.result.assessment.accuracy)}`];
    } else if (j.status === "succeeded" && j.kind === "design" && j.result) {
      outcome = designLines(j.case, j.result.design).join(", ");
    } else if (j.error) {
      outcome = h("span", { class: "error-text" }, j.error.message);
    }
    const what = j.kind === "design" ? `design (${j.settings.criterion})` : `training (${fmtInt(j.settings.runs_per_scenario)} runs)`;
    const statusText = TERMINAL.has(j.status) ? j.status : `${j.status} ${Math.round(100 * j.progress)}%`;
    const actions = [];
    if (!TERMINAL.has(j.status)) {
      const b = h("button", { type: "button", class: "secondary small" }, "Cancel");
      b.addEventListener("click", async () => {
        b.disabled = true;
        try { await api(`${j.url}/cancel`, { method: "POST" }); } catch (err) { showError($("global-error"), err, "Cannot cancel"); }
        refreshJobs();
      });
      actions.push(b);
    }
    if (j.kind === "design" && j.status === "succeeded" && j.result) {
      const b = h("button", { type: "button", class: "secondary small" }, "Train at this design");
      b.addEventListener("click", () => trainAtDesign(j));
      actions.push(b);
    }
    body.append(h("tr", { "data-job-id": j.id },
      h("td", {}, what), h("td", {}, j.case), h("td", {}, h("span", { class: `badge ${j.status}` }, statusText)),
      h("td", {}, fmtWhen(j.created_at)), h("td", {}, outcome), h("td", {}, actions)));
  }
}

/* ------------------------------------------------------------------ start */

function wireForms() {
  $("train-case").addEventListener("change", () => { renderTrainInputs(); clearFieldErrors($("train-form")); });
  $("train-nominal").addEventListener("click", () => { renderTrainInputs(); clearFieldErrors($("train-form")); });
  $("train-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const body = readTrainingForm();
    if (body) startTraining(body);
  });
  for (const form of [$("train-form"), $("design-form")]) {
    form.addEventListener("input", (event) => {
      const t = event.target;
      if (t.hasAttribute && t.hasAttribute("aria-invalid")) {
        t.removeAttribute("aria-invalid");
        const err = $(`${t.id}-error`);
        if (err) { err.textContent = ""; show(err, false); }
      }
    });
  }
  $("design-case").addEventListener("change", renderCriteria);
  $("design-criterion").addEventListener("change", describeCriterion);
  $("design-form").addEventListener("submit", startDesign);

  $("classifier-filter").addEventListener("change", renderClassifierTable);
  const tokenInput = $("token");
  tokenInput.value = token();
  const keep = () => {
    try { sessionStorage.setItem(TOKEN_KEY, tokenInput.value.trim()); } catch { /* storage disabled */ }
  };
  tokenInput.addEventListener("change", keep);
  $("token-form").addEventListener("submit", (event) => { event.preventDefault(); keep(); refreshJobs(); });
  $("token-clear").addEventListener("click", () => {
    tokenInput.value = "";
    try { sessionStorage.removeItem(TOKEN_KEY); } catch { /* storage disabled */ }
  });
}

async function main() {
  wireForms();
  window.addEventListener("hashchange", () => {
    if (hashClassifier()) route({ focus: true });
  });
  loadHealth();
  try {
    await loadCases();
    await loadClassifiers();
    await route();
    document.body.dataset.state = "ready";
    // for the browser check: the page fits its window (no sideways scrolling)
    document.body.dataset.pageWidth = String(document.documentElement.scrollWidth);
    document.body.dataset.viewportWidth = String(document.documentElement.clientWidth);
  } catch (err) {
    const box = $("global-error");
    showError(box, err, "Cannot load the page's data");
    const retry = h("button", { type: "button", class: "secondary small" }, "Retry");
    retry.addEventListener("click", () => location.reload());
    box.append(" ", retry);
    for (const p of document.querySelectorAll(".placeholder")) p.textContent = "Not loaded (see the error above).";
    document.body.dataset.state = "error";
    return;
  }
  refreshJobs();
  document.addEventListener("visibilitychange", () => { if (document.visibilityState === "visible") refreshJobs(); });
}

document.addEventListener("DOMContentLoaded", main);
