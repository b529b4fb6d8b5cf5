// The API client shared by the pages: access, labeler handling, JSON requests, errors.
//
// Access (server/access.py): a token-mode server is opened once with its token in the fragment
// (/#token=..., as `knotlab serve` prints it; ?token=... works too). This module trades it for the
// session cookie (POST /api/session with the Bearer header: HttpOnly, SameSite=Strict) and drops it
// from the address bar; the token is kept nowhere else, and requests, event streams, downloads and
// the viser view all go with the cookie. Without a valid session every page shows how to get one.
// Labeler: ?labeler=... or the last one chosen in this browser profile (localStorage), sent as the
// X-Knotlab-Labeler header.

const LABELER_KEY = "knotlab.labeler";

const params = new URLSearchParams(location.search);
if (params.get("labeler")) localStorage.setItem(LABELER_KEY, params.get("labeler"));

function takeTokenFromUrl() {
  const url = new URL(location.href);
  const hash = new URLSearchParams(url.hash.replace(/^#/, ""));
  const token = hash.get("token") || url.searchParams.get("token");
  if (!token) return null;
  hash.delete("token");
  url.searchParams.delete("token");
  url.hash = hash.toString();
  history.replaceState(null, "", url); // out of the address bar, history and shared links
  return token;
}

/** Resolves once a token from the URL (if any) has been exchanged for the session cookie. */
export const sessionReady = (async () => {
  const token = takeTokenFromUrl();
  if (!token) return;
  try {
    const response = await fetch("/api/session", { method: "POST", headers: { Authorization: `Bearer ${token}` } });
    if (!response.ok) {
      const data = await response.json().catch(() => ({}));
      showAuthNeeded(data.detail ?? `${response.status} ${response.statusText}`);
    }
  } catch (error) {
    showServerDown(`the server cannot be reached (${error.message})`);
  }
})();

/** Token mode without a (valid) session: replace the page's content by how to get in. */
export function showAuthNeeded(detail) {
  if (document.getElementById("auth-needed")) return;
  document.body.dataset.auth = "required";
  const box = el("section", { id: "auth-needed", class: "auth-needed", role: "alert" },
    el("h2", {}, "This knotlab server needs its access token"),
    el("p", {}, "Open the address that ", el("code", {}, "knotlab serve"), " printed when it started: it ends in ",
      el("code", {}, "#token=…"), ". Or add ", el("code", {}, "#token=<the server's token>"), " to this page's address and press Enter."),
    el("p", { class: "hint" }, `(${detail})`));
  const header = document.querySelector("body > header");
  if (header) header.after(box);
  else document.body.prepend(box);
}

// A token typed into the fragment of an open page: start over with it.
window.addEventListener("hashchange", () => {
  if (new URLSearchParams(location.hash.replace(/^#/, "")).get("token")) location.reload();
});

/** The red "server cannot be reached" line; cleared by the next answer from the server. */
function showServerDown(message) {
  say(message, "error");
  document.body.dataset.server = "down";
}

function serverUp() {
  if (document.body.dataset.server !== "down") return;
  delete document.body.dataset.server;
  const box = document.getElementById("status");
  if (box && box.dataset.kind === "error" && /cannot be reached/.test(box.textContent)) {
    box.textContent = "";
    delete box.dataset.kind;
  }
}

export function labeler() {
  return localStorage.getItem(LABELER_KEY);
}

export function setLabeler(name) {
  if (name) localStorage.setItem(LABELER_KEY, name);
  else localStorage.removeItem(LABELER_KEY);
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
  }
}

function headers(extra = {}) {
  const h = { ...extra };
  const who = labeler();
  if (who) h["X-Knotlab-Labeler"] = who;
  return h;
}

/** A URL with the labeler (and ``extra``) as query parameters: for links, downloads, EventSource
 * (which cannot send headers). Access goes with the session cookie, never in the URL. */
export function authUrl(path, extra = {}) {
  const url = new URL(path, location.origin);
  const who = labeler();
  if (who && !url.searchParams.has("labeler")) url.searchParams.set("labeler", who);
  for (const [k, v] of Object.entries(extra)) if (v !== undefined && v !== null) url.searchParams.set(k, v);
  return url.toString();
}

export async function request(method, path, body, { signal } = {}) {
  await sessionReady;
  const init = { method, headers: headers(), signal, credentials: "same-origin" };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (error) {
    if (error.name === "AbortError") throw error;
    document.body.dataset.server = "down";
    throw new ApiError(0, `the server cannot be reached (${error.message})`);
  }
  serverUp();
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = text;
  }
  if (!response.ok) {
    const detail = data && typeof data === "object" && data.detail ? data.detail : `${response.status} ${response.statusText}`;
    if (response.status === 401) showAuthNeeded(detail);
    throw new ApiError(response.status, detail);
  }
  return data;
}

export const get = (path, opts) => request("GET", path, undefined, opts);
export const post = (path, body, opts) => request("POST", path, body ?? {}, opts);

/** Every item of a paged listing (``Page`` responses), following offsets. */
export async function getAll(path, { pageSize = 500, max = 10000 } = {}) {
  const items = [];
  for (let offset = 0; offset < max; offset += pageSize) {
    const sep = path.includes("?") ? "&" : "?";
    const page = await get(`${path}${sep}limit=${pageSize}&offset=${offset}`);
    items.push(...page.items);
    if (items.length >= page.total || page.items.length === 0) break;
  }
  return items;
}

/** Small DOM helper: el("td", {class: "x", onclick}, "text", child, ...). */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (v === true) node.setAttribute(k, "");
    else node.setAttribute(k, v);
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

/** Show a transient message in the page's status line (role=status, so screen readers hear it). */
export function say(message, kind = "info") {
  const box = document.getElementById("status");
  if (!box) return;
  box.textContent = message;
  box.dataset.kind = kind;
  clearTimeout(say.timer);
  if (kind !== "error") say.timer = setTimeout(() => { if (box.textContent === message) box.textContent = ""; }, 6000);
}

/**
 * The labeler picker in the page header: a <select> of registered labelers plus "register new".
 * Calls onChange(name) when the labeler changes (and once at start if one is chosen).
 */
export async function setupIdentity(container, onChange = () => {}) {
  const select = el("select", { id: "labeler-select", "aria-label": "Labeler" });
  const label = el("label", { for: "labeler-select" }, "Labeler ");
  container.replaceChildren(label, select);
  async function refresh() {
    let names = [];
    try {
      names = (await getAll("/api/labelers")).map((l) => l.name);
    } catch (error) {
      say(`labelers: ${error.message}`, "error");
    }
    const current = labeler();
    select.replaceChildren(
      el("option", { value: "" }, "— choose —"),
      ...names.map((n) => el("option", { value: n, selected: n === current }, n)),
      el("option", { value: "__new__" }, "register new…"),
    );
    if (current && !names.includes(current)) select.value = "";
  }
  select.addEventListener("change", async () => {
    if (select.value === "__new__") {
      const name = (prompt("New labeler name (letters, digits, _ . -)") || "").trim();
      if (name) {
        try {
          await post("/api/labelers", { name });
          say(`registered labeler ${name}`);
        } catch (error) {
          if (error.status !== 409) { say(error.message, "error"); await refresh(); return; }
        }
        setLabeler(name);
      }
      await refresh();
    } else {
      setLabeler(select.value || null);
    }
    onChange(labeler());
  });
  await refresh();
  if (labeler() && select.value === labeler()) onChange(labeler());
  return { refresh, select };
}

export function fmtTime(iso) {
  if (!iso) return "";
  const d = new Date(iso.endsWith("Z") || iso.includes("+") ? iso : `${iso}Z`);
  return d.toLocaleString(undefined, { dateStyle: "short", timeStyle: "medium" });
}

export function pct(x, digits = 0) {
  return x === null || x === undefined ? "—" : `${(100 * x).toFixed(digits)}%`;
}
