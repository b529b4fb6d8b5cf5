// The dashboard's per-labeller tables: throughput (GET /api/labelers: labels per hour, median
// seconds per label, from commit times) and agreement on shared start states (GET /api/agreement).

import { el, get, getAll, pct } from "./api.js";

const number = (x, digits) => (x === null || x === undefined ? "—" : x.toFixed(digits));

export async function refreshThroughput() {
  const labelers = (await getAll("/api/labelers")).filter((l) => l.n_committed_steps > 0);
  document.querySelector("#labelers-table tbody").replaceChildren(...(labelers.length
    ? labelers.map((l) => el("tr", { dataset: { labeler: l.name } }, el("td", {}, l.name),
      el("td", { class: "num" }, l.n_committed_steps),
      el("td", { class: "num", dataset: { col: "per-hour" } }, number(l.labels_per_hour, 1)),
      el("td", { class: "num", dataset: { col: "median" } }, number(l.median_seconds_per_label, 1))))
    : [el("tr", {}, el("td", { colspan: 4, class: "empty" }, "No committed actions yet."))]));
}

function agreementRow(task, who, row, attrs) {
  return el("tr", attrs, el("td", {}, task), el("td", {}, who), el("td", { class: "num" }, row.n_shared_states),
    el("td", { class: "num", dataset: { col: "action" } }, `${pct(row.same_action_rate)} (${row.n_same_action} of ${row.n_comparisons ?? row.n_shared_states})`),
    el("td", { class: "num", dataset: { col: "outcome" } }, `${pct(row.same_outcome_rate)} (${row.n_same_outcome} of ${row.n_outcomes_compared})`));
}

export async function refreshAgreement() {
  const tasks = await get("/api/agreement");
  const rows = tasks.flatMap((t) => [
    agreementRow(t.task, "all pairs", t, { class: "total", dataset: { task: t.task, pair: "all" } }),
    ...t.pairs.map((p) => agreementRow(t.task, `${p.labeler_a} · ${p.labeler_b}`, p,
      { dataset: { task: t.task, pair: `${p.labeler_a}|${p.labeler_b}` } })),
  ]);
  document.querySelector("#agreement-table tbody").replaceChildren(...(rows.length ? rows
    : [el("tr", {}, el("td", { colspan: 5, class: "empty" }, "No start state labelled by two labellers yet: choose the order \"agreement\" on the Label page."))]));
}
