// The API client shared by the pages: token and labeler handling, JSON requests, errors.
//
// Token: opened as ?token=..., kept in this tab's sessionStorage (never in localStorage: a shared
// machine must not keep it). Labeler: ?labeler=... or the last one chosen in this browser profile
// (localStorage), sent as the X-Knotlab-Labeler header.

const TOKEN_KEY = "knotlab.token";
const LABELER_KEY = "knotlab.labeler";

const params = new URLSearchParams(location.search);
if (params.get("token")) sessionStorage.setItem(TOKEN_KEY, params.get("token"));
if (params.get("labeler")) localStorage.setItem(LABELER_KEY, params.get("labeler"));

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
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
  const t = token();
  if (t) h.Authorization = `Bearer ${t}`;
  const who = labeler();
  if (who) h["X-Knotlab-Labeler"] = who;
  return h;
}

/** A URL with the token (and labeler) as query parameters: for links, downloads, EventSource. */
export function authUrl(path, extra = {}) {
  const url = new URL(path, location.origin);
  const t = token();
  if (t) url.searchParams.set("token", t);
  const who = labeler();
  if (who && !url.searchParams.has("labeler")) url.searchParams.set("labeler", who);
  for (const [k, v] of Object.entries(extra)) if (v !== undefined && v !== null) url.searchParams.set(k, v);
  return url.toString();
}

export async function request(method, path, body, { signal } = {}) {
  const init = { method, headers: headers(), signal };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (error) {
    if (error.name === "AbortError") throw error;
    throw new ApiError(0, `the server cannot be reached (${error.message})`);
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = text;
  }
  if (!response.ok) {
    const detail = data && typeof data === "object" && data.detail ? data.detail : `${response.status} ${response.statusText}`;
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
