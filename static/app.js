// A minimal page wired to the API: cases, classifiers, a confusion matrix with its numbers,
// ROC curves, and a training form with a live progress bar (server-sent events).
"use strict";

const $ = (id) => document.getElementById(id);
const el = (tag, text) => { const e = document.createElement(tag); if (text !== undefined) e.textContent = text; return e; };
const svgEl = (tag, attrs) => {
  const e = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
};

async function api(path, options) {
  const r = await fetch(path, options);
  const body = await r.json();
  if (!r.ok) throw new Error(body.detail || r.statusText);
  return body;
}

let cases = [];

async function loadCases() {
  cases = (await api("/cases")).items;
  const list = $("cases"); list.replaceChildren();
  const select = $("train-case"); const chosen = select.value; select.replaceChildren();
  for (const c of cases) {
    list.append(el("li", `${c.id}: ${c.title} (${c.scenarios.map((s) => s.id).join(", ")})`));
    const o = el("option", c.id); o.value = c.id; select.append(o);
  }
  if (cases.some((c) => c.id === chosen)) select.value = chosen;
  if ($("train-design").childElementCount === 0 || select.value !== chosen) showDesignInputs();
}

function showDesignInputs() {
  const c = cases.find((c) => c.id === $("train-case").value);
  const box = $("train-design"); box.replaceChildren();
  if (!c) return;
  for (const i of c.inputs) {
    const label = el("label", `${i.name} [${i.unit}] `);
    const input = el("input"); input.type = "number"; input.step = "any";
    input.min = i.lower; input.max = i.upper; input.value = i.nominal; input.name = i.name;
    label.append(input); box.append(label);
  }
}

async function loadClassifiers() {
  const items = (await api("/classifiers")).items;
  const body = document.querySelector("#classifiers tbody"); body.replaceChildren();
  for (const c of items) {
    const tr = el("tr");
    const design = Object.entries(c.design).map(([k, v]) => `${k}=${v.toExponential(3)}`).join(", ");
    for (const t of [c.id.slice(0, 8), c.case, design, c.accuracy.toFixed(3), c.active ? "yes" : ""]) tr.append(el("td", t));
    tr.addEventListener("click", () => showClassifier(c.id));
    body.append(tr);
  }
  return items;
}

async function showClassifier(id) {
  const c = await api(`/classifiers/${id}`);
  $("detail").hidden = false;
  $("detail-id").textContent = `${c.id} (${c.case}, accuracy ${c.assessment.accuracy.toFixed(3)})`;
  const a = c.assessment;
  const table = $("confusion-matrix"); table.replaceChildren();
  const head = el("tr"); head.append(el("th", "predicted \\ actual"));
  for (const k of a.classes) head.append(el("th", k));
  table.append(head);
  a.confusion.forEach((row, i) => {
    const tr = el("tr"); tr.append(el("th", a.classes[i]));
    row.forEach((rate, j) => {
      const td = el("td", `${(100 * rate).toFixed(1)}% (${a.counts[i][j]})`);
      td.dataset.rate = rate;
      const hue = i === j ? 120 : 0;
      td.style.backgroundColor = `hsl(${hue}, 70%, ${100 - 45 * rate}%)`;
      tr.append(td);
    });
    table.append(tr);
  });
  const svg = $("roc"); svg.replaceChildren();
  svg.append(svgEl("rect", { x: 0, y: 0, width: 1, height: 1, fill: "none", stroke: "#999", "stroke-width": 0.005 }));
  svg.append(svgEl("line", { x1: 0, y1: 1, x2: 1, y2: 0, stroke: "#ddd", "stroke-width": 0.005 }));
  const colours = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e"];
  a.roc.forEach((curve, n) => {
    const pts = [...curve.points].sort((p, q) => p.fpr - q.fpr || p.tpr - q.tpr)
      .map((p) => `${p.fpr},${1 - p.tpr}`).join(" ");
    svg.append(svgEl("polyline", { points: pts, fill: "none", stroke: colours[n % colours.length], "stroke-width": 0.01 }));
    const label = svgEl("text", { x: 0.55, y: 0.7 + 0.08 * n, "font-size": 0.06, fill: colours[n % colours.length] });
    label.textContent = `${curve.fault} AUC ${curve.auc.toFixed(3)}`;
    svg.append(label);
  });
}

async function train(event) {
  event.preventDefault();
  const design = {};
  for (const input of $("train-design").querySelectorAll("input")) design[input.name] = Number(input.value);
  const status = $("train-status"); const bar = $("train-progress");
  try {
    const job = await api("/trainings", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ case: $("train-case").value, design, runs_per_scenario: Number($("train-runs").value) }),
    });
    bar.hidden = false; bar.value = 0; status.textContent = `training ${job.id}: queued`;
    const events = new EventSource(job.events_url);
    events.onmessage = async (m) => {
      const e = JSON.parse(m.data);
      bar.value = e.progress; status.textContent = `training ${e.id}: ${e.status}`;
      if (["succeeded", "failed", "cancelled"].includes(e.status)) {
        events.close();
        if (e.error) status.textContent += `: ${e.error.message}`;
        await loadClassifiers(); await loadCases();
        if (e.status === "succeeded") {
          const done = await api(job.url);
          await showClassifier(done.result.classifier_id);
        }
      }
    };
  } catch (err) {
    status.textContent = `error: ${err.message}`;
  }
}

document.addEventListener("DOMContentLoaded", async () => {
  $("train-case").addEventListener("change", showDesignInputs);
  $("train-form").addEventListener("submit", train);
  try {
    await loadCases();
    const items = await loadClassifiers();
    if (items.length > 0) await showClassifier(items[0].id);
  } catch (err) {
    $("train-status").textContent = `error: ${err.message}`;
  }
});
