// The 3D replay: viser's own client (served at /viewer/) playing a .viser recording in an
// iframe, with the PAGE as its one clock.
//
// The client has no API for the page, but it is served from the same origin, so the page
// reaches into its DOM (viser 1.1.1, pinned in requirements/): once a recording is loaded
// its playback bar holds a time field and a slider (role=slider, aria-valuemax = the
// recording's length). Later recordings are fed to the same client (viser_feed.js).
// The page hides that bar and viser's notifications (the "Software WebGL rendering"
// notice would cover the replay on every machine without a GPU), and drives the replay
// itself: every animation frame it sets the time field, which makes the client show that
// moment (and keeps the client paused, so its own clock never runs). So the page's clock,
// timeline, slow motion and force-plot playhead are the only ones, and always agree.

import { ClientFeed, FeedUnavailable, parseViewerUrl } from "./viser_feed.js";

// Used only when a replay's view (sim.replay.replay_view) cannot be had: typical views of
// a static trial and of a pair, from the person's right, the robot on the right.
const DEFAULT_CAMERAS = {
  single: { position: [0.0, 1.5, 1.6], look_at: [0.6, 0.0, 1.2], up: [0, 0, 1], fov_rad: 0.5585 },
  pair: { position: [-1.35, 4.8, 2.2], look_at: [0.6, 0.0, 0.9], up: [0, 0, 1], fov_rad: 0.5585 },
};
// a client that has not loaded its recording by then is given up for a fresh one
const START_TIMEOUT_MS = 30_000;
const HIDE_CSS = `
  [data-handover-hidden] { display: none !important; }
  .mantine-Notifications-root { display: none !important; }
`;

export function viewerUrl(replayUrl, camera, kind = "single") {
  const cam = camera || DEFAULT_CAMERAS[kind] || DEFAULT_CAMERAS.single;
  const q = [
    `playbackPath=${encodeURIComponent(replayUrl)}`,
    `initialCameraPosition=${cam.position.join(",")}`,
    `initialCameraLookAt=${cam.look_at.join(",")}`,
    `initialCameraUp=${(cam.up || [0, 0, 1]).join(",")}`,
    "hideViserLogo",
  ];
  if (cam.fov_rad) q.push(`initialCameraFov=${cam.fov_rad}`);  // viser reads radians
  return `/viewer/?${q.join("&")}`;
}

/**
 * One iframe of viser's client: show a viewer URL, know when its recording is ready, seek.
 *
 * The client is started once (the iframe's first URL); every later URL is fed to the
 * running client (viser_feed.js), which takes tens of milliseconds where a start takes
 * seconds without a GPU. If the client cannot be fed (another viser version), each URL
 * starts a fresh client, as before.
 */
export class ViserView {
  constructor(iframe, onKey) {
    this.iframe = iframe;
    this.onKey = onKey;
    this.url = null;
    this.duration = null;  // the recording's length (s) once loaded
    this.loadedAt = null;
    this.starts = 0;  // clients started in this iframe
    this.feeds = 0;   // recordings fed to a running client
    this.feed = null;  // the running client's ClientFeed, once it has loaded
    this._startedUrl = null;
    this._startedAt = null;
    this._startFailed = false;
    this._input = null;
    this._waiters = [];
    this._poll = null;
    this._feedSeq = 0;
    iframe.addEventListener("load", () => this._attach());
  }

  load(url) {
    if (this.url === url) return;
    this.url = url;
    this.duration = null;
    if (this.feed) {
      this._feedTo(url);
    } else if (this._startedUrl === null || this._input !== null || this._startFailed
        || performance.now() - this._startedAt > START_TIMEOUT_MS) {
      this._start(url);
    }  // else a client is starting: it takes this URL once it has loaded (_find)
  }

  _start(url) {
    this._feedSeq += 1;  // a feed still on its way is not wanted any more
    this._startedUrl = url;
    this._startedAt = performance.now();
    this._startFailed = false;
    this._input = null;
    this.feed = null;
    this.starts += 1;
    this.iframe.src = url;
  }

  async _feedTo(url) {
    const seq = ++this._feedSeq;
    const wanted = () => seq === this._feedSeq;
    const feed = this.feed;
    const { path, camera } = parseViewerUrl(url);
    try {
      const data = await feed.decode(path);
      if (!wanted()) return;  // another URL came meanwhile: this one is not shown
      const duration = await feed.take(data, camera, wanted);
      if (duration === null || !wanted()) return;
      this.feeds += 1;
      this._loaded(duration);
    } catch (err) {
      if (!wanted()) return;
      if (err instanceof FeedUnavailable) {
        console.warn(`viser's client could not be fed ${path} (${err.message}); starting a new one`);
        this._start(url);
      } else {  // the download or its decoding failed: the view stays not ready (the page
        // says so and the rater can skip); the client stays for the next recording
        console.warn(`the replay ${path} could not be loaded (${err.message})`);
      }
    }
  }

  /** Decode the recording of `url` ahead, in the running client (if it can be fed). */
  prefetch(url) {
    if (this.feed) return this.feed.decode(parseViewerUrl(url).path).then(() => true);
    return Promise.resolve(false);
  }

  get ready() { return this.duration !== null; }

  /** Resolves once the recording is loaded (immediately if it is). */
  whenReady() {
    if (this.ready) return Promise.resolve(this);
    return new Promise((resolve) => { this._waiters.push(resolve); });
  }

  _doc() {
    try { return this.iframe.contentDocument; } catch { return null; }
  }

  _attach() {
    const doc = this._doc();
    const win = this.iframe.contentWindow;
    if (!doc || !win) return;
    if (!doc.getElementById("handover-style")) {
      const style = doc.createElement("style");
      style.id = "handover-style";
      style.textContent = HIDE_CSS;
      (doc.head || doc.documentElement).append(style);
    }
    // a client whose first download fails never loads: the next URL starts a fresh one
    // instead of waiting for it (viser's playback leaves the rejection unhandled)
    win.addEventListener("unhandledrejection", () => {
      if (this._input === null && this.iframe.contentWindow === win) this._startFailed = true;
    });
    if (!win.__handoverKeys) {
      win.__handoverKeys = true;
      // Capture phase, before the client's own window listener: Space must not start the
      // client's clock, and every key goes to the page.
      win.addEventListener("keydown", (event) => {
        if (!event.isTrusted) return;
        if (this.onKey) this.onKey(event);
        // a key the page used (an answer, pause, ...) must not also move viser's camera
        // (its controls listen for arrows and letters), nor start the client's own clock
        if (event.code === "Space" || event.defaultPrevented) event.stopImmediatePropagation();
      }, { capture: true });
    }
    clearInterval(this._poll);
    this._poll = setInterval(() => this._find(), 50);
  }

  _find() {
    const doc = this._doc();
    if (!doc) return;
    const slider = doc.querySelector("[role=slider][aria-valuemax]");
    if (!slider) return;
    if (!this._timeField(doc)) return;
    clearInterval(this._poll);
    const bar = slider.closest(".mantine-Paper-root");
    if (bar) bar.setAttribute("data-handover-hidden", "");
    this.feed = ClientFeed.attach(this.iframe.contentWindow, parseViewerUrl(this._startedUrl).path);
    if (this.url !== this._startedUrl) {  // another URL came while the client started
      if (this.feed) this._feedTo(this.url);
      else this._start(this.url);
      return;
    }
    this._loaded(parseFloat(slider.getAttribute("aria-valuemax")));
  }

  _timeField(doc) {
    this._input = [...doc.querySelectorAll("input")].find((i) => /^-?\d+(\.\d+)?$/.test(i.value)) || null;
    return this._input;
  }

  _loaded(duration) {
    this.duration = duration;
    this.loadedAt = performance.now();
    this._timeField(this._doc());
    this.seek(0);
    for (const resolve of this._waiters.splice(0)) resolve(this);
  }

  /** Show the moment t (s) of the recording; the client stays paused. */
  seek(t) {
    const input = this._input;
    if (!input) return;
    const setter = Object.getOwnPropertyDescriptor(
      this.iframe.contentWindow.HTMLInputElement.prototype, "value").set;
    setter.call(input, String(Math.round(t * 1000) / 1000));
    input.dispatchEvent(new this.iframe.contentWindow.Event("input", { bubbles: true }));
  }

  /** The client's own idea of the time (s): what the tests compare with the page's. */
  clientTime() {
    const doc = this._doc();
    const slider = doc && doc.querySelector("[role=slider][aria-valuenow]");
    return slider ? parseFloat(slider.getAttribute("aria-valuenow")) : null;
  }
}

/**
 * The page's clock over a recording: plays at 1x, at `slowRate` inside the slow windows
 * (recording time, e.g. around contact) when slow motion is on, loops at the end.
 *
 * `watchedTo`: how far the recording has played without a jump since it was shown; a
 * jump ahead (a click on the timeline) does not count as watching.
 * onTick({ time, duration, playing, slow, watchedTo }) runs every animation frame.
 */
export class ReplayClock {
  // Half speed around contact: slow enough to see the grasp and the release, and a rater
  // who watches each replay once can still answer about 10 a minute (at a quarter, the
  // contact alone took 3-4 s of every item).
  constructor({ onTick, slowRate = 0.5 } = {}) {
    this.onTick = onTick || (() => {});
    this.slowRate = slowRate;
    this.view = null;
    this.time = 0;
    this.duration = null;
    this.windows = [];
    this.slowMotion = true;
    this.playing = false;
    this.watchedTo = 0;
    this._last = null;
    this._frame = null;
  }

  /** Start playing `view` from 0 (once it is ready), slowed in `windows` [[t0, t1], ...]. */
  start(view, windows = []) {
    this.view = view;
    this.windows = windows;
    this.time = 0;
    this.watchedTo = 0;
    this.duration = view.ready ? view.duration : null;
    this.playing = true;
    this._last = null;
    cancelAnimationFrame(this._frame);
    this._frame = requestAnimationFrame((now) => this._step(now));
  }

  setWindows(windows) { this.windows = windows; }

  rateAt(t) {
    if (!this.slowMotion) return 1;
    return this.windows.some(([a, b]) => t >= a && t < b) ? this.slowRate : 1;
  }

  _step(now) {
    this._frame = requestAnimationFrame((n) => this._step(n));
    const view = this.view;
    if (!view || !view.ready) { this._last = now; this._emit(); return; }
    this.duration = view.duration;
    if (this._last !== null && this.playing) {
      // at most a second a frame (a hidden tab resumes without a jump); software
      // rendering without a GPU (3-10 frames/s here) drops frames but keeps real time
      const dt = Math.min(1.0, (now - this._last) / 1000);
      let t = this.time + dt * this.rateAt(this.time);
      const continuous = this.time <= this.watchedTo + 0.05;  // no jump ahead before this
      if (t >= this.duration) {
        if (continuous) this.watchedTo = this.duration;
        t = 0;
      } else if (continuous) this.watchedTo = Math.max(this.watchedTo, t);
      this.time = t;
    }
    this._last = now;
    view.seek(this.time);
    this._emit();
  }

  _emit() {
    this.onTick({ time: this.view && this.view.ready ? this.time : null, duration: this.duration,
      playing: this.playing, slow: this.rateAt(this.time) < 1, watchedTo: this.watchedTo });
  }

  toggle() { this.playing = !this.playing; this._emit(); return this.playing; }

  restart() { this.time = 0; this.playing = true; this._emit(); }

  /** Jump to t (s); playing on from there. A jump ahead is not watching. */
  jump(t) {
    if (this.duration === null) return;
    this.time = Math.max(0, Math.min(this.duration - 1e-3, t));
    this._emit();
  }

  stop() { cancelAnimationFrame(this._frame); this._frame = null; this.view = null; }
}

/**
 * The view on screen and a standby: the next replay, decoded ahead in the running client
 * while the current one plays, so moving on is a feed of a decoded recording (tens of
 * milliseconds), not a download and a client start.
 */
export class ReplayStage {
  constructor(iframe, onKey) {
    this.view = new ViserView(iframe, onKey);
    this.standby = new Standby(null, Promise.resolve(false));
  }

  /** Put `url` on screen; returns the view. */
  show(url) {
    this.view.load(url);
    return this.view;
  }

  /** Decode `url`'s recording ahead as the standby, unless it is on screen or held. */
  preload(url) {
    if (!url || this.view.url === url || this.standby.url === url) return;
    // a client still starting is fed once it has loaded (the first item's standby)
    this.standby = new Standby(url, this.view.whenReady().then(() => this.view.prefetch(url)));
  }
}

/** The next replay held ready: `url`, and whether its recording is decoded in the client. */
class Standby {
  constructor(url, decoding) {
    this.url = url;
    this.ready = false;
    this._done = decoding.then((ok) => { this.ready = ok; return this; }, () => this);
  }

  whenReady() { return this._done; }
}
