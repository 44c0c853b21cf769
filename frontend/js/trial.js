// One trial: its replay and force curve, context, parameters with units, outcome, feedback.
import { api, param, showError, el, fmt } from "./api.js";
import { store, upgradeStoredTokens } from "./store.js";
import { ReplayClock, ViserView, viewerUrl } from "./viewer.js";
import { forcePlot } from "./charts.js";
import { unitOf } from "./units.js";

const $ = (id) => document.getElementById(id);
const id = Number(param("id"));
const errorBox = $("error");
let force = null;

const view = new ViserView($("viewer"), (e) => { if (e.code === "Space") { e.preventDefault(); clock.toggle(); } });
const clock = new ReplayClock({
  onTick: ({ time, duration, playing, slow }) => {
    $("replay-state").textContent = time === null ? "Loading the replay…"
      : `${playing ? "Playing (loops)" : "Paused"} · ${time.toFixed(2)} / ${duration.toFixed(2)} s${slow ? " · slowed 2×" : ""}`;
    $("replay-state").dataset.loaded = time === null ? "0" : "1";
    $("replay-state").dataset.time = time === null ? "" : String(time);
    $("pause").innerHTML = playing ? "Pause <kbd>Space</kbd>" : "Play <kbd>Space</kbd>";
    if (force) force.setTime(time);
  },
});

function rows(tbody, entries) {
  tbody.replaceChildren(...entries.map((cells) => el("tr", {}, ...cells.map((c, i) =>
    el("td", { class: i === 1 ? "num" : "", text: c })))));
}

function answerOf(f) {
  if (f.kind === "score") return `score ${f.score}`;
  const choice = { a: "A better", b: "B better", equal: "equal", cant_tell: "can't tell" }[f.choice] || f.choice;
  return `${choice} (A = trial ${f.trial_a}, B = trial ${f.trial_b})`;
}

async function start() {
  if (!id) { showError(errorBox, "No trial given: open a trial from the dashboard's table."); return; }
  // the caller: the admin or any session's rater in this browser; the server checks access
  await upgradeStoredTokens();
  let trial;
  const candidates = [store.isAdmin() ? "admin" : "", ...store.raterSessions().map((s) => `rater:${s}`)]
    .filter(Boolean);
  let lastError = null;
  for (const caller of candidates) {
    try { trial = await api(`/api/trials/${id}`, { caller }); break; } catch (err) { lastError = err; }
  }
  if (!trial) {
    showError(errorBox, lastError || "This browser is neither the admin nor a rater: log in with the admin token on the home page, or join the session.",
      lastError ? "Could not load the trial" : "");
    return;
  }
  const caller = store.readCaller(trial.session_id) || candidates[0];
  document.title = `Trial ${trial.index_in_session + 1} · Handover Lab`;
  $("title").textContent = `Trial ${trial.index_in_session + 1} of session ${trial.session_id}`;
  $("back").href = `dashboard.html?session=${trial.session_id}`;
  const m = trial.metrics || {};
  const context = [
    ["State", trial.state + (trial.error ? ` — ${trial.error}` : "")],
    ["Approach speed", `${fmt(trial.context_true_m_per_s)} m/s (${m.dynamic === undefined ? "–" : m.dynamic ? "dynamic" : "static"})`],
    ["Robot's estimate", trial.context_estimated_m_per_s === null ? "–" : `${fmt(trial.context_estimated_m_per_s)} m/s`],
    ["Batch · policy", `batch ${trial.batch_index} · policy v${trial.policy_version}`],
    ["Seed", String(trial.seed)],
    ["Latent reward", trial.latent_reward_mean === null ? "not fitted yet" : `${fmt(trial.latent_reward_mean)} ± ${fmt(trial.latent_reward_std)}`],
  ];
  $("context").replaceChildren(...context.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v })]));
  rows($("params").tBodies[0], (trial.params || []).map((p) => [p.name, fmt(p.value, 3), p.unit]));
  rows($("metrics").tBodies[0], Object.entries(m).map(([k, v]) => [k, typeof v === "boolean" ? (v ? "yes" : "no") : fmt(v, 3), unitOf(k)]));
  rows($("feedback").tBodies[0], trial.feedback.length ? trial.feedback.map((f) => [
    new Date(f.created_at).toLocaleString(), f.rater_name || `rater ${f.rater_id}`, answerOf(f), f.withdrawn_at ? "withdrawn" : "live"])
    : [["–", "", "no feedback yet", ""]]);
  if (trial.replay_url) {
    view.load(viewerUrl(trial.replay_url, trial.camera, "single"));
    clock.start(view, []);
  } else $("replay-state").textContent = `No replay: the trial is ${trial.state}.`;
  $("pause").addEventListener("click", () => clock.toggle());
  document.addEventListener("keydown", (e) => {
    if (e.code === "Space" && !["INPUT", "SELECT", "BUTTON"].includes(e.target.tagName)) { e.preventDefault(); clock.toggle(); }
  });
  if (trial.force_url) {
    try {
      const curve = await api(trial.force_url, { caller });
      force = forcePlot($("force"), [{ label: "force (N)", color: "#1a5fd0", force: curve }]);
      $("force").dataset.ready = "1";
      if (curve.first_contact_s !== null) {  // the contact phase slowed, as on the rating station
        const contact = curve.first_contact_s - curve.replay_start_s;
        const release = curve.release_s === null ? contact + 0.7 : curve.release_s - curve.replay_start_s;
        clock.setWindows([[Math.max(0, contact - 0.3), release + 0.3]]);
      }
    } catch (err) { $("force").textContent = `The force curve could not be loaded: ${err.message}`; }
  }
}

start();
