// The rating station: asks the server what is next, shows it, sends the answer (retried
// with the same client id until the server acknowledges it), and moves on.
import { api, ApiError, newClientId, param, showError } from "./api.js";
import { store, logOut, upgradeStoredTokens } from "./store.js";
import { ReplayClock, ReplayStage, viewerUrl } from "./viewer.js";
import { forcePlot } from "./charts.js";

const $ = (id) => document.getElementById(id);
const sid = Number(param("session"));
// whose httpOnly cookie this page answers with (app/api/cookies.py)
const caller = `rater:${sid}`;
const errorBox = $("error");
const CHOICE_TEXT = { a: "A was better", b: "B was better", equal: "equal", cant_tell: "can't tell" };
const KEY_CHOICE = { ArrowLeft: "a", ArrowRight: "b", ArrowDown: "equal", ArrowUp: "cant_tell" };

let rater = null;
let config = null;
let current = null;  // the item on screen, with its client id and whether it was answered
let busy = false;    // an answer or an undo is on its way
let waitTimer = null;
let force = null;
let forceToken = 0;
let mine = 0;
const forceCache = new Map();  // force URL -> promise of its curve (prefetched for the next item)
const SLOW_MARGIN_S = 0.3;     // the contact phase is slowed from 0.3 s before contact ...
const SLOW_AFTER_S = 0.3;      // ... to 0.3 s after release
const FLASH_MS = 900;
const REPLAY_LOAD_TIMEOUT_MS = 30_000;
let loadTimer = null;
const HOLD_KEEP_MS = 20_000;  // well inside the server's hold (HOLD_SECONDS, 180 s by default)
let pendingPreload = null;  // { owner, url }: the next replay, loaded once `owner` is watched
let answeredAt = null;         // performance.now() of the last answer: the wait to the next replay
let answeredItem = null;       // the item that answer was for (its own replay is not the next one)
let inputAt = null;            // when the key or click being handled happened (its event's time)
window.__handoverTrace = [];   // [ms, what, detail]: the steps from an answer to the next replay
function trace(what, detail = "") {
  window.__handoverTrace.push([Math.round(performance.now()), what, detail]);
  if (window.__handoverTrace.length > 400) window.__handoverTrace.shift();
}

/** performance.now() of an input event: when it happened, not when a busy page handled it
 * (a key pressed in the replay's frame carries that frame's clock). */
function eventTime(event) {
  const w = event.view || window;
  return event.timeStamp + (w.performance.timeOrigin - performance.timeOrigin);
}
window.__handoverTimings = [];  // answer -> next replay playing (ms), read by `handover bench station`

const stage = new ReplayStage($("viewer"), onKey);
const clock = new ReplayClock({ onTick });
let timeline = { events: [], windows: [], watchUntil: null, gate: false };
let lastTickTime = null;
// For the browser tests and `handover bench station`: the clock and what is on screen.
window.__handoverStation = { clock, stage, timeline: () => timeline, item: () => current };
const sleep = (ms) => new Promise((resolve) => { setTimeout(resolve, ms); });

// ------------------------------------------------------------------ progress

function showProgress(p) {
  if (!p) return;
  $("p-batch").textContent = p.batch_index === null ? "–" : `${p.batch_index + 1} of ${p.n_batches}`;
  $("p-need").textContent = `${p.batch_need_feedback} of ${p.batch_trials}`;
  $("p-policy").textContent = p.policy_version < 0 ? "none yet" : `v${p.policy_version}`;
  const simulating = p.batch_trials - p.batch_finished;
  const busyText = p.refitting ? "Refitting: the robot is learning from the last batch…"
    : p.simulating ? `Simulating: ${simulating} trial(s) of this batch on their way…` : "";
  $("p-busy").textContent = busyText;
  $("p-busy").hidden = !busyText;
  $("progress").dataset.policy = String(p.policy_version);
  $("progress").dataset.need = String(p.batch_need_feedback);
  $("progress").dataset.batch = String(p.batch_index);
}

async function pollStatus() {
  try {
    const status = await api(`/api/sessions/${sid}`, { caller });
    config = status.config;
    $("session-name").textContent = status.name;
    showState(status.state);
    showProgress(status.progress);
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) forgetMe("the server no longer knows this rater");
  }
}

function showState(state) {
  const badge = $("session-state");
  badge.textContent = state;
  badge.className = `badge ${state}`;
  badge.hidden = false;
}

// While the rater is on an item, ask for it again now and then: the server answers with the
// same item and keeps it held for this rater (served when it first was), so a slow watch
// or a long think never lets the hold lapse and the item go to someone else.
async function keepHold() {
  if (!rater || !current || current.answered || busy) return;
  try { await api(`/api/sessions/${sid}/next`, { caller }); } catch { /* next time */ }
}

function setMine(n) {
  mine = Math.max(0, n);
  $("p-mine").textContent = String(mine);
}

// ------------------------------------------------------------------ status line

function setStatus(kind, text) {
  const status = $("status");
  status.className = `status ${kind}`;
  status.textContent = text;
}

// ------------------------------------------------------------------ items

function brief(id) {
  return { id, index_in_session: null, replay_url: `/api/trials/${id}/replay.viser`,
    force_url: `/api/trials/${id}/force` };
}

// The station names no trial by its number: a rater who saw "trial 31" would know the
// robot had been learning for a while (and a blinded repeat, "trial 2" late in a session,
// would give itself away), so items are "this handover" and "this pair".
function describe(item) {
  return item.kind === "rate" ? "this handover" : "this pair";
}

function showWait(data) {
  current = null;
  answeredAt = null;  // a wait is not a wait between items: the timing starts again
  clock.stop();
  $("task").hidden = true;
  $("viewing").hidden = true;
  $("wait").hidden = false;
  if (data.reason === "paused" || data.reason === "finished") showState(data.reason);
  const titles = { simulating: "The robot is trying new handovers", refitting: "The robot is learning",
    paused: "The session is paused", finished: "The session is finished", others: "Other raters are on it",
    waiting: "You are through this batch" };
  $("wait-title").textContent = titles[data.reason] || "Nothing to judge right now";
  $("wait-message").textContent = data.message;
  const seconds = Math.max(1, Math.round(data.retry_after_s));
  $("wait-retry").textContent = `Checking again in ${seconds} s — no need to reload.`;
  $("wait").dataset.reason = data.reason;
  waitTimer = setTimeout(loadNext, seconds * 1000);
}

async function loadNext() {
  clearTimeout(waitTimer);
  let data;
  try {
    data = await api(`/api/sessions/${sid}/next`, { caller });
    showError(errorBox, null);
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) { forgetMe("the server no longer knows this rater"); return; }
    showError(errorBox, err, "Could not ask the server what is next (trying again in 3 s)");
    waitTimer = setTimeout(loadNext, 3000);
    return;
  }
  trace("next", data.kind);
  showProgress(data.progress);
  if (data.kind === "wait") showWait(data);
  else if (current && current.provisional && itemKey(data) === itemKey(current)) confirm(data);
  else showItem(data);
}

const viewCache = new Map();  // view URL -> promise of the replay's view (camera, events)
const CACHED_GETS = 40;

/** GET `url` once (kept in `cache`, the oldest dropped past CACHED_GETS; a failure is not kept). */
function cachedGet(cache, url) {
  if (!cache.has(url)) {
    const promise = api(url, { caller });
    promise.catch(() => cache.delete(url));
    cache.set(url, promise);
    if (cache.size > CACHED_GETS) cache.delete(cache.keys().next().value);
  }
  return cache.get(url);
}

const viewOf = (url) => cachedGet(viewCache, url);
const forceOf = (url) => cachedGet(forceCache, url);

/** The viewer URL of a replay framed by its view (the default camera if there is none). */
async function framedUrl(replayUrl, viewUrl, kind) {
  let view = null;
  try { view = viewUrl ? await viewOf(viewUrl) : null; } catch { view = null; }
  return { url: viewerUrl(replayUrl, view && view.camera, kind), view };
}

/** "12" for trial 12 to score, "7-12" for A = 7, B = 12 to compare. */
function itemKey(item) {
  return item.kind === "compare" ? `${item.trial_a.id}-${item.trial_b.id}` : String(item.trial.id);
}

function describeTask(item) {
  const compare = item.kind === "compare";
  $("task-title").textContent = compare
    ? "Which handover was better: A (left) or B (right)?" : "How good was this handover?";
  $("task-help").textContent = compare
    ? "Both play on one clock: A on the left, B on the right."
    : "Score it from 1 (very bad) to 10 (perfect), keys 1-9 and 0 for 10.";
}

/**
 * Put `item` on screen. A `provisional` item is the previous one's `upcoming` hint, shown
 * the moment that one was answered (its replay held, or still loading, in the standby): it
 * plays as soon as it can, and its answers stay closed until the server serves it
 * (`confirm`), so the rater does not wait for the answer's save and the next /next; the
 * server's watch time still counts from its own serving (`servedLongEnough`).
 */
function showItem(item, { provisional = false } = {}) {
  clearTimeout(waitTimer);
  current = { ...item, clientId: newClientId(), answered: false, shownAt: performance.now(),
    provisional, servedAt: provisional ? null : performance.now() };
  const compare = item.kind === "compare";
  $("wait").hidden = true;
  $("task").hidden = false;
  $("viewing").hidden = false;
  $("task").dataset.kind = item.kind;
  $("task").dataset.item = itemKey(item);
  $("task").dataset.provisional = provisional ? "1" : "0";
  describeTask(item);
  $("label-a").hidden = !compare;
  $("label-b").hidden = !compare;
  $("score-panel").hidden = compare;
  $("compare-panel").hidden = !compare;
  for (const b of document.querySelectorAll(".answers button")) b.classList.remove("picked");
  clock.stop();  // the previous replay's clock must not open this item's gate
  clearTimeout(loadTimer);
  timeline = { view: null, events: [], windows: [], watchUntil: item.watch_s ?? null,
    gate: Boolean(item.watch_gate), open: !item.watch_gate, started: false };
  lastTickTime = null;
  $("replay-loading").hidden = false;
  $("replay-loading").textContent = "Loading the replay…";
  drawTimeline();
  setGate();
  $("task-title").focus({ preventScroll: true });
  showForce(item);
  showReplay(item);
}

/** The server served the provisional item on screen: take its fields, keep its replay going. */
function confirm(data) {
  trace("confirmed", itemKey(current));
  Object.assign(current, data, { provisional: false, servedAt: performance.now() });
  $("task").dataset.provisional = "0";
  if (timeline.gate !== Boolean(current.watch_gate)) {  // the hint took the previous item's
    timeline.gate = Boolean(current.watch_gate);
    timeline.open = !timeline.gate;
  }
  describeTask(current);
  if (timeline.view) setEvents(timeline.view, current.kind === "compare");
  setGate();
  prefetchAfter(current);
}

/** The item an `upcoming` hint names, as far as the hint tells (names come on `confirm`). */
function itemFromHint(up, previous) {
  const gate = { watch_gate: previous.watch_gate, watch_s: null, view_url: up.view_url,
    replay_url: up.replay_url };
  return up.kind === "compare"
    ? { kind: "compare", trial_a: brief(up.other_trial_id), trial_b: brief(up.trial_id), ...gate }
    : { kind: "rate", trial: brief(up.trial_id), ...gate };
}

/** On an answer: show the upcoming item at once if the standby holds (or loads) its replay. */
function advanceAhead(item) {
  const ahead = preloaded;
  if (!item || !ahead || ahead.owner !== item || stage.standby.url !== ahead.url) return;
  showItem(itemFromHint(item.upcoming, item), { provisional: true });
}

async function showReplay(item) {
  const compare = item.kind === "compare";
  const { url, view } = await framedUrl(compare ? item.replay_url : item.trial.replay_url,
    item.view_url, compare ? "pair" : "single");
  if (current === null || current.kind !== item.kind || $("task").dataset.item !== itemKey(item)) {
    return;  // moved on
  }
  const swapped = stage.standby.url === url;
  const shown = stage.show(url);
  trace("shown", `${itemKey(item)} from the ${swapped ? "standby" : "start"}, ${
    shown.ready ? "ready" : "loading"}${current.provisional ? ", provisional" : ""}`);
  clock.start(shown, []);
  timeline.started = true;
  if (view) setEvents(view, compare);
  loadTimer = setTimeout(() => {
    if (clock.view === shown && !shown.ready) {
      $("replay-loading").textContent = "The replay did not load. Skip it (S) or reload the page.";
      setStatus("failed", "The replay did not load: skip this one with S.");
    }
  }, REPLAY_LOAD_TIMEOUT_MS);
  prefetchAfter(item);
}

async function showForce(item) {
  const token = ++forceToken;
  const trials = item.kind === "compare"
    ? [["A", "#c2410c", item.trial_a], ["B", "#1d4ed8", item.trial_b]]
    : [["force (N)", "#1a5fd0", item.trial]];
  delete $("force").dataset.ready;
  try {
    const curves = await Promise.all(trials.map(async ([label, color, t]) => ({
      label, color, force: await forceOf(t.force_url || `/api/trials/${t.id}/force`),
    })));
    if (token !== forceToken) return;
    force = forcePlot($("force"), curves, 150);
    $("force").dataset.ready = "1";
  } catch (err) {
    if (token !== forceToken) return;
    force = null;
    $("force").textContent = `The force curve could not be loaded: ${err.message}`;
  }
}

/** Events, slow windows and the watch time on the recording's clock, from its view. */
function setEvents(view, compare) {
  const events = [];
  const windows = [];
  view.trials.forEach((trial, i) => {
    const tag = compare ? ` ${i === 0 ? "A" : "B"}` : "";
    const { first_contact: contact, release } = trial.events_s;
    if (contact !== null) events.push({ t: contact, kind: "contact", text: `contact${tag}` });
    if (release !== null) events.push({ t: release, kind: "release", text: `release${tag}` });
    if (contact !== null) {
      windows.push([Math.max(0, contact - SLOW_MARGIN_S), (release ?? contact + 0.7) + SLOW_AFTER_S]);
    }
  });
  timeline.view = view;
  timeline.events = events.sort((a, b) => a.t - b.t);
  timeline.windows = windows;
  // The server refuses an answer sooner after serving than its own watch time (watch_s):
  // the page waits for the later of the two, within the recording.
  timeline.watchUntil = Math.min(view.duration_s,
    Math.max(view.watch_until_s, current && current.watch_s ? current.watch_s : 0));
  clock.setWindows(windows);
  drawTimeline();
}

// Hold the replay of the item that comes next as the standby, and its force curves: every
// /next answer carries an `upcoming` hint (not held for us), so moving on is a feed of a
// decoded recording to the running client. The view and the force curves at once (small);
// the recording's decoding once this replay has played through its (last) release:
// decoding runs on the page's main thread (the iframe is same-origin) for tens of
// milliseconds, which without a GPU would stall the replay on screen, so not during the
// contact, but well before the rater has decided (docs/station.md).
async function prefetchAfter(item) {
  const up = item.upcoming;
  if (!up) return;
  const owner = current;
  const ids = up.kind === "compare" ? [up.other_trial_id, up.trial_id] : [up.trial_id];
  for (const id of ids) forceOf(`/api/trials/${id}/force`).catch(() => {});
  // The recording's bytes now, into the browser's cache (a pair is built on this first ask):
  // a download does not hold the page, so the decoding later finds them at hand.
  if (up.replay_url) fetch(up.replay_url, { priority: "low" }).catch(() => {});
  const { url } = await framedUrl(up.replay_url, up.view_url, up.kind === "compare" ? "pair" : "single");
  pendingPreload = { owner, url };
  preloadWhenWatched();
}

let preloaded = null;  // { owner, url }: the standby holds the replay of owner's upcoming item

/** The recording time of the last release; the watch target if none is known, or if a
 * contact has no release (a pair's other trial may still be in its contact). */
function lastRelease() {
  const releases = timeline.events.filter((e) => e.kind === "release").map((e) => e.t);
  const contacts = timeline.events.filter((e) => e.kind === "contact").length;
  return releases.length && releases.length >= contacts ? Math.max(...releases) : watchTarget();
}

function preloadWhenWatched() {
  if (!pendingPreload || pendingPreload.owner !== current) return;
  if (timeline.gate && !timeline.open && clock.watchedTo < lastRelease()) return;
  stage.preload(pendingPreload.url);
  trace("preload");
  const { standby } = stage;
  const { url } = pendingPreload;
  standby.whenReady().then(() => trace("standby ready", standby.url === url ? "" : "(replaced)"));
  preloaded = pendingPreload;
  pendingPreload = null;
}

// ------------------------------------------------------------------ timeline and gate

function pct(t, duration) { return `${Math.max(0, Math.min(100, (100 * t) / duration))}%`; }

function drawTimeline() {
  const track = $("track");
  for (const m of track.querySelectorAll(".mark")) m.remove();
  const duration = clock.duration;
  const band = $("slow-band");
  band.replaceChildren();
  if (!duration) return;
  for (const [a, b] of timeline.windows) {
    const w = document.createElement("span");
    w.style.left = pct(a, duration);
    w.style.width = pct(Math.min(b, duration) - a, duration);
    band.append(w);
  }
  for (const e of timeline.events) {
    const m = document.createElement("span");
    m.className = `mark ${e.kind}`;
    m.style.left = pct(e.t, duration);
    m.title = `${e.text} at ${e.t.toFixed(2)} s`;
    m.dataset.t = String(e.t);
    track.append(m);
  }
  if (timeline.watchUntil !== null) {
    const m = document.createElement("span");
    m.className = "mark watch-until";
    m.style.left = pct(timeline.watchUntil, duration);
    m.title = "answers open once the replay has played to here";
    track.append(m);
  }
  track.setAttribute("aria-valuemax", duration.toFixed(2));
}

/** The server refuses an answer sooner than watch_s after it served the item: an item shown
 * ahead of its serving (provisional) opens only that long after the server served it. */
function servedLongEnough() {
  if (!current || current.provisional) return false;
  return performance.now() >= current.servedAt + 1000 * (current.watch_s || 0);
}

function watchTarget() {
  return timeline.watchUntil ?? clock.duration;
}

function setGate() {
  const gate = $("gate");
  const open = !timeline.gate || timeline.open;
  for (const b of document.querySelectorAll(".answers button")) {
    b.disabled = !open || (current !== null && (current.answered || current.provisional));
  }
  $("skip").disabled = current !== null && current.provisional;  // not served yet
  gate.hidden = !timeline.gate;
  gate.dataset.open = open ? "1" : "0";
  $("task").dataset.gate = open ? "open" : "closed";
  if (!timeline.gate) return;
  const target = watchTarget();
  const done = target ? Math.min(1, clock.watchedTo / target) : 0;
  $("gate-fill").style.width = `${Math.round(100 * done)}%`;
  $("gate-text").textContent = open ? "Watched through the release: you can answer."
    : `Watch the replay through the release first (${Math.round(100 * done)} %).`;
}

function flash(text, kind) {
  const box = $("event-flash");
  box.textContent = text;
  box.className = `event-flash show ${kind}`;
  clearTimeout(box._timer);
  box._timer = setTimeout(() => { box.className = "event-flash"; }, FLASH_MS);
}

function onTick({ time, duration, playing, slow, watchedTo }) {
  const state = $("replay-state");
  $("replay-loading").hidden = time !== null;
  if (time === null) {
    state.textContent = "loading…";
    state.dataset.loaded = "0";
    return;
  }
  if (state.dataset.duration !== String(duration)) {
    state.dataset.duration = String(duration);
    drawTimeline();
  }
  if (lastTickTime !== null && playing && time >= lastTickTime) {
    for (const e of timeline.events) if (lastTickTime < e.t && e.t <= time) flash(e.text, e.kind);
  }
  if (answeredAt !== null && current !== answeredItem && timeline.started && playing && time > 0) {
    window.__handoverTimings.push(performance.now() - answeredAt);
    trace("playing");
    answeredAt = null;
  }
  lastTickTime = time;
  state.textContent = `${time.toFixed(2)} / ${duration.toFixed(2)} s${slow ? " · slowed 2×" : ""}${playing ? "" : " · paused"}`;
  state.dataset.loaded = "1";
  state.dataset.time = String(time);
  state.dataset.paused = playing ? "0" : "1";
  $("head").style.left = pct(time, duration);
  $("watched").style.width = pct(watchedTo, duration);
  $("track").setAttribute("aria-valuenow", time.toFixed(2));
  $("pause").innerHTML = playing ? "Pause <kbd>Space</kbd>" : "Play <kbd>Space</kbd>";
  $("pause").setAttribute("aria-pressed", playing ? "false" : "true");
  if (pendingPreload) preloadWhenWatched();  // it waits for the last release itself
  if (timeline.gate && !timeline.open && timeline.started && watchedTo >= watchTarget() - 1e-6
      && servedLongEnough()) {
    timeline.open = true;
    trace("open", itemKey(current));
  }
  setGate();
  if (force) force.setTime(time);
}

// ------------------------------------------------------------------ answers

function canAnswer() {
  if (!current || current.answered || busy) return false;
  if (current.provisional) {
    setStatus("pending", "Saving your last answer: this one opens once it is saved.");
    return false;
  }
  if (timeline.gate && !timeline.open) {
    setStatus("pending", "Watch the replay through the release first: the answers open then.");
    return false;
  }
  return true;
}

function markPicked(selector) {
  for (const b of document.querySelectorAll(".answers button")) b.disabled = true;
  const picked = document.querySelector(selector);
  if (picked) picked.classList.add("picked");
}

function score(value) {
  if (!current || current.kind !== "rate" || !canAnswer()) return;
  markPicked(`#score-buttons button[data-score="${value}"]`);
  submit({ path: `/api/trials/${current.trial.id}/scores`,
    body: { score: value, client_id: current.clientId },
    summary: `score ${value} for ${describe(current)}`, counts: true });
}

function prefer(choice) {
  if (!current || current.kind !== "compare" || !canAnswer()) return;
  markPicked(`#compare-panel button[data-choice="${choice}"]`);
  submit({ path: `/api/sessions/${sid}/preferences`,
    body: { trial_a: current.trial_a.id, trial_b: current.trial_b.id, choice, client_id: current.clientId },
    summary: `“${CHOICE_TEXT[choice]}” for ${describe(current)}`, counts: true });
}

function skip() {
  if (!current || current.answered || current.provisional || busy) return;
  markPicked("#none");
  const compare = current.kind === "compare";
  submit({ path: `/api/trials/${compare ? current.trial_b.id : current.trial.id}/skips`,
    body: { client_id: current.clientId, other_trial_id: compare ? current.trial_a.id : null },
    summary: `skipped ${describe(current)}`, counts: false });
}

/**
 * POST until the server answers for good: retryable failures (network, 5xx) are sent again,
 * with the same body (so the same client id), backing off 1, 2, 4, 8 s. `waiting(attempt,
 * lastError)` says so on screen. Resolves with the stored answer; rejects with the final
 * (non-retryable) error.
 */
async function postUntilAnswered(path, body, waiting) {
  let lastError = "";
  for (let attempt = 1; ; attempt += 1) {
    waiting(attempt, lastError);
    try {
      return await api(path, { method: "POST", body, caller });
    } catch (err) {
      if (!(err instanceof ApiError && err.retryable)) throw err;
      lastError = err.message;
      await sleep(Math.min(1000 * 2 ** (attempt - 1), 8000));
    }
  }
}

/** Send until the server acknowledges (same client id every time), then move on. */
async function submit(request) {
  if (current) current.answered = true;
  const item = current;
  answeredAt = inputAt ?? performance.now();
  answeredItem = item;
  trace("answer", `${item ? itemKey(item) : "-"}, ${Math.round(performance.now() - answeredAt)} ms after the input`);
  advanceAhead(item);
  busy = true;
  store.setOutbox(sid, request);
  try {
    const stored = await postUntilAnswered(request.path, request.body, (attempt, lastError) =>
      setStatus("pending", attempt === 1 ? `Saving ${request.summary}…`
        : `Not saved yet (${lastError}). Trying again (attempt ${attempt}); your answer is kept.`));
    store.setOutbox(sid, null);
    busy = false;
    if (request.counts && stored.created) setMine(mine + 1);
    setStatus("saved", `✓ Saved: ${request.summary}${stored.created ? "" : " (it had already been saved)"}.`);
    $("status").dataset.saved = String(Number($("status").dataset.saved || 0) + 1);
    trace("saved");
    if (current === item || !item || (current && current.provisional)) loadNext();
  } catch (err) {
    store.setOutbox(sid, null);
    busy = false;
    setStatus("failed", `Not saved: ${err.message}`);
    if (err instanceof ApiError && err.status === 401) { forgetMe("the server no longer knows this rater"); return; }
    loadNext();
  }
}

// An undone answer's item, back on screen: the server holds it for the rater again, served
// now, so its answers wait for the replay as on first serving (the view gives the time).
function itemFromAnswer(stored) {
  const gate = { watch_gate: !config || config.watch_gate !== false, watch_s: null };
  const pair = (a, b) => ({ kind: "compare", trial_a: brief(a), trial_b: brief(b),
    replay_url: stored.replay_url, view_url: `/api/pairs/${a}/${b}/view`, ...gate });
  if (stored.kind === "preference") return pair(stored.trial_id, stored.other_trial_id);
  if (stored.kind === "skip" && stored.other_trial_id !== null) {
    return pair(stored.other_trial_id, stored.trial_id);
  }
  return { kind: "rate", trial: brief(stored.trial_id),
    view_url: `/api/trials/${stored.trial_id}/view`, ...gate };
}

function answerText(stored) {
  if (stored.kind === "score") return `your score ${stored.score} for trial ${stored.trial_id}`;
  if (stored.kind === "preference") {
    return `your “${CHOICE_TEXT[stored.choice]}” for A = trial ${stored.trial_id} vs B = trial ${stored.other_trial_id}`;
  }
  return `your skip of trial ${stored.trial_id}`;
}

async function undo() {
  if (busy || (current && current.provisional)) {  // a /next in flight would replace the undone
    setStatus("pending", "Wait until your answer is saved, then undo.");
    return;
  }
  busy = true;
  const clientId = newClientId();
  try {
    const stored = await postUntilAnswered(`/api/sessions/${sid}/undo`, { client_id: clientId },
      (attempt, lastError) => setStatus("pending", attempt === 1 ? "Undoing your last answer…"
        : `Undo not confirmed yet (${lastError}). Trying again (attempt ${attempt}).`));
    busy = false;
    if (stored.kind !== "skip") setMine(mine - 1);
    setStatus("saved", `↶ Undone: ${answerText(stored)}. It is back on screen: answer it again.`);
    $("status").dataset.undone = String(Number($("status").dataset.undone || 0) + 1);
    showItem(itemFromAnswer(stored));
    pollStatus();
  } catch (err) {
    busy = false;
    setStatus("failed", err instanceof ApiError && err.status === 409
      ? "Nothing to undo: you have no answer left to take back." : `Undo failed: ${err.message}`);
  }
}

// ------------------------------------------------------------------ replay and keys

function togglePause() {
  if (!current) return;
  clock.toggle();
}

function restart() {
  if (current) clock.restart();
}

function toggleSlow() {
  clock.slowMotion = $("slow-toggle").checked;
  localStorage.setItem("handover.slowMotion", clock.slowMotion ? "1" : "0");
}

function onKey(event) {
  inputAt = eventTime(event);
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const target = event.target;
  if (target && ["INPUT", "SELECT", "TEXTAREA"].includes(target.tagName)
      && target.type !== "checkbox") return;
  const key = event.key;
  if (event.code === "Space" || key === " ") { event.preventDefault(); if (!event.repeat) togglePause(); return; }
  if (event.repeat) return;
  if (key === "u" || key === "U") { event.preventDefault(); undo(); return; }
  if (key === "r" || key === "R") { event.preventDefault(); restart(); return; }
  if (key === "m" || key === "M") {
    event.preventDefault();
    $("slow-toggle").checked = !$("slow-toggle").checked;
    toggleSlow();
    return;
  }
  if (!current) return;
  if (key === "s" || key === "S") { event.preventDefault(); skip(); return; }
  if (current.kind === "rate" && /^[0-9]$/.test(key)) {
    event.preventDefault();
    score(key === "0" ? 10 : Number(key));
    return;
  }
  if (current.kind === "compare" && KEY_CHOICE[key]) {
    event.preventDefault();
    prefer(KEY_CHOICE[key]);
  }
}

function forgetMe(why) {
  logOut(caller);  // the cookie names a rater the server does not know: clear it too
  current = null;
  clock.stop();
  $("task").hidden = true;
  $("viewing").hidden = true;
  $("wait").hidden = true;
  $("join-needed").hidden = false;
  $("join-link").href = `join.html?session=${sid}`;
  showError(errorBox, `Please join again: ${why}.`);
}

// ------------------------------------------------------------------ start

function buildButtons() {
  const group = $("score-buttons");
  for (let v = 1; v <= 10; v += 1) {
    const key = v === 10 ? "0" : String(v);
    group.append(Object.assign(document.createElement("button"), {
      type: "button", textContent: String(v),
      onclick: () => score(v),
    }));
    const b = group.lastElementChild;
    b.dataset.score = String(v);
    b.setAttribute("aria-label", `Score ${v} of 10${v === 1 ? " (worst)" : v === 10 ? " (best)" : ""}, key ${key}`);
    b.setAttribute("aria-keyshortcuts", key);
  }
  for (const b of document.querySelectorAll("#compare-panel button")) {
    b.addEventListener("click", () => prefer(b.dataset.choice));
  }
  $("skip").addEventListener("click", skip);
  $("undo").addEventListener("click", undo);
  $("pause").addEventListener("click", togglePause);
  $("restart").addEventListener("click", restart);
  $("slow-toggle").checked = localStorage.getItem("handover.slowMotion") !== "0";
  $("slow-toggle").addEventListener("change", () => { toggleSlow(); $("slow-toggle").blur(); });
  toggleSlow();
  $("track").addEventListener("click", (event) => {
    const box = $("track").getBoundingClientRect();
    if (clock.duration) clock.jump(((event.clientX - box.left) / box.width) * clock.duration);
  });
  $("task-title").tabIndex = -1;
}

async function start() {
  buildButtons();
  document.addEventListener("keydown", onKey);
  document.addEventListener("click", (event) => { inputAt = eventTime(event); }, { capture: true });
  if (!sid) {
    showError(errorBox, "No session given: open the rating station from the home page or from a join link.");
    return;
  }
  await upgradeStoredTokens();
  rater = store.rater(sid);
  if (!rater) {
    $("join-needed").hidden = false;
    $("join-link").href = `join.html?session=${sid}`;
    return;
  }
  $("who").innerHTML = "";
  $("who").append(`Rating as ${rater.name} · `);
  const other = document.createElement("a");
  other.href = `join.html?session=${sid}&switch=1`;
  other.textContent = "not you?";
  $("who").append(other);
  try {
    await api("/api/me", { caller });
  } catch (err) {
    if (err instanceof ApiError && (err.status === 401 || err.status === 403)) {
      forgetMe("the server no longer knows this rater");
      return;
    }
  }
  await pollStatus();
  try {
    const raters = await api(`/api/sessions/${sid}/raters`, { caller });
    const me = raters.find((r) => r.id === rater.id);
    if (me) setMine(me.n_scores + me.n_preferences);
  } catch { /* the count is a nicety */ }
  const pending = store.outbox(sid);
  if (pending) {
    setStatus("pending", `Sending the answer that was not confirmed before: ${pending.summary}`);
    await submit(pending);
  } else {
    loadNext();
  }
  setInterval(() => { if (rater) pollStatus(); }, 5000);
  setInterval(keepHold, HOLD_KEEP_MS);
}

start();
