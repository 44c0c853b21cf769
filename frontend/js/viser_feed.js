// Feeding another recording to a viser client that is already running, so the station
// starts one client per page instead of one per item (docs/station.md#one-client).
//
// Starting viser's client costs seconds without a GPU (shader compilation and the first
// frames in software WebGL, on the page's own main thread, since the iframe is same-origin),
// and its playback reads the recording named in its URL only at start-up: viser 1.1.1 has
// no API for loading another. So this module reaches into the client's React state, which
// is ours to see because the client is served from our origin:
//
// - the playback component (`PlaybackInterface` in viser's client/src/FilePlayback.tsx) is
//   the fiber whose props hold `deserialize` and `reloadKey`; its `recording` state hook
//   (an object with `messages` and `durationSeconds`) is set through the hook's dispatch,
//   and its playback cursor (a ref holding `currentTime` and `currentIndex`) is rewound;
// - `deserialize` downloads the URL the client started with, so the window's `fetch` sends
//   that one download to the recording wanted instead, and viser's own decoder decodes it;
// - the camera goes through the viewer context (`initialCameraActions`, then
//   `resetCameraPose`), as the client applies its URL's camera at start-up.
//
// Every step checks that what it found has the shape it expects; if one does not (another
// viser version), `attach` or `play` fails and the caller starts a fresh client instead.
// The version is pinned in the lock files (requirements/), and tests/browser/test_station.py
// checks that a page starts one client for many items and that the client takes each one.

const CACHE_SIZE = 3;  // decoded recordings kept: the one on screen, the next, one spare
// a loaded machine can take seconds to commit; a fresh client would take longer still
const COMMIT_TIMEOUT_MS = 60_000;

/** The viewer URL's recording path and camera (the URL `viewer.viewerUrl` builds). */
export function parseViewerUrl(url) {
  const params = new URL(url, "http://x").searchParams;
  const vec = (name) => {
    const v = params.get(name);
    return v === null ? null : v.split(",").map(Number);
  };
  const fov = params.get("initialCameraFov");
  return {
    path: params.get("playbackPath"),
    camera: { position: vec("initialCameraPosition"), look_at: vec("initialCameraLookAt"),
      up: vec("initialCameraUp") || [0, 0, 1], fov_rad: fov === null ? null : Number(fov) },
  };
}

function walk(fiber, accept) {
  const stack = [fiber];
  while (stack.length) {
    const f = stack.pop();
    if (!f) continue;
    if (accept(f)) return f;
    if (f.sibling) stack.push(f.sibling);
    if (f.child) stack.push(f.child);
  }
  return null;
}

function hooks(fiber) {
  const out = [];
  for (let h = fiber.memoizedState; h; h = h.next) out.push(h);
  return out;
}

const isObject = (v) => typeof v === "object" && v !== null;
const isRecording = (v) => isObject(v) && Array.isArray(v.messages)
  && typeof v.durationSeconds === "number";
const isCursor = (v) => isObject(v) && isObject(v.current)
  && "currentTime" in v.current && "currentIndex" in v.current;

/** The running client is not what this module expects (another viser version, or a new
 * client in the same iframe): it cannot be fed, start a fresh one. Other errors (a download
 * or decoding that failed) leave the client as it is. */
export class FeedUnavailable extends Error {}

/** One running client (an iframe's window) that can be handed other recordings. */
export class ClientFeed {
  /** The feed of a client that has loaded `startPath`, or null if its internals are not
   * what this module expects. */
  static attach(win, startPath) {
    try {
      const feed = new ClientFeed(win, startPath);
      return feed._playback() && feed._viewer() ? feed : null;
    } catch {
      return null;
    }
  }

  constructor(win, startPath) {
    this.win = win;
    this.doc = win.document;  // a new client in the iframe has another document
    this.startPath = startPath;
    this.decoded = new Map();  // path -> promise of the decoded recording
    this._redirect = null;
    const realFetch = win.fetch.bind(win);
    win.fetch = (input, init) => {
      const to = this._redirect;
      if (to !== null && input === this.startPath) {
        this._redirect = null;
        return realFetch(to, init);
      }
      return realFetch(input, init);
    };
  }

  _alive() {
    if (this.win.document !== this.doc) throw new FeedUnavailable("the client was replaced");
  }

  _root() {
    const el = this.win.document.getElementById("root");
    const key = el && Object.keys(el).find((k) => k.startsWith("__reactContainer$"));
    if (!key) return null;
    const fiber = el[key];
    // the container keeps the HostRoot fiber it was created with; its FiberRoot knows the
    // tree on screen now
    return fiber.stateNode && fiber.stateNode.current ? fiber.stateNode.current : fiber;
  }

  _playback() {
    const root = this._root();
    const fiber = root && walk(root, (f) => isObject(f.memoizedProps)
      && typeof f.memoizedProps.deserialize === "function" && "reloadKey" in f.memoizedProps);
    if (!fiber) return null;
    const hs = hooks(fiber);
    const recording = hs.find((h) => isRecording(h.memoizedState) && h.queue && h.queue.dispatch);
    const cursor = hs.find((h) => isCursor(h.memoizedState));
    return recording && cursor ? { fiber, recording, cursor } : null;
  }

  _viewer() {
    const root = this._root();
    const fiber = root && walk(root, (f) => isObject(f.memoizedProps)
      && isObject(f.memoizedProps.value) && f.memoizedProps.value.initialCameraActions
      && f.memoizedProps.value.mutable);
    return fiber ? fiber.memoizedProps.value : null;
  }

  _found(what, value) {
    this._alive();
    if (!value) throw new FeedUnavailable(`viser's ${what} was not found`);
    return value;
  }

  /** The decoded recording at `path` (downloaded and decoded by viser's own code, once).
   * viser's download calls `fetch` before its first await, so the redirect is set and
   * cleared around that call alone, and downloads may run side by side. */
  decode(path) {
    if (this.decoded.has(path)) {
      const hit = this.decoded.get(path);
      this.decoded.delete(path);  // most recent last
      this.decoded.set(path, hit);
      return hit;
    }
    let run;
    try {
      const playback = this._found("playback component", this._playback());
      this._redirect = path;
      try {
        run = Promise.resolve(playback.fiber.memoizedProps.deserialize(() => {}));
      } finally {
        this._redirect = null;
      }
    } catch (err) {
      run = Promise.reject(err);
    }
    this.decoded.set(path, run);
    run.catch(() => { if (this.decoded.get(path) === run) this.decoded.delete(path); });
    while (this.decoded.size > CACHE_SIZE) this.decoded.delete(this.decoded.keys().next().value);
    return run;
  }

  /** Hand the client a decoded recording, from its start, seen by `camera`; resolves to
   * its length (s) once the client has taken it, or to null if `wanted()` turns false
   * first (another recording was asked for meanwhile). */
  async take(data, camera, wanted) {
    const playback = this._found("playback component", this._playback());
    // rewind the cursor: the next seek replays the new recording from its first message
    Object.assign(playback.cursor.memoizedState.current, { currentTime: 0, currentIndex: 0 });
    playback.recording.queue.dispatch(data);
    const t0 = performance.now();
    for (;;) {
      if (!wanted()) return null;
      const now = this._playback();
      if (now && now.recording.memoizedState === data) break;
      if (performance.now() - t0 > COMMIT_TIMEOUT_MS) {
        throw new FeedUnavailable("viser did not take the recording");
      }
      await new Promise((resolve) => { this.win.setTimeout(resolve, 4); });
    }
    if (camera.position && camera.look_at) {
      try {
        this.setCamera(camera);
      } catch (err) {  // the recording is shown; a camera left as it was is no reason to restart
        console.warn(`viser's camera could not be set (${err.message})`);
      }
    }
    return data.durationSeconds;
  }

  /** Point the client's camera as its URL parameters would at start-up (world frame, m;
   * vertical field of view in rad). A client whose camera controls have not mounted yet
   * applies the stored camera itself when they do (viser's CameraControls.tsx). */
  setCamera(camera) {
    const viewer = this._found("viewer context", this._viewer());
    const actions = viewer.initialCameraActions;
    actions.setPosition(camera.position, "url");
    actions.setLookAt(camera.look_at, "url");
    actions.setUp(camera.up, "url");
    if (camera.fov_rad) actions.setFov(camera.fov_rad, "url");
    const mutable = viewer.mutable.current;
    if (typeof mutable.resetCameraPose !== "function" || !mutable.camera) return;
    mutable.resetCameraPose(false);
    const cam = mutable.camera;
    // tan(fov / 2) = 0.5 film height / focal length, as the client sets it at start-up
    cam.setFocalLength((0.5 * cam.getFilmHeight()) / Math.tan(viewer.useInitialCamera.get().fov.value / 2));
    cam.updateProjectionMatrix();
    if (mutable.requestRender) mutable.requestRender();
  }
}
