// The research dashboard: label counts, executions, jobs (start / live progress / cancel / rerun),
// evaluation results (chart with intervals, learning curve, paper table), models, exports.

import { ApiError, authUrl, el, fmtTime, get, getAll, pct, post, say, setupIdentity } from "./api.js";
import { learningCurve, successChart } from "./charts.js";
import { refreshAgreement, refreshThroughput } from "./labeller_tables.js";

const ACTIVE = new Set(["queued", "running"]);
const STATUSES = ["complete", "in_progress", "failed", "abandoned"];
let kinds = [];
let lastJobStatus = new Map();
let models = [];
let tasksSeen = new Set();
let serverTasks = []; // GET /api/tasks: the job form's task choices

// ---------------------------------------------------------------- labels and executions

async function refreshLabels() {
  const executions = await getAll("/api/executions");
  const groups = new Map();
  for (const e of executions) {
    tasksSeen.add(e.task);
    const key = `${e.task}\u0000${e.labeler ?? "(oracle)"}`;
    const g = groups.get(key) ?? { task: e.task, labeler: e.labeler ?? `(${e.source})`, actions: 0, complete: 0, in_progress: 0, failed: 0, abandoned: 0 };
    g.actions += e.n_committed;
    if (STATUSES.includes(e.status)) g[e.status] += 1;
    groups.set(key, g);
  }
  const rows = [...groups.values()].sort((a, b) => a.task.localeCompare(b.task) || a.labeler.localeCompare(b.labeler));
  const body = document.querySelector("#labels-table tbody");
  const total = rows.reduce((t, g) => { for (const k of ["actions", ...STATUSES]) t[k] += g[k]; return t; }, { actions: 0, complete: 0, in_progress: 0, failed: 0, abandoned: 0 });
  body.replaceChildren(
    ...rows.map((g) => el("tr", { dataset: { task: g.task, labeler: g.labeler } },
      el("td", {}, g.task), el("td", {}, g.labeler), el("td", { class: "num" }, g.actions),
      ...STATUSES.map((s) => el("td", { class: `num ${s}` }, g[s])))),
    rows.length
      ? el("tr", { class: "total" }, el("th", { scope: "row", colspan: 2 }, "all"), el("td", { class: "num" }, total.actions), ...STATUSES.map((s) => el("td", { class: "num" }, total[s])))
      : el("tr", {}, el("td", { colspan: 7, class: "empty" }, "No labels yet: start labelling on the Label page.")),
  );
  const recent = executions.slice(0, 15);
  document.querySelector("#executions-table tbody").replaceChildren(
    ...recent.map((e) => el("tr", {},
      el("td", { class: "num" }, e.id), el("td", {}, e.task), el("td", {}, e.labeler ?? e.source),
      el("td", {}, el("span", { class: `badge ${e.status}` }, e.status.replace("_", " "))),
      el("td", { class: "num" }, `${e.n_committed}/${e.step_limit}`),
      el("td", {}, fmtTime(e.updated_at)),
      el("td", {}, el("a", { href: `/label?execution=${e.id}` }, e.status === "in_progress" ? "resume" : "open")))),
  );
  if (!recent.length) document.querySelector("#executions-table tbody").append(el("tr", {}, el("td", { colspan: 7, class: "empty" }, "No executions yet.")));
  refreshExportTasks();
  await refreshReviewCounts();
  await Promise.all([refreshThroughput(), refreshAgreement()]);
}

async function refreshReviewCounts() {
  // Accepted / rejected / unreviewed committed steps per task (GET /api/reviews/counts).
  const counts = await get("/api/reviews/counts");
  const cols = ["accepted", "rejected", "unreviewed"];
  document.querySelector("#reviews-table tbody").replaceChildren(...(counts.length
    ? counts.map((c) => el("tr", { dataset: { task: c.task } }, el("td", {}, c.task),
      ...cols.map((k) => el("td", { class: "num", dataset: { count: k } }, c[k]))))
    : [el("tr", {}, el("td", { colspan: 4, class: "empty" }, "No committed steps yet."))]));
}

// ---------------------------------------------------------------- jobs

function resolve(schema, root) {
  if (schema && schema.$ref) {
    const name = schema.$ref.split("/").pop();
    return { ...root.$defs?.[name], ...schema, $ref: undefined };
  }
  if (schema && schema.anyOf) {
    const concrete = schema.anyOf.filter((s) => s.type !== "null");
    if (concrete.length === 1) return { ...resolve(concrete[0], root), ...schema, anyOf: undefined, nullable: true };
  }
  if (schema && schema.allOf && schema.allOf.length === 1) return { ...resolve(schema.allOf[0], root), ...schema, allOf: undefined };
  return schema;
}

function paramField(name, raw, root, required) {
  const s = resolve(raw, root);
  const id = `param-${name}`;
  const title = s.title || name;
  const def = s.default;
  const help = s.description ? el("span", { class: "hint" }, s.description) : null;
  let input;
  const enumValues = s.enum ?? (s.const !== undefined ? [s.const] : null);
  if (name === "task" && s.type === "string" && !enumValues && serverTasks.length) {
    // The server's tasks (GET /api/tasks), those with a loaded library first.
    const tasks = [...serverTasks].sort((a, b) => Number(!a.library) - Number(!b.library));
    input = el("select", { id, name }, ...tasks.map((t) => el("option", { value: t.name, title: t.library_error ?? t.library },
      t.library ? t.name : `${t.name} (no library loaded)`)));
    input.dataset.kind = "string";
  } else if (enumValues) {
    input = el("select", { id, name },
      ...(s.nullable || (!required && def === undefined) ? [el("option", { value: "" }, "—")] : []),
      ...enumValues.map((v) => el("option", { value: JSON.stringify(v), selected: v === def }, String(v))));
    input.dataset.kind = "json";
  } else if (s.type === "boolean") {
    input = el("input", { id, name, type: "checkbox", checked: def === true });
    input.dataset.kind = "boolean";
  } else if (s.type === "integer" || s.type === "number") {
    input = el("input", { id, name, type: "number", step: s.type === "integer" ? "1" : "any", value: def ?? "", min: s.minimum ?? s.exclusiveMinimum, max: s.maximum ?? s.exclusiveMaximum, placeholder: s.nullable ? "none" : "" });
    input.dataset.kind = s.type;
    if (name.endsWith("model_id") && models.length) {
      input.setAttribute("list", `${id}-models`);
      input = el("span", {}, input, el("datalist", { id: `${id}-models` }, ...models.map((m) => el("option", { value: m.id }, `${m.task} #${m.id}`))));
    }
  } else if (s.type === "string") {
    input = el("input", { id, name, type: "text", value: def ?? "" });
    input.dataset.kind = "string";
  } else {
    input = el("input", { id, name, type: "text", value: def === undefined ? "" : JSON.stringify(def), placeholder: "JSON" });
    input.dataset.kind = "json";
  }
  const control = input.querySelector ? (input.matches("input,select") ? input : input.querySelector("input")) : input;
  if (required) control.required = true;
  control.dataset.param = name;
  return el("div", { class: "param" }, el("label", { for: id }, title, required ? " *" : ""), input, help);
}

function renderParams() {
  const kind = kinds.find((k) => k.name === document.getElementById("job-kind").value);
  const box = document.getElementById("job-params");
  document.getElementById("job-kind-description").textContent = kind?.description ?? "";
  if (!kind) { box.replaceChildren(); return; }
  const schema = kind.params_schema;
  const required = new Set(schema.required ?? []);
  box.replaceChildren(...Object.entries(schema.properties ?? {}).map(([name, prop]) => paramField(name, prop, schema, required.has(name))));
}

function collectParams() {
  const params = {};
  for (const input of document.querySelectorAll("#job-params [data-param]")) {
    const name = input.dataset.param;
    const kind = input.dataset.kind;
    if (kind === "boolean") { params[name] = input.checked; continue; }
    const v = input.value.trim();
    if (v === "") continue; // leave it to the default
    if (kind === "integer") params[name] = parseInt(v, 10);
    else if (kind === "number") params[name] = parseFloat(v);
    else if (kind === "string") params[name] = v;
    else {
      try { params[name] = JSON.parse(v); } catch { throw new Error(`${name}: not valid JSON`); }
    }
  }
  return params;
}

async function loadKinds() {
  kinds = await get("/api/jobs/kinds");
  const select = document.getElementById("job-kind");
  const preferred = ["train", "evaluate", "auto_label"];
  kinds.sort((a, b) => (preferred.indexOf(a.name) + 1 || 99) - (preferred.indexOf(b.name) + 1 || 99) || a.name.localeCompare(b.name));
  select.replaceChildren(...kinds.map((k) => el("option", { value: k.name }, k.name)));
  if (!kinds.length) select.append(el("option", { value: "" }, "no job kinds registered"));
  renderParams();
}

function summarize(obj, max = 90) {
  if (!obj || !Object.keys(obj).length) return "";
  const text = Object.entries(obj).map(([k, v]) => `${k}=${typeof v === "object" ? JSON.stringify(v) : v}`).join(", ");
  return text.length > max ? `${text.slice(0, max - 1)}…` : text;
}

async function jobAction(path, what) {
  try {
    const job = await post(path);
    say(`${what}: job ${job.id} is ${job.status}`);
  } catch (error) {
    say(`${what}: ${error.message}`, "error");
  }
  refreshJobs();
}

let jobsTimer = null;
async function refreshJobs() {
  clearTimeout(jobsTimer);
  let anyActive = false;
  try {
    const page = await get("/api/jobs?limit=30");
    const body = document.querySelector("#jobs-table tbody");
    let finishedOne = false;
    body.replaceChildren(...page.items.map((job) => {
      const active = ACTIVE.has(job.status);
      anyActive ||= active;
      const before = lastJobStatus.get(job.id);
      if (before && ACTIVE.has(before) && !active) finishedOne = true;
      lastJobStatus.set(job.id, job.status);
      const bar = el("progress", { max: 1, value: job.progress, "aria-label": `job ${job.id} progress` });
      return el("tr", { id: `job-${job.id}`, dataset: { status: job.status, kind: job.kind } },
        el("td", { class: "num" }, job.id),
        el("td", {}, job.kind, job.trigger ? el("span", { class: "hint" }, " (auto)") : null),
        el("td", { class: "params-cell", title: JSON.stringify(job.params) }, summarize(job.params)),
        el("td", {}, el("span", { class: `badge ${job.status}` }, job.cancel_requested && active ? "cancelling" : job.status)),
        el("td", { class: "progress-cell" }, bar, el("span", { class: "pct" }, pct(job.progress)), el("div", { class: "hint" }, job.message ?? "")),
        el("td", { class: "result-cell", title: job.error ?? JSON.stringify(job.result ?? {}) }, job.error ? el("span", { class: "error" }, job.error.split("\n")[0]) : summarize(job.result)),
        el("td", {},
          active ? el("button", { type: "button", class: "small", onclick: () => jobAction(`/api/jobs/${job.id}/cancel`, "cancel"), disabled: job.cancel_requested }, "Cancel") : null,
          ["failed", "interrupted", "cancelled"].includes(job.status) ? el("button", { type: "button", class: "small", onclick: () => jobAction(`/api/jobs/${job.id}/rerun`, "rerun") }, "Rerun") : null),
      );
    }));
    if (!page.items.length) body.append(el("tr", {}, el("td", { colspan: 7, class: "empty" }, "No jobs yet.")));
    if (finishedOne) refreshResults();
  } catch (error) {
    say(`jobs: ${error.message}`, "error");
  }
  jobsTimer = setTimeout(refreshJobs, anyActive ? 700 : 4000);
}

async function submitJob(event) {
  event.preventDefault();
  const kind = document.getElementById("job-kind").value;
  if (!kind) return;
  let params;
  try {
    params = collectParams();
  } catch (error) {
    say(error.message, "error");
    return;
  }
  try {
    const job = await post("/api/jobs", { kind, params });
    say(`started ${kind} job ${job.id}`);
    lastJobStatus.set(job.id, job.status);
  } catch (error) {
    const hint = error instanceof ApiError && error.status === 400 ? " (choose a labeler at the top first)" : "";
    say(`${kind}: ${error.message}${hint}`, "error");
  }
  refreshJobs();
}

// ---------------------------------------------------------------- results

function newestPer(runs, keyOf) {
  const out = new Map();
  for (const r of runs) {
    const key = keyOf(r);
    if (!out.has(key) || out.get(key).id < r.id) out.set(key, r);
  }
  return [...out.values()];
}

function policyName(run) {
  return run.model_id ? `${run.policy}` : run.policy;
}

async function refreshResults() {
  const [runs, modelList] = await Promise.all([getAll("/api/evaluations"), getAll("/api/models")]);
  models = modelList;
  const byId = new Map(models.map((m) => [m.id, m]));
  for (const r of runs) tasksSeen.add(r.task);

  // Success chart: newest run of each (policy, task).
  const newest = newestPer(runs, (r) => `${policyName(r)}\u0000${r.task}`).sort((a, b) => a.task.localeCompare(b.task) || policyName(a).localeCompare(policyName(b)));
  const chartBox = document.getElementById("success-chart");
  if (newest.length) {
    chartBox.replaceChildren(successChart(newest.map((r) => ({ task: r.task, policy: policyName(r), rate: r.success_rate, low: r.wilson_low, high: r.wilson_high, n: r.n_episodes }))));
  } else chartBox.replaceChildren(el("p", { class: "empty" }, "No evaluations yet: start an evaluate job."));

  // Learning curve: runs of trained models, x = labelled executions in the model's training set (labelled
  // steps if a model does not say how many executions: one quantity on the axis and in the caption).
  const series = new Map();
  const evaluated = runs.filter((r) => byId.has(r.model_id));
  const byExecutions = evaluated.every((r) => Number.isInteger(byId.get(r.model_id).n_labelled_executions));
  const xLabel = byExecutions ? "labelled executions" : "labelled steps";
  for (const r of evaluated) {
    const m = byId.get(r.model_id);
    const x = byExecutions ? m.n_labelled_executions : m.n_labelled_steps;
    const name = `${r.task} (${r.state_set})`;
    const s = series.get(name) ?? { name, points: new Map() };
    const prev = s.points.get(x);
    if (!prev || prev.id < r.id) s.points.set(x, { x, rate: r.success_rate, low: r.wilson_low, high: r.wilson_high, id: r.id });
    series.set(name, s);
  }
  document.getElementById("learning-caption").textContent =
    `Learning curve: MMQE success rate against the number of ${xLabel} it was trained on (band: 95% Wilson interval)`;
  const learnBox = document.getElementById("learning-chart");
  if (series.size) learnBox.replaceChildren(learningCurve([...series.values()].map((s) => ({ name: s.name, points: [...s.points.values()] })), { xLabel }));
  else learnBox.replaceChildren(el("p", { class: "empty" }, "No evaluated models yet: train, then evaluate."));

  // The paper's tables: policies × tasks.
  const tasks = [...new Set(newest.map((r) => r.task))].sort();
  const policies = [...new Set(newest.map(policyName))].sort();
  const paper = document.getElementById("paper-table");
  paper.tHead.replaceChildren(el("tr", {}, el("th", { scope: "col" }, "Policy"), ...tasks.map((t) => el("th", { scope: "col" }, t))));
  paper.tBodies[0].replaceChildren(...policies.map((p) => el("tr", {}, el("th", { scope: "row" }, p), ...tasks.map((t) => {
    const r = newest.find((x) => policyName(x) === p && x.task === t);
    return el("td", {}, r ? `${pct(r.success_rate, 1)} [${pct(r.wilson_low, 0)}, ${pct(r.wilson_high, 0)}] (${r.n_episodes})${r.mean_actions != null ? `, ${r.mean_actions.toFixed(1)} actions` : ""}` : "—");
  }))));
  if (!policies.length) paper.tBodies[0].append(el("tr", {}, el("td", { class: "empty" }, "Available once evaluations have run.")));

  document.querySelector("#evaluations-table tbody").replaceChildren(...runs.slice(0, 30).map((r) => el("tr", {},
    el("td", { class: "num" }, r.id), el("td", {}, r.policy, el("span", { class: "hint" }, ` ${summarize(r.policy_params, 40)}`)), el("td", {}, r.task), el("td", {}, r.state_set),
    el("td", { class: "num" }, r.model_id ?? ""), el("td", { class: "num" }, `${r.n_success}/${r.n_episodes} = ${pct(r.success_rate, 1)}`),
    el("td", { class: "num" }, `${pct(r.wilson_low, 1)} – ${pct(r.wilson_high, 1)}`), el("td", { class: "num" }, r.mean_actions?.toFixed(2) ?? ""),
    el("td", {}, fmtTime(r.created_at)))));
  if (!runs.length) document.querySelector("#evaluations-table tbody").append(el("tr", {}, el("td", { colspan: 9, class: "empty" }, "No evaluation runs.")));

  document.querySelector("#models-table tbody").replaceChildren(...models.map((m) => el("tr", { dataset: { model: m.id } },
    el("td", { class: "num" }, m.id), el("td", {}, m.name ?? ""), el("td", {}, m.task), el("td", {}, m.feature_set),
    el("td", { class: "num" }, m.C), el("td", { class: "num" }, m.D), el("td", { class: "num" }, m.n_weights),
    el("td", { class: "num" }, m.n_labelled_steps), el("td", {}, m.library ?? ""), el("td", { class: "num" }, m.job_id ?? ""),
    el("td", {}, fmtTime(m.created_at)))));
  if (!models.length) document.querySelector("#models-table tbody").append(el("tr", {}, el("td", { colspan: 11, class: "empty" }, "No trained models yet.")));
  refreshExportTasks();
}

// ---------------------------------------------------------------- exports

function refreshExportTasks() {
  const select = document.getElementById("export-task");
  const current = select.value;
  const have = new Set([...select.options].map((o) => o.value));
  for (const t of [...tasksSeen].sort()) if (!have.has(t)) select.append(el("option", { value: t }, t));
  select.value = current;
  updateExportLink();
}

function updateExportLink() {
  const task = document.getElementById("export-task").value;
  const complete = document.getElementById("export-complete").checked;
  const reviewed = document.getElementById("export-reviewed").value;
  document.getElementById("export-labels").href = authUrl("/api/exports/labels.h5", { task: task || null, complete_only: complete ? "true" : null, reviewed: reviewed === "all" ? null : reviewed });
}

async function loadTasks() {
  // The server's registered tasks (GET /api/tasks): the export choices and the library downloads.
  const tasks = (await get("/api/tasks")).items;
  serverTasks = tasks;
  for (const t of tasks) tasksSeen.add(t.name);
  refreshExportTasks();
  renderLibraryExports(tasks);
}

function renderLibraryExports(tasks) {
  // One download per task with a loaded library; the others say why there is none.
  const box = document.getElementById("export-libraries");
  box.replaceChildren(...tasks.map((t) => (t.library
    ? el("a", { class: "button", href: authUrl(`/api/exports/libraries/${t.name}.h5`), download: true, dataset: { task: t.name } }, `Library ${t.name} (HDF5)`)
    : el("span", { class: "hint", title: t.library_error ?? "", dataset: { task: t.name } }, `${t.name}: no library loaded`))));
}

// ---------------------------------------------------------------- start

async function refreshHealth() {
  try {
    const h = await get("/api/health");
    document.getElementById("health").textContent = `knotlab ${h.version} · worker ${h.worker}`;
  } catch (error) {
    document.getElementById("health").textContent = `server: ${error.message}`;
  }
}

function guard(fn, what) {
  return () => fn().catch((error) => say(`${what}: ${error.message}`, "error"));
}

async function main() {
  document.getElementById("job-form").addEventListener("submit", submitJob);
  document.getElementById("job-kind").addEventListener("change", renderParams);
  document.getElementById("export-task").addEventListener("change", updateExportLink);
  document.getElementById("export-complete").addEventListener("change", updateExportLink);
  document.getElementById("export-reviewed").addEventListener("change", updateExportLink);
  await setupIdentity(document.getElementById("identity"));
  refreshHealth();
  await guard(loadTasks, "tasks")(); // before the job form: its task choices
  await guard(refreshResults, "results")();
  await guard(loadKinds, "job kinds")();
  refreshJobs();
  guard(refreshLabels, "labels")();
  setInterval(guard(refreshLabels, "labels"), 10000);
  setInterval(guard(refreshResults, "results"), 15000);
  document.body.dataset.ready = "1";
}

main();
