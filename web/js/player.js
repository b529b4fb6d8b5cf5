// Replay of a candidate: the viser view (an <iframe> of the app's viser server, this page's own
// client scene) plus the play / pause / scrub controls under it. A candidate whose loose knot is the
// goal replays the action, then the pull test (frames from ``pull_from`` on; ``part`` says which).
//
// The timeline is kept here (frame index, playing, speed) and the viewer is told what to show:
//   - viser: the server's viewer endpoints bind this page's viser client to the execution and play
//     the candidate (play / pause / seek);
//   - fallback (no viser on this server): a top-down canvas drawing of the replay (rope + both
//     grippers) from the replay endpoint, so labelling never stops.

import { el, get, post } from "./api.js";

const GRIPPER_COLORS = ["#e0457b", "#2f9be0"]; // l, r

export class Player {
  // The player of a page with the label page's replay controls (label.html, review.html share the ids).
  static onPage() {
    const $ = (id) => document.getElementById(id);
    return new Player({
      frameLabel: $("frame-label"), part: $("replay-part"), scrub: $("scrub"), playButton: $("play"),
      speed: $("speed"), viewer: $("viewer"), placeholder: $("viewer-placeholder"),
    });
  }

  constructor({ frameLabel, part, scrub, playButton, speed, viewer, placeholder }) {
    Object.assign(this, { frameLabel, part, scrub, playButton, speedSelect: speed, viewerBox: viewer, placeholder });
    this.replay = null; // {n_frames, time, rope, gripper_hmats, opening, pull_from}
    this.frame = 0;
    this.clock = 0; // replay time (s) while playing
    this.playing = false;
    this.viser = null; // {url, client, ...} from GET /api/viewer
    this.iframe = null;
    this.canvas = null;
    this.current = null; // {execution, step, segment}
    this.token = 0;
    this.lastTick = 0;
    this.lastSync = 0;
    playButton.addEventListener("click", () => this.toggle());
    scrub.addEventListener("input", () => { this.pause(); this.seek(Number(scrub.value)); });
    this.tick = this.tick.bind(this);
    window.addEventListener("resize", () => this.draw());
  }

  get speed() {
    return Number(this.speedSelect.value) || 1;
  }

  // ------------------------------------------------------------ the viewer

  async bind(execution) {
    // One view key per tab: this page's own viser scene (GET /api/viewer binds it by URL).
    let key = sessionStorage.getItem("knotlab.view");
    if (!key) {
      key = `v${Math.random().toString(36).slice(2, 12)}`;
      sessionStorage.setItem("knotlab.view", key);
    }
    if (this.viser && this.viser.execution_id === execution) return;
    if (this.iframe && this.viser?.enabled && this.viser.view_key === key) {
      // The next execution on this page: rebind the loaded viser view rather than reload it.
      try {
        await post("/api/viewer/bind", { execution_id: execution, view_key: key });
        this.viser = { ...this.viser, execution_id: execution };
        return;
      } catch {
        // its client is not connected (yet): load the view afresh below
      }
    }
    try {
      this.viser = await get(`/api/viewer?execution=${execution}&view=${key}`);
    } catch {
      this.viser = { enabled: false };
    }
    if (this.viser.enabled && this.viser.url) {
      if (!this.iframe) {
        this.iframe = el("iframe", { id: "viser-frame", title: "3-D view of the rope (viser)", allow: "fullscreen" });
        this.iframe.tabIndex = -1; // keep keyboard focus on the page: its shortcuts drive labelling
        (this.canvas ?? this.placeholder).replaceWith(this.iframe);
        this.canvas = null;
      }
      this.iframe.src = this.viser.url; // a path on this app: the cookie goes with it, no token in it
      // Its viser client connects a moment later: a replay already chosen is shown there once it has.
      if (this.current && this.replay) this.retryShow(this.token);
    } else if (!this.canvas && !this.iframe) {
      this.canvas = el("canvas", { id: "replay-canvas", role: "img", "aria-label": "Top-down view of the candidate's replay" });
      this.placeholder.replaceWith(this.canvas);
    }
  }

  /** Show the current candidate in this page's viser view; false if its client is not connected. */
  async showInViewer(token) {
    if (!this.viser?.enabled || !this.current || token !== this.token) return true; // nothing to show there
    const { execution, step, segment } = this.current;
    try {
      await post("/api/viewer/play", { execution_id: execution, view_key: this.viser.view_key, step, segment });
    } catch (error) {
      if (error.status === 404 || error.status === 503) return false; // not connected (yet)
      console.warn(`viewer show: ${error.message}`);
      return true;
    }
    if (token !== this.token) return true;
    // The viewer starts the replay at frame 0, playing: bring it to where the page's timeline is.
    const frame = Math.round(this.frame);
    if (frame > 0 || !this.playing) {
      const target = { execution_id: execution, view_key: this.viser.view_key };
      await post("/api/viewer/control", { ...target, action: "seek", frame }).catch(() => null);
      if (this.playing) await post("/api/viewer/control", { ...target, action: "resume", frame: null }).catch(() => null);
    }
    return true;
  }

  /** The view's URL may have changed (a server restarted without a token signs views with a new
   * secret, so its viser client cannot reconnect): ask again, and reload the view if it did. */
  async refreshView() {
    if (!this.iframe || !this.viser?.enabled || this.viser.execution_id === null || this.viser.execution_id === undefined) return;
    let info;
    try {
      info = await get(`/api/viewer?execution=${this.viser.execution_id}&view=${this.viser.view_key}`);
    } catch {
      return;
    }
    if (info.enabled && info.url && info.url !== this.viser.url) {
      this.viser = info;
      this.iframe.src = info.url;
    }
  }

  /** A page that opens on an already simulated candidate (deep link, resume) picks it before its viser
   * client has connected: keep showing it until the client is there (or another candidate is chosen). */
  async retryShow(token) {
    if (this.retrying === token) return;
    this.retrying = token;
    try {
      for (let attempt = 0; attempt < 120 && token === this.token; attempt++) {
        if (attempt % 20 === 8) await this.refreshView(); // still no client after a few seconds
        if (await this.showInViewer(token)) return;
        await new Promise((resolve) => setTimeout(resolve, Math.min(250 * (attempt + 1), 1000)));
      }
    } finally {
      if (this.retrying === token) this.retrying = null;
    }
  }

  async viewerCall(action, body) {
    // The viewer endpoints (server/routes/viewer.py): play a candidate, then pause / resume / seek.
    if (!this.viser || !this.viser.enabled || !this.current) return null;
    const target = { execution_id: this.current.execution, view_key: this.viser.view_key };
    try {
      const control = { play: "resume", pause: "pause", seek: "seek" }[action];
      if (!control) return null;
      return await post("/api/viewer/control", { ...target, action: control, frame: body.frame ?? null });
    } catch (error) {
      console.warn(`viewer ${action}: ${error.message}`);
      return null;
    }
  }

  // ------------------------------------------------------------ timeline

  /** No candidate playing: show ``still`` (the current state: {nodes, cloud}) if given. */
  clear(still = null) {
    this.pause();
    this.token++;
    this.still = still;
    this.replay = null;
    this.current = null;
    this.frame = 0;
    delete document.body.dataset.replay;
    this.scrub.max = 0;
    this.scrub.value = 0;
    this.scrub.disabled = true;
    this.frameLabel.textContent = "—";
    this.showPart();
    this.draw();
  }

  async playCandidate({ execution, step, segment, loadReplay }) {
    const token = ++this.token;
    this.pause();
    this.current = { execution, step, segment };
    // Until the new replay is here the controls act on nothing (never on the previous candidate's);
    // a key pressed meanwhile cancels the automatic start.
    this.replay = null;
    this.autoplay = true;
    delete document.body.dataset.replay;
    this.frameLabel.textContent = "loading…";
    this.showPart();
    let replay = null;
    try {
      replay = await loadReplay();
    } catch (error) {
      this.frameLabel.textContent = `no replay (${error.message})`;
      return;
    }
    if (token !== this.token) return; // another candidate was selected meanwhile
    this.replay = replay;
    this.frame = 0;
    this.scrub.max = Math.max(0, replay.n_frames - 1);
    this.scrub.value = 0;
    this.scrub.disabled = replay.n_frames < 2;
    document.body.dataset.replay = segment;
    const shown = await this.showInViewer(token);
    if (token !== this.token) return;
    this.show();
    if (this.autoplay) this.play();
    if (!shown) this.retryShow(token); // the viser client is still connecting
  }

  /** Whether this candidate's replay is loaded (or loading). */
  isShowing({ execution, step, segment }) {
    const c = this.current;
    return Boolean(c && c.execution === execution && c.step === step && c.segment === segment);
  }

  toggle() {
    this.autoplay = false;
    if (this.playing) this.pause();
    else this.play();
  }

  play() {
    if (!this.replay) return;
    if (this.frame >= this.replay.n_frames - 1) this.frame = 0;
    this.playing = true;
    this.clock = this.timeAt(this.frame);
    this.playButton.textContent = "❚❚ Pause";
    this.playButton.setAttribute("aria-pressed", "true");
    this.lastTick = performance.now();
    this.viewerCall("play", { ...this.current, frame: Math.round(this.frame), speed: this.speed });
    requestAnimationFrame(this.tick);
    this.show();
  }

  pause() {
    if (this.playing) this.viewerCall("pause", { ...this.current, frame: Math.round(this.frame) });
    this.playing = false;
    this.playButton.textContent = "▶ Play";
    this.playButton.setAttribute("aria-pressed", "false");
  }

  step(delta) {
    this.autoplay = false;
    if (!this.replay) return;
    this.pause();
    this.seek(Math.round(this.frame) + delta);
  }

  seek(frame) {
    this.autoplay = false;
    if (!this.replay) return;
    this.pause();
    const last = this.replay.n_frames - 1;
    this.frame = Math.max(0, Math.min(last, frame === Infinity ? last : frame));
    this.viewerCall("seek", { ...this.current, frame: Math.round(this.frame) });
    this.show();
  }

  hasTimes() {
    const t = this.replay?.time;
    return Boolean(t && t.length === this.replay.n_frames && t.length > 1);
  }

  timeAt(frame) {
    return this.hasTimes() ? this.replay.time[Math.round(frame)] : frame / 20;
  }

  tick(now) {
    if (!this.playing || !this.replay) return;
    const dt = (now - this.lastTick) / 1000;
    this.lastTick = now;
    // Replays are subsampled to a few dozen frames of a motion lasting several seconds, not evenly
    // (the pull's frames are closer): play them by their times, real time times the chosen speed,
    // as the viser view does.
    this.clock += dt * this.speed;
    if (this.hasTimes()) {
      const t = this.replay.time;
      let i = Math.max(0, Math.floor(this.frame));
      while (i + 1 < t.length && t[i + 1] <= this.clock) i++;
      this.frame = i;
    } else {
      this.frame = this.clock * 20;
    }
    const last = this.replay.n_frames - 1;
    if (this.frame >= last) {
      this.frame = last;
      this.show();
      this.pause();
      return;
    }
    this.show();
    requestAnimationFrame(this.tick);
  }

  show() {
    if (!this.replay) return;
    const i = Math.round(this.frame);
    this.scrub.value = i;
    const t = this.replay.time?.[i];
    this.frameLabel.textContent = `${i + 1}/${this.replay.n_frames}${t !== undefined ? ` · ${t.toFixed(1)} s` : ""}`;
    document.body.dataset.frame = String(i);
    this.showPart(i);
    this.draw();
  }

  /** Which part of the replay frame ``i`` shows: the action or the pull test (only said for a
   * replay that has a pull). */
  showPart(i = null) {
    if (!this.part) return;
    const from = this.replay?.pull_from ?? null;
    if (from === null || i === null) {
      this.part.textContent = "";
      this.part.removeAttribute("title");
      delete this.part.dataset.part;
      return;
    }
    const pulling = i >= from;
    this.part.textContent = pulling ? "pull test" : "action";
    this.part.dataset.part = pulling ? "pull" : "action";
    this.part.title = `frames 1–${from}: the action; ${from + 1}–${this.replay.n_frames}: the pull test (both ends pulled apart)`;
  }

  // ------------------------------------------------------------ canvas fallback

  draw() {
    const canvas = this.canvas;
    if (!canvas) return;
    const rect = canvas.getBoundingClientRect();
    const w = Math.max(100, Math.floor(rect.width));
    const h = Math.max(100, Math.floor(rect.height));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    const g = canvas.getContext("2d");
    g.fillStyle = "#20242a";
    g.fillRect(0, 0, w, h);
    const source = this.replay ?? (this.still?.nodes?.length ? { rope: [this.still.nodes] } : null);
    if (!source) return;
    const i = this.replay ? Math.round(this.frame) : 0;
    const rope = source.rope[i];
    // Fit all frames' rope points (x, y) into the canvas, same scale on both axes.
    if (!this.bounds || this.bounds.source !== source.rope) {
      let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
      for (const f of source.rope) for (const p of f) { x0 = Math.min(x0, p[0]); x1 = Math.max(x1, p[0]); y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]); }
      this.bounds = { source: source.rope, x0, x1, y0, y1 };
    }
    const b = this.bounds;
    const s = 0.85 * Math.min(w / Math.max(b.x1 - b.x0, 0.05), h / Math.max(b.y1 - b.y0, 0.05));
    const cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
    const px = (p) => [w / 2 + s * (p[0] - cx), h / 2 - s * (p[1] - cy)];
    g.lineWidth = Math.max(3, s * 0.02);
    g.lineCap = "round";
    g.lineJoin = "round";
    g.strokeStyle = "#f2c14e";
    g.beginPath();
    rope.forEach((p, k) => { const [x, y] = px(p); if (k) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke();
    (this.replay?.gripper_hmats?.[i] ?? []).forEach((hmat, gi) => {
      const [x, y] = px([hmat[0][3], hmat[1][3]]);
      const open = this.replay?.opening?.[i]?.[gi] ?? 0;
      g.fillStyle = GRIPPER_COLORS[gi % 2];
      g.beginPath();
      g.arc(x, y, open > 0.01 ? 9 : 6, 0, 2 * Math.PI);
      g.fill();
    });
  }
}
