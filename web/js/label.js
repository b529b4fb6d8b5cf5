// The labeling page: start or resume an execution, watch candidates fill in live, play each one in
// the viser view, commit / failure / undo / skip / resample, all from the keyboard.
//
// State lives on the server; this page only holds what is on screen. Every action carries the step
// it applies to, so a stale page (another tab, a restart) gets an error and reloads instead of
// labelling the wrong state. Deep link: /label?execution=ID&step=N.

import { ApiError, authUrl, el, get, getAll, labeler, post, say, setupIdentity } from "./api.js";
import { Hotkeys } from "./hotkeys.js";
import { ViewLayers } from "./layers.js";
import { Player } from "./player.js";
import { progressText } from "./progress.js";
import { describeOffer, orderFields } from "./start_order.js";

const $ = (id) => document.getElementById(id);

const state = {
  execution: null, // id
  current: null, // normalized GET /current
  selected: -1, // index into current.candidates
  busy: false,
  events: null, // EventSource
  pollTimer: null,
  reloadTimer: null,
  linkStep: null,
};

const player = Player.onPage();
const layers = ViewLayers.onPage();

// ---------------------------------------------------------------- API adapter

// The labeling API's CurrentStep (GET /current, and every action's answer), normalized to what
// this page draws.
function normalizeCandidate(c, i = 0) {
  const status = c.status ?? "pending"; // pending (not requested), queued, running, done, error
  const failure = c.failure_cause ?? null;
  const pull = c.pull ?? null; // the pull test of a loose goal knot (null: not pulled)
  let kind = "pending";
  if (status === "error") kind = "error";
  else if (status === "done") {
    if (c.reaches_goal) kind = "knot";
    else if (failure) kind = /grasp/i.test(failure) ? "misgrasp" : "infeasible";
    else kind = pull && !pull.passed ? "loose" : "progress";
  }
  return {
    id: c.id,
    segment: c.segment,
    rank: c.rank ?? i,
    cost: c.registration_cost,
    status,
    kind,
    knot: c.knot_type ?? null,
    failure,
    crossings: c.n_crossings ?? null,
    pull,
    judgedBy: c.judged_by ?? null, // "pull", "loose" (simulated before the pull test), null
    // Q-values of the newest trained model, when the API provides them (q_value / model_pick).
    q: c.q_value ?? null,
    modelPick: Boolean(c.model_pick),
    hasReplay: Boolean(c.has_replay),
    error: c.error ?? null,
    simSeconds: c.sim_seconds ?? null,
    runningSince: status === "running" ? performance.now() - 1000 * (c.running_seconds ?? 0) : null,
  };
}

function normalize(raw) {
  // The whole library is ranked; list what is simulated or asked for, the next few by cost, and the
  // trained model's pick wherever it ranks.
  const all = (raw.candidates ?? []).map(normalizeCandidate).sort((a, b) => a.rank - b.rank);
  let extra = 3;
  const candidates = all.filter((c) => c.status !== "pending" || c.modelPick || extra-- > 0);
  const e = raw.execution ?? {};
  const status = raw.status ?? e.status;
  return {
    id: e.id,
    version: e.version ?? null,
    task: e.task,
    status,
    knotType: e.knot_type ?? null,
    failureCause: e.failure_cause ?? null,
    stepIndex: raw.step ?? 0,
    stepLimit: raw.action_limit ?? e.step_limit ?? null,
    nCommitted: raw.n_committed ?? 0,
    goal: raw.goal ?? null,
    // Undo takes back the last commit, failure mark or skip (it reopens a finished execution).
    canUndo: (raw.n_committed ?? 0) > 0 || (status && status !== "in_progress"),
    candidates,
    state: raw.state ?? null,
    progress: raw.progress ?? null,
  };
}

const versioned = () => ({ expected_version: state.current?.version ?? null });

const api = {
  start: (task, seed, from, order) => post("/api/executions", { task, ...(seed === null ? {} : { seed }), ...(from ? { initial_state_from: from } : {}), ...orderFields(order) }),
  current: (id) => get(`/api/executions/${id}/current`),
  simulate: (id, step, count, segments) => post(`/api/executions/${id}/steps/${step}/simulate`, segments ? { segments } : { count }),
  commit: (id, step, segment, candidateId, unsure) => post(`/api/executions/${id}/commit`, { step, segment, candidate_id: candidateId ?? null, unsure, ...versioned() }),
  failure: (id, step) => post(`/api/executions/${id}/failure`, { step, ...versioned() }),
  undo: (id) => post(`/api/executions/${id}/undo`, versioned()),
  skip: (id) => post(`/api/executions/${id}/skip`, versioned()),
  resample: (id) => post(`/api/executions/${id}/resample`, versioned()),
  replay: (id, step, segment) => get(`/api/executions/${id}/steps/${step}/candidates/${encodeURIComponent(segment)}/replay`),
  eventsUrl: (id) => authUrl(`/api/executions/${id}/events`),
};

// ---------------------------------------------------------------- rendering

function fmtCost(x) {
  return x === null || x === undefined ? "" : Number(x).toFixed(3);
}

const OUTCOME_TEXT = { knot: "knot", loose: "pull fails", progress: "progress", misgrasp: "misgrasp", infeasible: "infeasible", error: "failed" };

const cm = (metres) => Math.round(100 * metres);

// Why a loose goal knot did not survive the pull test (core.sim.pull.PullVerdict.reason, in words).
function pullFailure(p) {
  if (p.failure) return `the pull failed (${p.failure})`;
  if (p.slipped) return `slipped after ${cm(p.pulled_distance_m)} of ${cm(p.distance_m)} cm`;
  if (p.flips) return `strands passed through each other when pulled (${p.flips}×)`;
  const over = p.knot_over !== p.goal;
  const under = p.knot_under !== p.goal;
  if (over && under) return `falls apart when pulled: ${p.knot_over === p.knot_under ? p.knot_over : `${p.knot_over} closed over, ${p.knot_under} closed under`}`;
  if (under) return `falls apart when pulled: ${p.knot_under} under the other closure`;
  if (over) return `falls apart when pulled: ${p.knot_over} closed over the top`;
  return p.reason ?? "does not pass the pull";
}

/** The knot a candidate ties, beside the pull test's verdict: [text, class, title], or null when
 * its loose knot is not the goal (nothing was pulled). */
function pullVerdict(c) {
  const p = c.pull;
  if (!p) {
    if (c.kind === "knot" && c.judgedBy === "loose") return [`${c.knot} (loose; simulated before the pull test)`, "untested", "judged by the loose knot alone"];
    return null;
  }
  const title = `pulled ${cm(p.pulled_distance_m)} of ${cm(p.distance_m)} cm apart: ${p.knot_over} closed over, ${p.knot_under} closed under`;
  if (p.passed) return [`${c.knot} — survives the pull`, "passed", title];
  return [`${c.knot} (loose) — ${pullFailure(p)}`, "failed", `${title}${p.reason ? ` (${p.reason})` : ""}`];
}

function pullSpan(c) {
  const verdict = c.status === "done" ? pullVerdict(c) : null;
  if (!verdict) return c.kind === "knot" && c.knot ? el("span", {}, c.knot) : null;
  const [text, kind, title] = verdict;
  return el("span", { class: `pull ${kind}`, title, dataset: { pull: kind } }, text);
}

function candidateItem(c, index) {
  const selected = index === state.selected;
  const busy = c.status === "pending" || c.status === "queued" || c.status === "running";
  const busyText = { pending: c.modelPick ? "not simulated" : "not simulated (m)", queued: "queued", running: "simulating" }[c.status];
  const outcome = busy
    ? el("span", { class: "outcome" }, c.status === "running" ? el("span", { class: "spinner", "aria-hidden": "true" }) : null, ` ${busyText}`)
    : el("span", { class: `outcome ${c.kind}`, title: c.failure ?? c.error ?? c.knot ?? "" }, OUTCOME_TEXT[c.kind] ?? c.kind);
  const meta = el("span", { class: "meta" },
    outcome,
    c.crossings !== null && !busy ? el("span", { title: "crossings after the action" }, `${c.crossings} crossings`) : null,
    pullSpan(c),
    c.failure && c.kind !== "knot" ? el("span", {}, c.failure) : null,
    c.q !== null ? el("span", { class: "q", title: "Q-value of the trained model" }, `Q ${Number(c.q).toFixed(2)}`) : null,
    c.modelPick ? el("span", { class: "model-pick", title: "the trained model would choose this one" },
      `model's pick (rank ${c.rank + 1} by cost)`) : null,
  );
  return el("li", {
    id: `cand-${index}`,
    role: "option",
    "aria-selected": selected ? "true" : "false",
    class: `${c.status} ${c.kind}`,
    dataset: { segment: c.segment, status: c.status, kind: c.kind, rank: c.rank },
    onclick: () => select(index),
    ondblclick: () => { select(index); commit(); },
  },
  el("span", { class: "rank" }, index + 1),
  el("span", { class: "seg" }, c.segment),
  el("span", { class: "cost", title: "registration cost" }, fmtCost(c.cost)),
  meta);
}

function render() {
  const cur = state.current;
  const open = Boolean(cur);
  $("execution-info").hidden = !open;
  $("start-form").hidden = open && cur.status === "in_progress";
  $("resume").hidden = open && cur.status === "in_progress";
  const list = $("candidates");
  if (!open) {
    list.replaceChildren();
    $("candidate-summary").textContent = "";
    $("simulate-pick").hidden = true;
    updateButtons();
    return;
  }
  $("execution-id").textContent = cur.id;
  $("execution-task").textContent = cur.task;
  const limit = cur.stepLimit ?? "?";
  const finished = cur.status !== "in_progress";
  $("step-counter").textContent = finished ? `${cur.nCommitted} / ${limit} actions` : `step ${cur.stepIndex + 1} / ${limit}`;
  $("step-counter").dataset.step = cur.stepIndex;
  const badge = $("execution-status");
  badge.textContent = (cur.status ?? "").replace("_", " ");
  badge.className = `badge ${cur.status}`;
  const banner = $("knot-banner");
  banner.classList.toggle("show", finished);
  banner.classList.toggle("failed", finished && cur.status !== "complete");
  if (cur.status === "complete") banner.textContent = `Knot tied${cur.knotType ? ` (${cur.knotType})` : ""} in ${cur.nCommitted} actions. Press n for a new execution.`;
  else if (finished) banner.textContent = `Execution ${cur.status}${cur.failureCause ? `: ${cur.failureCause}` : ""}. Press n for a new execution${cur.canUndo ? ", u to undo" : ""}.`;
  else banner.textContent = "";
  const cands = finished ? [] : cur.candidates;
  list.replaceChildren(...cands.map(candidateItem));
  list.setAttribute("aria-activedescendant", state.selected >= 0 ? `cand-${state.selected}` : "");
  const done = cands.filter((c) => c.status === "done" || c.status === "error").length;
  const pick = cands.find((c) => c.modelPick);
  $("candidate-summary").textContent = cands.length
    ? `${done} of ${cands.length} simulated${pick ? ` · model's pick: ${pick.segment} (rank ${pick.rank + 1})` : ""}` : "";
  document.body.dataset.candidatesDone = String(done);
  // The model's pick may rank far down by cost, beyond what "simulate more" reaches: offer it by name.
  const offer = $("simulate-pick");
  offer.hidden = !(pick && pick.status === "pending");
  if (pick) offer.textContent = `Simulate the model's pick: ${pick.segment} (rank ${pick.rank + 1})`;
  offer.dataset.segment = pick?.segment ?? "";
  showProgress();
  updateButtons();
}

// What the simulations are doing and how long they still take (re-said every second while they run).
function showProgress() {
  const cur = state.current;
  const text = cur && cur.status === "in_progress" ? progressText(cur.candidates, cur.progress) : "";
  $("sim-progress").hidden = !text;
  $("sim-progress").textContent = text;
  layers.setDetail(text);
}
setInterval(showProgress, 1000);

function updateButtons() {
  const cur = state.current;
  const open = Boolean(cur) && cur.status === "in_progress";
  const c = selectedCandidate();
  $("commit").disabled = $("commit-unsure").disabled = state.busy || !open || !c || c.status !== "done" || Boolean(c.failure);
  for (const id of ["failure", "skip", "resample", "more", "simulate-pick"]) $(id).disabled = state.busy || !open;
  $("undo").disabled = state.busy || !cur || !cur.canUndo;
}

function selectedCandidate() {
  const cur = state.current;
  if (!cur || state.selected < 0) return null;
  return cur.candidates[state.selected] ?? null;
}

// ---------------------------------------------------------------- loading and live updates

function setUrl() {
  const url = new URL(location.href);
  if (state.current) {
    url.searchParams.set("execution", state.current.id);
    url.searchParams.set("step", state.current.stepIndex);
  } else {
    url.searchParams.delete("execution");
    url.searchParams.delete("step");
  }
  url.searchParams.delete("labeler");
  history.replaceState(null, "", url);
}

async function reload() {
  if (state.execution === null) return;
  // An action in flight shows its own answer. A reload now (often for the event that very action
  // caused) would show its result while the keys are still locked, and the next key would be lost.
  if (state.busy) { scheduleReload(); return; }
  let raw;
  try {
    raw = await api.current(state.execution);
  } catch (error) {
    say(`execution ${state.execution}: ${error.message}`, "error");
    return;
  }
  apply(raw);
}

/** Show a CurrentStep (from GET current or an action's answer). */
function apply(raw) {
  const previous = state.current;
  const cur = normalize(raw);
  if (previous && previous.id === cur.id && previous.version !== null && cur.version !== null && cur.version < previous.version) {
    return; // an older answer arriving late
  }
  const stepChanged = !previous || previous.stepIndex !== cur.stepIndex || previous.id !== cur.id || previous.status !== cur.status;
  const keepSegment = !stepChanged ? selectedCandidate()?.segment : null;
  if (!stepChanged) keepFinished(previous, cur);
  state.current = cur;
  state.execution = cur.id;
  if (stepChanged) {
    state.selected = -1;
    player.clear(cur.state);
    if (state.linkStep !== null && state.linkStep !== cur.stepIndex) {
      say(`the link was to step ${state.linkStep + 1}; this execution is now at step ${cur.stepIndex + 1}`);
    }
    state.linkStep = null;
    setUrl();
  } else if (keepSegment) {
    state.selected = cur.candidates.findIndex((c) => c.segment === keepSegment);
  }
  render();
  const wasDone = keepSegment && previous.candidates.find((c) => c.segment === keepSegment)?.status === "done";
  if (keepSegment && !wasDone && selectedCandidate()?.status === "done") playSelected({ again: false }); // it finished meanwhile
  autoSelect();
  schedulePoll();
}

/** A finished simulation is final: an answer sent before it finished (a GET current overtaken by the
 * stream's "done") must not show it running again, or its next "done" would restart the replay the
 * expert is scrubbing. */
function keepFinished(previous, cur) {
  const finished = new Map(previous.candidates.filter((c) => c.status === "done").map((c) => [c.id, c]));
  cur.candidates = cur.candidates.map((c) => (c.status !== "done" && finished.has(c.id) ? { ...finished.get(c.id), q: c.q ?? finished.get(c.id).q } : c));
}

/** A candidate event from the stream: update that one row in place. */
function applyCandidate(data) {
  const cur = state.current;
  if (!cur) return;
  const i = cur.candidates.findIndex((c) => c.id === data.id);
  if (i < 0) { scheduleReload(); return; } // not of the step on screen: refresh
  const before = cur.candidates[i];
  const next = normalizeCandidate(data, i);
  // A finished simulation is final. An event saying otherwise was overtaken by a later answer
  // (GET current, or the stream's own "done"), and applying it would hide the replay for good.
  if (before.status === "done" && next.status !== "done") return;
  if (before.status === "running" && next.status === "running") next.runningSince = before.runningSince;
  // Events carry the simulation, not the model's scores (GET current does): keep those on the row.
  if (next.q === null) next.q = before.q;
  next.modelPick = next.modelPick || before.modelPick;
  cur.candidates[i] = next;
  render();
  if (i === state.selected && before.status !== "done" && cur.candidates[i].status === "done") playSelected({ again: false });
  autoSelect();
  schedulePoll();
}

// Select the best candidate as soon as its simulation is ready, so the expert watches it without
// a key press: the first one with a replay (one that was not executed has nothing to watch), or
// the first finished one once none is left to wait for.
function autoSelect() {
  const cur = state.current;
  if (state.selected >= 0 || !cur || cur.status !== "in_progress") return;
  let first = cur.candidates.findIndex((c) => c.status === "done" && c.hasReplay);
  const waiting = cur.candidates.some((c) => c.status === "queued" || c.status === "running");
  if (first < 0 && !waiting) first = cur.candidates.findIndex((c) => c.status === "done");
  if (first < 0) return;
  state.selected = first;
  render();
  playSelected();
}

function scheduleReload(delay = 80) {
  clearTimeout(state.reloadTimer);
  state.reloadTimer = setTimeout(reload, delay);
}

function schedulePoll() {
  // Server-sent events drive updates; polling is the safety net when the stream is down.
  clearTimeout(state.pollTimer);
  const cur = state.current;
  if (!cur || cur.status !== "in_progress") return;
  const waiting = cur.candidates.some((c) => c.status === "queued" || c.status === "running");
  const streamUp = state.events && state.events.readyState === EventSource.OPEN;
  const delay = waiting ? (streamUp ? 3000 : 700) : (streamUp ? 15000 : 4000);
  state.pollTimer = setTimeout(reload, delay);
}

function subscribe(id) {
  if (state.events) state.events.close();
  const source = new EventSource(api.eventsUrl(id));
  let snapshots = 0;
  source.addEventListener("snapshot", () => {
    scheduleReload(0); // (re)connected: catch up
    if (snapshots++) player.refreshView().then(() => layers.watch(player.viser)); // reconnected (a server restart?): is the 3-D view's URL still valid?
  });
  source.addEventListener("candidate", (event) => applyCandidate(JSON.parse(event.data)));
  source.addEventListener("execution", () => scheduleReload(0)); // commit, undo, ... elsewhere
  source.onerror = () => schedulePoll(); // EventSource reconnects by itself; poll meanwhile
  state.events = source;
}

async function openExecution(id, step = null) {
  state.execution = Number(id);
  state.linkStep = step;
  state.current = null;
  state.selected = -1;
  await reload();
  if (!state.current) { state.execution = null; render(); return; }
  subscribe(state.execution);
  await player.bind(state.execution);
  layers.watch(player.viser);
}

// ---------------------------------------------------------------- selection and playback

// again: false when the call is automatic (a simulation finished): leave a replay already on screen as it is.
async function playSelected({ again = true } = {}) {
  const c = selectedCandidate();
  const cur = state.current;
  if (!c || !cur) return;
  if (!again && player.isShowing({ execution: cur.id, step: cur.stepIndex, segment: c.segment })) return;
  $(`cand-${state.selected}`)?.scrollIntoView({ block: "nearest" });
  if (c.status !== "done") {
    say(`${c.segment}: simulation ${c.status}`);
    return;
  }
  await player.playCandidate({ execution: cur.id, step: cur.stepIndex, segment: c.segment, loadReplay: () => api.replay(cur.id, cur.stepIndex, c.segment) });
}

function select(index) {
  const cur = state.current;
  if (!cur || !cur.candidates.length) return;
  const n = cur.candidates.length;
  state.selected = Math.max(0, Math.min(n - 1, index));
  render();
  playSelected();
}

function move(delta) {
  const cur = state.current;
  if (!cur || !cur.candidates.length) return;
  if (state.selected < 0) select(delta > 0 ? 0 : cur.candidates.length - 1);
  else select(state.selected + delta);
}

// ---------------------------------------------------------------- actions

async function act(what, fn, { confirmText } = {}) {
  if (state.busy) { say(`${what}: wait for the last action to finish`); return undefined; }
  if (confirmText && !confirm(confirmText)) return;
  state.busy = true;
  updateButtons();
  try {
    const result = await fn();
    return result;
  } catch (error) {
    const stale = error instanceof ApiError && error.status === 409;
    say(`${what}: ${error.message}${stale ? " — reloaded" : ""}`, "error");
    if (stale) scheduleReload(0);
    return undefined;
  } finally {
    state.busy = false;
    updateButtons();
  }
}

// unsure: the candidate is executed, but the expert does not claim it is the best one (training
// sets no margins at that state).
async function commit({ unsure = false } = {}) {
  const cur = state.current;
  const c = selectedCandidate();
  if (!cur || cur.status !== "in_progress") return;
  if (!c) { say("select a candidate first (j/k or 1–9)"); return; }
  if (c.status !== "done") { say(`${c.segment} is not simulated yet`); return; }
  if (c.failure) { say(`${c.segment} ends in ${c.failure}: choose another candidate, or mark the state a failure (f)`, "error"); return; }
  const result = await act("commit", () => api.commit(cur.id, cur.stepIndex, c.segment, c.id, unsure));
  if (result !== undefined) {
    say(`committed ${c.segment} at step ${cur.stepIndex + 1}${unsure ? " as unsure (kept out of training)" : ""}`, "good");
    apply(result);
  }
}

async function markFailure() {
  const cur = state.current;
  if (!cur || cur.status !== "in_progress") return;
  const result = await act("failure", () => api.failure(cur.id, cur.stepIndex));
  if (result !== undefined) { say(`step ${cur.stepIndex + 1} marked as a failure state`, "good"); apply(result); }
}

async function undo() {
  const cur = state.current;
  if (!cur || !cur.canUndo) return;
  const result = await act("undo", () => api.undo(cur.id));
  if (result !== undefined) { say("undone", "good"); apply(result); }
}

async function skip() {
  const cur = state.current;
  if (!cur || cur.status !== "in_progress") return;
  const result = await act("skip", () => api.skip(cur.id));
  if (result !== undefined) { say(`execution ${cur.id} skipped (u undoes)`); apply(result); listResumable(); }
}

async function resample() {
  const cur = state.current;
  if (!cur || cur.status !== "in_progress") return;
  if (cur.nCommitted > 0) { say("resample replaces the start state: only before the first commit (undo first, or skip)", "error"); return; }
  const result = await act("resample", () => api.resample(cur.id));
  if (result !== undefined) { say("resampled the start state"); state.current = null; apply(result); }
}

async function simulateMore() {
  const cur = state.current;
  if (!cur || cur.status !== "in_progress") return;
  // The top count by rank: ask for five beyond what is simulated or queued now.
  const asked = cur.candidates.filter((c) => c.status !== "pending").length;
  const result = await act("simulate", () => api.simulate(cur.id, cur.stepIndex, asked + 5));
  if (result !== undefined) {
    say(result.queued.length ? `simulating ${result.queued.length} more: ${result.queued.join(", ")}` : "every candidate is simulated or queued already");
    await reload();
  }
}

async function simulatePick() {
  const cur = state.current;
  const pick = cur?.candidates.find((c) => c.modelPick);
  if (!cur || cur.status !== "in_progress" || !pick) return;
  const result = await act("simulate", () => api.simulate(cur.id, cur.stepIndex, null, [pick.segment]));
  if (result !== undefined) {
    say(result.queued.length ? `simulating the model's pick ${pick.segment}` : `${pick.segment} is simulated or queued already`);
    await reload();
  }
}

async function startExecution(event) {
  event?.preventDefault();
  if (!labeler()) { say("choose or register a labeler at the top first", "error"); $("labeler-select")?.focus(); return; }
  const task = $("task").value;
  const seedText = $("seed").value.trim();
  const seed = seedText === "" ? null : parseInt(seedText, 10);
  $("start-offer").textContent = "";
  layers.show("Preparing a start state and ranking the demonstrations…");
  const result = await act("start", () => api.start(task, seed, $("start-from").value || null, $("start-order").value));
  if (result === undefined) { layers.show(null); return; }
  $("start-offer").textContent = describeOffer(result.start_offer);
  const id = result.id ?? result.execution_id ?? result.execution?.id;
  localStorage.setItem("knotlab.task", task);
  $("seed").value = "";
  await openExecution(id);
  $("candidates").focus();
}

async function listResumable() {
  const who = labeler();
  const box = $("resume");
  if (!who) { box.replaceChildren("Choose a labeler to start or resume an execution."); return; }
  try {
    const mine = await getAll(`/api/executions?status=in_progress&by=${encodeURIComponent(who)}`, { max: 500 });
    box.replaceChildren(
      mine.length ? "Resume: " : "",
      ...mine.slice(0, 8).flatMap((e, i) => [i ? ", " : "", el("a", { href: `/label?execution=${e.id}`, onclick: (ev) => { ev.preventDefault(); openExecution(e.id); } }, `#${e.id} ${e.task} (${e.n_committed} done)`)]),
    );
  } catch (error) {
    box.replaceChildren(`executions: ${error.message}`);
  }
}

async function loadTasks() {
  let tasks = ["overhand", "figure_eight"];
  try {
    const info = await get("/api/tasks");
    // The server's tasks, those with a loaded library first (the others cannot start an execution).
    const items = [...(info.items ?? [])].sort((a, b) => Number(!a.library) - Number(!b.library));
    if (items.length) tasks = items.map((t) => t.name);
  } catch { /* the server is unreachable: the two paper tasks */ }
  const saved = localStorage.getItem("knotlab.task");
  $("task").replaceChildren(...tasks.map((t) => el("option", { value: t, selected: t === saved }, t)));
}

// ---------------------------------------------------------------- keyboard

// Each action's default keys; the labeller may rebind them in the shortcuts dialog (js/hotkeys.js).
const hotkeys = new Hotkeys("label", [
  { id: "next", label: "next candidate (plays it)", keys: ["j", "ArrowDown"], run: () => move(1) },
  { id: "previous", label: "previous candidate", keys: ["k", "ArrowUp"], run: () => move(-1) },
  { id: "play", label: "play / pause", keys: [" "], run: () => player.toggle(), button: "play" },
  { id: "back", label: "scrub back a frame (Shift: ten)", keys: ["ArrowLeft"], run: (e) => player.step(e.shiftKey ? -10 : -1) },
  { id: "forward", label: "scrub on a frame (Shift: ten)", keys: ["ArrowRight"], run: (e) => player.step(e.shiftKey ? 10 : 1) },
  { id: "first", label: "first frame", keys: ["Home"], run: () => player.seek(0) },
  { id: "last", label: "last frame", keys: ["End"], run: () => player.seek(Infinity) },
  { id: "commit", label: "commit the selected candidate", keys: ["Enter"], run: () => commit(), button: "commit" },
  { id: "unsure", label: "commit it as unsure (executed, kept out of training)", keys: ["Shift+Enter"],
    run: () => commit({ unsure: true }), button: "commit-unsure" },
  { id: "failure", label: "mark the state a failure", keys: ["f"], run: () => markFailure(), button: "failure" },
  { id: "undo", label: "undo the last commit / mark / skip", keys: ["u"], run: () => undo(), button: "undo" },
  { id: "skip", label: "skip this execution", keys: ["s"], run: () => skip(), button: "skip" },
  { id: "resample", label: "resample the start state", keys: ["r"], run: () => resample(), button: "resample" },
  { id: "more", label: "simulate 5 more candidates", keys: ["m"], run: () => simulateMore(), button: "more" },
  { id: "new", label: "new execution (when none is open)", keys: ["n"], button: "start",
    run: () => { if (!state.current || state.current.status !== "in_progress") startExecution(); } },
  { id: "help", label: "shortcuts (and changing them)", keys: ["?"], run: () => toggleHelp(), button: "help-button" },
], { reserved: ["1", "2", "3", "4", "5", "6", "7", "8", "9"] });

const DIGITS = [[[el("kbd", {}, "1"), "…", el("kbd", {}, "9")], "candidate by position"]];

const toggleHelp = hotkeys.helpDialog(DIGITS);

function onKey(event) {
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const target = event.target;
  const typing = target instanceof HTMLElement && (target.isContentEditable || /^(INPUT|TEXTAREA|SELECT)$/.test(target.tagName)) && target.type !== "range" && target.type !== "checkbox";
  if (typing) {
    if (event.key === "Escape") target.blur();
    return;
  }
  const action = hotkeys.actionFor(event);
  if ($("help").open && action?.id !== "help") return;
  if (target instanceof HTMLAnchorElement && event.key === "Enter") return; // follow the link
  // Focused buttons and the slider do not keep their own Enter/Space/arrow behaviour: the page's
  // shortcuts win, so the expert never has to think about focus.
  if (/^[1-9]$/.test(event.key)) {
    event.preventDefault();
    select(Number(event.key) - 1);
    return;
  }
  if (!action) return;
  event.preventDefault();
  action.run(event);
}

// ---------------------------------------------------------------- start

async function main() {
  document.addEventListener("keydown", onKey);
  $("start-form").addEventListener("submit", startExecution);
  $("commit").addEventListener("click", () => commit());
  $("commit-unsure").addEventListener("click", () => commit({ unsure: true }));
  $("failure").addEventListener("click", markFailure);
  $("undo").addEventListener("click", undo);
  $("skip").addEventListener("click", skip);
  $("resample").addEventListener("click", resample);
  $("more").addEventListener("click", simulateMore);
  $("simulate-pick").addEventListener("click", simulatePick);
  $("help-button").addEventListener("click", toggleHelp);
  await loadTasks();
  await setupIdentity($("identity"), () => listResumable());
  listResumable();
  render();
  const params = new URLSearchParams(location.search);
  if (params.get("execution")) {
    const step = params.get("step");
    await openExecution(params.get("execution"), step === null ? null : Number(step));
  }
  document.body.dataset.ready = "1";
}

main();
