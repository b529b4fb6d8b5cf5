// What the 3-D view shows beside the rope, as the labeller chooses it: the current cloud, the chosen
// candidate's demonstration cloud, that cloud warped onto the current rope, and the warped gripper
// paths (POST /api/viewer/layers, per view key; the choice is kept in this browser). And a message
// over the view until the server says the view shows a state, so the view is never dark without a word.

import { post } from "./api.js";

const STORE = "knotlab.layers";

export class ViewLayers {
  // The label page's elements: the checkboxes (data-layer="current_cloud", ...) and the message.
  static onPage() {
    const $ = (id) => document.getElementById(id);
    return new ViewLayers({ group: $("layers"), message: $("viewer-message"), placeholder: $("viewer-placeholder") });
  }

  constructor({ group, message, placeholder }) {
    Object.assign(this, { group, message, placeholder });
    this.viewKey = null;
    this.token = 0;
    this.detail = ""; // a second line under the message (e.g. the simulations' progress)
    this.boxes = [...group.querySelectorAll("input[data-layer]")];
    const saved = JSON.parse(localStorage.getItem(STORE) ?? "{}");
    for (const box of this.boxes) {
      if (typeof saved[box.dataset.layer] === "boolean") box.checked = saved[box.dataset.layer];
      box.addEventListener("change", () => { this.save(); this.send(); });
    }
  }

  chosen() {
    return Object.fromEntries(this.boxes.map((box) => [box.dataset.layer, box.checked]));
  }

  save() {
    localStorage.setItem(STORE, JSON.stringify(this.chosen()));
  }

  /** Tell the view what to show; the answer says whether it shows a state yet (null: not connected). */
  async send() {
    if (!this.viewKey) return null;
    try {
      return await post("/api/viewer/layers", { view_key: this.viewKey, layers: this.chosen() });
    } catch (error) {
      if (error.status !== 404) console.warn(`layers: ${error.message}`);
      return null;
    }
  }

  /** After the page's viewer is (re)bound: ``viser`` is GET /api/viewer's answer. Shows the message
   * until the view has drawn the execution's state, applying the chosen layers once it is connected. */
  async watch(viser) {
    const token = ++this.token;
    const enabled = Boolean(viser?.enabled && viser.view_key);
    this.group.hidden = !enabled; // the 2-D fallback has no layers
    if (!enabled) { this.show(null); return; }
    this.viewKey = viser.view_key;
    this.show("Loading the 3-D view…");
    for (let attempt = 0; token === this.token; attempt++) {
      const answer = await this.send();
      if (token !== this.token) return;
      if (answer?.n_drawn) { this.show(null); return; }
      if (answer && attempt > 20) this.show("The 3-D view has no rope state to show.");
      if (attempt > 600) { this.show("The 3-D view did not connect: reload the page."); return; }
      await new Promise((resolve) => setTimeout(resolve, Math.min(250 * (attempt + 1), 1000)));
    }
  }

  /** The message over the view (null hides it). */
  show(text) {
    if (text !== undefined) this.text = text;
    this.message.hidden = !this.text;
    if (this.placeholder) this.placeholder.hidden = Boolean(this.text); // one text at a time
    this.message.replaceChildren(this.text ?? "", ...(this.detail ? [document.createElement("br"), this.detail] : []));
    document.body.dataset.viewer = this.text ? "waiting" : "drawn";
  }

  /** A second line under the message while it shows. */
  setDetail(text) {
    if (text === this.detail) return;
    this.detail = text;
    if (this.text) this.show();
  }
}
