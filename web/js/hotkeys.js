// Configurable keyboard shortcuts (issue 20). A page declares its actions with their default keys;
// the labeller may rebind any of them in the page's shortcuts dialog. Bindings are stored per page in
// localStorage: a setting of this browser, as the chosen task is.
//
// A binding is the event's `key` ("j", "?", "ArrowDown", " "), prefixed "Shift+" only for keys whose
// name does not already say Shift (so "Shift+Enter", but "?" rather than "Shift+/"). A key bound
// without Shift also answers its Shift form unless that is bound itself: the scrub action reads
// `event.shiftKey` to step ten frames.

import { el } from "./api.js";

const NAMES = { " ": "Space", ArrowDown: "↓", ArrowUp: "↑", ArrowLeft: "←", ArrowRight: "→", Enter: "Enter" };
const NEVER_BOUND = new Set(["Escape", "Tab", "Shift", "Control", "Alt", "Meta", "CapsLock"]);

export function bindingOf(event) {
  const printable = event.key.length === 1 && event.key !== " ";
  return event.shiftKey && !printable && event.key !== "Shift" ? `Shift+${event.key}` : event.key;
}

export function keyLabel(binding) {
  return binding.split("+").map((part) => (part === "Shift" ? "⇧" : NAMES[part] ?? part)).join("");
}

export class Hotkeys {
  // actions: [{ id, label, keys: [default bindings], run(event) }]; reserved: bindings the page
  // handles itself (e.g. the digits that pick a candidate), which no action may take.
  constructor(page, actions, { reserved = [] } = {}) {
    this.storageKey = `knotlab.keys.${page}`;
    this.actions = actions;
    this.reserved = new Set(reserved);
    this.keys = this.load();
  }

  load() {
    const defaults = Object.fromEntries(this.actions.map((a) => [a.id, [...a.keys]]));
    try {
      const saved = JSON.parse(localStorage.getItem(this.storageKey) ?? "{}");
      for (const [id, keys] of Object.entries(saved)) {
        if (id in defaults && Array.isArray(keys) && keys.every((k) => typeof k === "string")) defaults[id] = keys;
      }
    } catch { /* a damaged setting: the defaults */ }
    return defaults;
  }

  save() {
    const changed = Object.fromEntries(this.actions.filter((a) => String(this.keys[a.id]) !== String(a.keys))
      .map((a) => [a.id, this.keys[a.id]]));
    localStorage.setItem(this.storageKey, JSON.stringify(changed));
  }

  // The action an event triggers, or null.
  actionFor(event) {
    const binding = bindingOf(event);
    const find = (b) => this.actions.find((a) => this.keys[a.id].includes(b));
    return find(binding) ?? (binding.startsWith("Shift+") ? find(binding.slice(6)) : null) ?? null;
  }

  // Make `binding` the only key of action `id`; an Error names the conflict, and nothing changes.
  rebind(id, binding) {
    if (NEVER_BOUND.has(binding.replace(/^Shift\+/, ""))) throw new Error(`${keyLabel(binding)} cannot be a shortcut`);
    if (this.reserved.has(binding)) throw new Error(`${keyLabel(binding)} is taken by the page itself`);
    const owner = this.actions.find((a) => a.id !== id && this.keys[a.id].includes(binding));
    if (owner) throw new Error(`${keyLabel(binding)} is already “${owner.label}”`);
    this.keys[id] = [binding];
    this.save();
  }

  reset() {
    localStorage.removeItem(this.storageKey);
    this.keys = this.load();
  }

  kbds(id) {
    return this.keys[id].flatMap((b, i) => [...(i ? ["/"] : []), el("kbd", {}, keyLabel(b))]);
  }

  // A <dl> of the shortcuts (extra: [[<dt> children, text]] for keys the page handles itself).
  list(extra = []) {
    const rows = [...this.actions.map((a) => [this.kbds(a.id), a.label]), ...extra];
    return el("dl", {}, ...rows.map(([keys, text]) => el("div", {}, el("dt", {}, ...keys), el("dd", {}, text))));
  }

  // The rebinding table: a "change" button per action captures the next key (Escape cancels).
  editor(onChange = () => {}) {
    const message = el("p", { class: "hint", role: "status", "aria-live": "polite" });
    const shown = new Map(this.actions.map((a) => [a.id, el("span", { class: "keys", "data-action": a.id })]));
    const redraw = () => {
      for (const [id, span] of shown) span.replaceChildren(...this.kbds(id));
      onChange();
    };
    const rows = this.actions.map((action) => {
      const button = el("button", { type: "button", class: "small", "data-rebind": action.id }, "change");
      button.addEventListener("click", () => this.capture(action, button, message, redraw));
      return el("tr", {}, el("td", {}, action.label), el("td", {}, shown.get(action.id)), el("td", {}, button));
    });
    const reset = el("button", { type: "button", class: "small", id: "keys-reset" }, "Reset to defaults");
    reset.addEventListener("click", () => {
      this.reset();
      message.textContent = "default shortcuts restored";
      redraw();
    });
    for (const [id, span] of shown) span.replaceChildren(...this.kbds(id));
    return el("div", { class: "keys-editor" }, el("table", {}, el("tbody", {}, ...rows)), reset, message);
  }

  // The page's shortcut list (the <dl> in #shortcut-list; extra rows as for list()) and buttons drawn
  // now and after every rebinding; returns the toggle of the #help dialog, which holds the editor.
  helpDialog(extra = []) {
    const show = () => {
      document.querySelector("#shortcut-list dl").replaceWith(this.list(extra));
      this.labelButtons();
    };
    show();
    return () => {
      const dialog = document.getElementById("help");
      if (dialog.open) dialog.close();
      else {
        document.getElementById("help-body").replaceChildren(this.editor(show));
        dialog.showModal();
      }
    };
  }

  // Each action's button (action.button: an element id) shows and announces its current keys.
  labelButtons() {
    for (const action of this.actions) {
      const button = action.button && document.getElementById(action.button);
      if (!button) continue;
      button.setAttribute("aria-keyshortcuts", this.keys[action.id].map((b) => (b === " " ? "Space" : b)).join(" "));
      const hint = button.querySelector("kbd");
      if (hint) hint.textContent = this.keys[action.id].map(keyLabel).join("/");
    }
  }

  capture(action, button, message, done) {
    button.textContent = "press a key…";
    message.textContent = `the new key for “${action.label}” (Escape cancels)`;
    const onKey = (event) => {
      if (["Shift", "Control", "Alt", "Meta"].includes(event.key)) return; // wait for the key itself
      event.preventDefault();
      event.stopImmediatePropagation(); // the page must not act on it
      window.removeEventListener("keydown", onKey, true);
      button.textContent = "change";
      if (event.key === "Escape") { message.textContent = "unchanged"; return; }
      try {
        this.rebind(action.id, bindingOf(event));
        message.textContent = `“${action.label}” is now ${keyLabel(bindingOf(event))}`;
        done();
      } catch (error) {
        message.textContent = error.message;
      }
    };
    window.addEventListener("keydown", onKey, true);
  }
}
