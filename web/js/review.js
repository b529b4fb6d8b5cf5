// The review page: a second labeller goes through someone else's committed steps, oldest first, and
// accepts (a) or rejects (x, with a reason; Enter submits) each one; the keys can be rebound. The step shows what the labeller
// saw: the candidates with their simulated outcomes, the committed one marked and replayed in the
// viser view (web/js/player.js, as on the label page; click another candidate to play it). Deep link:
// /review?execution=ID&step=N reviews that step (then the queue goes on).

import { el, fmtTime, get, labeler, post, say, setupIdentity } from "./api.js";
import { Hotkeys } from "./hotkeys.js";
import { Player } from "./player.js";

const $ = (id) => document.getElementById(id);

const player = Player.onPage();

const state = {
  step: null, // GET /api/executions/{id}/steps/{n}/review
  skipped: 0, // queue items passed over with s (the queue's offset)
  busy: false,
};

const OUTCOME_TEXT = { knot: "knot", loose: "pull fails", progress: "progress", misgrasp: "misgrasp",
  infeasible: "infeasible", error: "error", pending: "not simulated" };

// As the label page judges a candidate's outcome (web/js/label.js normalizeCandidate).
function outcomeOf(c) {
  if (c.status === "error") return "error";
  if (c.status !== "done") return "pending";
  if (c.reaches_goal) return "knot";
  if (c.failure_cause) return /grasp/i.test(c.failure_cause) ? "misgrasp" : "infeasible";
  return c.pull && !c.pull.passed ? "loose" : "progress";
}

function candidateItem(c, committed) {
  const kind = outcomeOf(c);
  return el("li", { class: `${c.status} ${kind}${committed ? " committed" : ""}`,
    dataset: { segment: c.segment, kind, committed: committed ? "1" : null, replay: c.has_replay ? "1" : null },
    title: c.has_replay ? "play its replay" : "no replay (not executed)",
    onclick: () => playCandidate(c) },
  el("span", { class: "rank" }, c.rank + 1),
  el("span", { class: "seg" }, c.segment, committed ? " — committed" : ""),
  el("span", { class: "cost", title: "registration cost" }, Number(c.registration_cost).toFixed(3)),
  el("span", { class: "meta" },
    el("span", { class: `outcome ${kind}` }, OUTCOME_TEXT[kind] ?? kind),
    c.n_crossings !== null ? el("span", {}, `${c.n_crossings} crossings`) : null,
    c.knot_type ? el("span", {}, c.knot_type) : null,
    c.pull ? el("span", { class: `pull ${c.pull.passed ? "passed" : "failed"}` },
      c.pull.passed ? "survives the pull" : "falls apart when pulled") : null,
    c.failure_cause && kind !== "knot" ? el("span", {}, c.failure_cause) : null));
}

function fact(term, ...value) {
  return [el("dt", {}, term), el("dd", {}, ...value)];
}

function render() {
  const s = state.step;
  $("review-step").hidden = !s;
  if (!s) return;
  const section = $("review-step");
  section.dataset.execution = s.execution_id;
  section.dataset.step = s.step;
  section.dataset.state = s.review_state;
  $("step-title").textContent = `${s.step + 1} of execution #${s.execution_id} (${s.task})`; // counted from 1
  $("step-facts").replaceChildren(
    ...fact("Labelled by", s.labeler ?? "—", s.committed_at ? ` · ${fmtTime(s.committed_at)}` : ""),
    ...fact("Committed", el("strong", {}, s.action), s.unsure ? " (marked unsure)" : "",
      s.result_is_knot ? ` — tied the ${s.goal}` : ""),
    ...fact("Review", el("span", { class: `badge ${s.review_state}`, id: "review-state" }, s.review_state),
      ` ${s.n_accepted} accepted, ${s.n_rejected} rejected`));
  const candidates = s.candidates.filter((c) => c.status !== "pending" || c.segment === s.action);
  $("review-candidates").replaceChildren(...candidates.map((c) => candidateItem(c, c.segment === s.action)));
  $("review-list").replaceChildren(...(s.reviews.length
    ? s.reviews.map((r) => el("li", { class: r.verdict, dataset: { reviewer: r.reviewer } },
      `${r.reviewer}: ${r.verdict}${r.reason ? ` — ${r.reason}` : ""} (${fmtTime(r.updated_at)})`))
    : [el("li", { class: "empty" }, "none yet")]));
  $("open-label").href = `/label?execution=${s.execution_id}&step=${s.step}`;
}

function playCandidate(c) {
  const s = state.step;
  if (!s) return;
  if (!c.has_replay) {
    say(`${c.segment}: no replay (${c.status === "done" ? c.failure_cause ?? "not executed" : c.status})`);
    return;
  }
  player.playCandidate({ execution: s.execution_id, step: s.step, segment: c.segment,
    loadReplay: () => get(`/api/executions/${s.execution_id}/steps/${s.step}/candidates/${encodeURIComponent(c.segment)}/replay`) });
}

async function openStep(executionId, step) {
  state.step = await get(`/api/executions/${executionId}/steps/${step}/review`);
  closeReason();
  render();
  await player.bind(state.step.execution_id);
  const committed = state.step.candidates.find((c) => c.segment === state.step.action);
  if (committed?.has_replay) playCandidate(committed);
  else player.clear();
}

function queueQuery(extra = {}) {
  const params = new URLSearchParams({ reviewer: labeler(), status: "unreviewed", ...extra });
  const task = $("queue-task").value;
  if (task) params.set("task", task);
  return `/api/reviews?${params}`;
}

async function loadNext() {
  const empty = $("queue-empty");
  if (!labeler()) {
    state.step = null;
    render();
    empty.hidden = false;
    empty.textContent = "Choose your labeler name (top right): the queue holds everyone else's steps.";
    return;
  }
  const page = await get(queueQuery({ limit: 1, offset: state.skipped }));
  $("queue-summary").textContent = `${page.total} unreviewed step${page.total === 1 ? "" : "s"} of others`
    + (state.skipped ? ` (${state.skipped} skipped)` : "");
  const next = page.items[0];
  empty.hidden = Boolean(next);
  if (!next) {
    state.step = null;
    render();
    empty.textContent = page.total ? "You skipped the remaining steps: press s to start over." : "Nothing to review: every committed step of others has a review.";
    return;
  }
  await openStep(next.execution_id, next.step);
}

async function submit(verdict, reason = null) {
  const s = state.step;
  if (!s || state.busy) return;
  state.busy = true;
  try {
    const answer = await post(`/api/executions/${s.execution_id}/steps/${s.step}/review`, { verdict, reason });
    say(`step ${answer.step + 1} of #${answer.execution_id}: ${verdict}`, "good");
    await loadNext();
  } catch (error) {
    say(error.message, "error");
  } finally {
    state.busy = false;
  }
}

function openReason() {
  if (!state.step) return;
  $("reject-form").hidden = false;
  $("reason").value = "";
  $("reason").focus();
}

function closeReason() {
  $("reject-form").hidden = true;
  if (document.activeElement === $("reason")) $("reason").blur();
}

function skip() {
  state.skipped = state.step ? state.skipped + 1 : 0;
  loadNext().catch((error) => say(error.message, "error"));
}

// Each action's default keys; the reviewer may rebind them in the shortcuts dialog (js/hotkeys.js).
const hotkeys = new Hotkeys("review", [
  { id: "accept", label: "accept the committed step", keys: ["a"], run: () => submit("accepted"), button: "accept" },
  { id: "reject", label: "reject it (say why)", keys: ["x"], run: openReason, button: "reject" },
  { id: "skip", label: "skip to the next one", keys: ["s"], run: skip, button: "next" },
  { id: "play", label: "play / pause", keys: [" "], run: () => player.toggle(), button: "play" },
  { id: "help", label: "shortcuts (and changing them)", keys: ["?"], run: () => toggleHelp(), button: "help-button" },
]);

const toggleHelp = hotkeys.helpDialog();

function onKey(event) {
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const target = event.target;
  if (target instanceof HTMLElement && /^(INPUT|TEXTAREA|SELECT)$/.test(target.tagName)) {
    if (event.key === "Escape" && target.id === "reason") closeReason();
    return; // typing a reason: Enter submits the form
  }
  const action = hotkeys.actionFor(event);
  if (!action || ($("help").open && action.id !== "help")) return;
  event.preventDefault();
  action.run(event);
}

async function loadTasks() {
  const tasks = (await get("/api/tasks")).items.map((t) => t.name);
  $("queue-task").append(...tasks.map((t) => el("option", { value: t }, t)));
}

async function main() {
  document.addEventListener("keydown", onKey);
  $("help-button").addEventListener("click", toggleHelp);
  $("accept").addEventListener("click", () => submit("accepted"));
  $("reject").addEventListener("click", openReason);
  $("next").addEventListener("click", skip);
  $("reject-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const reason = $("reason").value.trim();
    if (!reason) { say("say why the step is rejected", "error"); return; }
    submit("rejected", reason);
  });
  $("queue-task").addEventListener("change", () => { state.skipped = 0; loadNext().catch((e) => say(e.message, "error")); });
  await loadTasks().catch((error) => say(`tasks: ${error.message}`, "error"));
  // A change of labeler starts their queue over (the first call, at start, is left to the code below).
  await setupIdentity($("identity"), () => {
    if (!document.body.dataset.ready) return;
    state.skipped = 0;
    loadNext().catch((e) => say(e.message, "error"));
  });
  const params = new URLSearchParams(location.search);
  try {
    if (params.get("execution") && params.get("step") !== null) await openStep(params.get("execution"), Number(params.get("step")));
    else await loadNext();
  } catch (error) {
    say(error.message, "error");
  }
  document.body.dataset.ready = "1";
}

main();
