// Session dashboard (researcher): status, plots, trial table, export, admin actions.
import { api, download, param, showError, el, fmt } from "./api.js";
import { store, upgradeStoredTokens } from "./store.js";
import { agreementPlot, curvePlot, ratersPlot, paramPlot } from "./charts.js";
import { UNITS, unitOf } from "./units.js";

const $ = (id) => document.getElementById(id);
const sid = Number(param("session"));
const errorBox = $("error");
// The researcher's page: raters judge blind to each other's answers, so only the admin
// reads what it shows (docs/server.md); its requests use the admin's httpOnly cookie.
await upgradeStoredTokens();
const caller = "admin";
const isAdmin = store.isAdmin();

function pretty(name) {
  let base = name;
  for (const [suffix] of UNITS) if (base.endsWith(suffix)) { base = base.slice(0, -suffix.length); break; }
  return base.replaceAll("_", " ");
}

const COLUMNS = [
  { key: "index_in_session", label: "#", num: true, show: (r) => r.index_in_session + 1 },
  { key: "batch_index", label: "Batch", num: true },
  { key: "policy_version", label: "Policy", num: true, show: (r) => `v${r.policy_version}` },
  { key: "state", label: "State" },
  { key: "context_true_m_per_s", label: "Speed (m/s)", num: true, show: (r) => fmt(r.context_true_m_per_s) },
  { key: "dynamic", label: "Approach", show: (r) => (r.dynamic === null ? "–" : r.dynamic ? "dynamic" : "static") },
  { key: "success", label: "Outcome", show: (r) => (r.success === null ? "–" : r.success ? "success" : (r.failure_kind || "failure")) },
  { key: "peak_human_force_n", label: "Peak force (N)", num: true, show: (r) => fmt(r.peak_human_force_n, 1) },
  { key: "handover_duration_s", label: "Handover (s)", num: true, show: (r) => fmt(r.handover_duration_s) },
  { key: "mean_score", label: "Score", num: true, show: (r) => (r.n_scores ? `${fmt(r.mean_score, 1)} (${r.n_scores})` : "–") },
  { key: "n_preferences", label: "Comparisons", num: true },
  { key: "latent_reward_mean", label: "Latent reward", num: true, show: (r) => fmt(r.latent_reward_mean) },
];

let trials = [];
let sortKey = "index_in_session";
let sortDir = 1;
let status = null;
let lastPlotted = "";

function renderHead() {
  $("trial-head").replaceChildren(...COLUMNS.map((c) => {
    const th = el("th", { scope: "col", class: c.num ? "num" : "",
      "aria-sort": sortKey === c.key ? (sortDir > 0 ? "ascending" : "descending") : "none" });
    th.append(el("button", { type: "button", class: "sort", "data-key": c.key,
      text: `${c.label}${sortKey === c.key ? (sortDir > 0 ? " ▲" : " ▼") : ""}`,
      onclick: () => { sortDir = sortKey === c.key ? -sortDir : 1; sortKey = c.key; renderTable(); } }));
    return th;
  }));
}

function matches(row, text) {
  if (!text) return true;
  const hay = COLUMNS.map((c) => (c.show ? c.show(row) : row[c.key])).join(" ").toLowerCase()
    + ` batch ${row.batch_index} trial ${row.index_in_session + 1} id ${row.id}`;
  return text.toLowerCase().split(/\s+/).every((w) => hay.includes(w));
}

function renderTable() {
  renderHead();
  const text = $("filter").value.trim();
  const state = $("filter-state").value;
  const outcome = $("filter-outcome").value;
  const rows = trials.filter((r) => matches(r, text) && (!state || r.state === state)
    && (!outcome || (outcome === "success" ? r.success === true : r.success === false)));
  const value = (r) => r[sortKey];
  rows.sort((a, b) => {
    const x = value(a); const y = value(b);
    if (x === y) return a.index_in_session - b.index_in_session;
    if (x === null || x === undefined) return 1;
    if (y === null || y === undefined) return -1;
    return (x < y ? -1 : 1) * sortDir;
  });
  $("trial-body").replaceChildren(...rows.map((r) => el("tr", { "data-trial": r.id },
    ...COLUMNS.map((c, i) => {
      const text = String(c.show ? c.show(r) : fmt(r[c.key]));
      return el("td", { class: c.num ? "num" : "" },
        i === 0 ? el("a", { href: `trial.html?id=${r.id}`, "aria-label": `trial ${text}`, text }) : text);
    }))));
  $("trial-count").textContent = `${rows.length} of ${trials.length} trials`;
}

function showStatus(s) {
  status = s;
  const p = s.progress;
  $("session-name").textContent = s.name;
  $("s-state").textContent = s.state;
  $("s-batch").textContent = p.batch_index === null ? "–" : `${p.batch_index + 1} of ${p.n_batches}`;
  $("s-need").textContent = `${p.batch_need_feedback} of ${p.batch_trials}`;
  $("s-policy").textContent = `v${p.policy_version}`;
  $("status").dataset.policy = String(p.policy_version);
  $("s-fits").textContent = String(s.n_fits);
  $("s-raters").textContent = String(s.n_raters);
  const names = { preferences_a: "chose A", preferences_b: "chose B" };
  $("s-answers").textContent = Object.entries(s.feedback_counts)
    .map(([k, v]) => `${v} ${names[k] || k.replaceAll("_", " ")}`).join(", ") || "0";
  const busy = p.refitting ? "Refitting…" : p.simulating ? "Simulating trials…" : "";
  $("s-busy").textContent = busy;
  $("s-busy").hidden = !busy;
  const failed = s.last_refit_error;
  $("refit-error").textContent = failed
    ? `The last refit failed and is being retried; the session keeps policy v${p.policy_version}: ${failed}`
    : "";
  $("refit-error").hidden = !failed;
  if (isAdmin && s.join_code) {
    const link = `${location.origin}/ui/join.html?session=${s.id}&code=${encodeURIComponent(s.join_code)}`;
    $("join-link").href = link;
    $("join-link").textContent = link;
    $("pause").hidden = s.state !== "active";
    $("resume").hidden = s.state !== "paused";
  }
}

async function refresh() {
  try {
    const [s, rows, curve, policies, raters, agreement] = await Promise.all([
      api(`/api/sessions/${sid}`, { caller }),
      api(`/api/sessions/${sid}/trials`, { caller }),
      api(`/api/sessions/${sid}/curve`, { caller }),
      api(`/api/sessions/${sid}/policies`, { caller }),
      api(`/api/sessions/${sid}/raters`, { caller }),
      api(`/api/sessions/${sid}/agreement`, { caller }),
    ]);
    showError(errorBox, null);
    $("content").hidden = false;
    showStatus(s);
    renderRaters(raters, agreement);
    trials = rows;
    renderTable();
    const key = JSON.stringify([curve, policies.map((p) => p.version), raters.map((r) => r.answered_at.length), agreement]);
    if (key !== lastPlotted) {
      lastPlotted = key;
      plot(curve, policies, raters, agreement);
    }
  } catch (err) {
    if (err.status === 401) {  // the admin cookie expired (12 h): log in again
      store.setAdmin(false);
      showError(errorBox, "The admin log-in of this browser has expired: type the admin token on the home page again.");
      return;
    }
    showError(errorBox, err, "Could not load the session");
  }
}

function share(value, n) {
  return value === null || value === undefined ? "–" : `${Math.round(100 * value)} % of ${n}`;
}

function renderRaters(raters, agreement) {
  const against = new Map(agreement.raters.map((a) => [a.rater_id, a]));
  $("rater-body").replaceChildren(...raters.map((r) => {
    const a = against.get(r.id) || {};
    return el("tr", { "data-rater": r.id },
      el("td", { text: `${r.name}${r.is_synthetic ? " (synthetic)" : ""}` }),
      ...[r.n_scores, r.n_preferences, r.n_skips, r.n_before_watched, r.n_not_served, r.n_rapid]
        .map((v) => el("td", { class: "num", text: String(v) })),
      el("td", { class: "num", text: fmt(r.median_served_to_answer_s, 1) }),
      el("td", { class: "num", "data-agreement": "comparisons", text: share(a.comparison_match, a.n_comparisons) }),
      el("td", { class: "num", "data-agreement": "score-rho", text: fmt(a.score_rank_correlation) }),
      el("td", { class: "num", "data-agreement": "score-diff", text: fmt(a.score_mean_abs_diff, 1) }),
      el("td", { class: "num", "data-agreement": "repeats", text: share(a.repeated_comparison_same, a.n_repeated_comparisons) }),
      el("td", { class: "num", "data-agreement": "repeat-diff", text: fmt(a.repeated_score_mean_abs_diff, 1) }),
      el("td", { class: "num", "data-agreement": "noise-scale",
        text: a.score_noise_scale == null ? fmt(a.noise_scale) : `${fmt(a.noise_scale)} / ${fmt(a.score_noise_scale)}` }),
      el("td", { "data-agreement": "flags", text: [...r.flags, ...(a.flags || [])].join("; ") }));
  }));
  const c = agreement.comparisons, sc = agreement.scores;
  const parts = [];
  if (c.n_pairs) parts.push(`comparisons: ${Math.round(100 * c.observed)} % of answers agree on ${c.n_pairs} pair(s) answered by two raters or more, Krippendorff's α ${fmt(c.alpha)}`);
  if (sc.n_trials) parts.push(`scores: Krippendorff's α (ordinal) ${fmt(sc.alpha)} over ${sc.n_trials} trial(s) scored by two raters or more`);
  const rep = agreement.repeats;
  if (rep.n_repeated_comparisons) parts.push(`blinded repeats: ${Math.round(100 * rep.repeated_comparison_same)} % of ${rep.n_repeated_comparisons} repeated comparison(s) answered as the first time`);
  if (rep.n_repeated_scores) parts.push(`repeated scores: mean |difference| ${fmt(rep.repeated_score_mean_abs_diff, 1)} over ${rep.n_repeated_scores}`);
  if (parts.length) $("agreement").textContent = `Agreement so far: ${parts.join("; ")}.`;
}

function plot(curve, policies, raters, agreement) {
  curvePlot($("curve"), curve);
  $("curve").dataset.points = String(curve.length);
  ratersPlot($("raters"), raters);
  $("raters").dataset.raters = String(raters.length);
  agreementPlot($("agreement-plot"), agreement, new Map(raters.map((r) => [r.id, r.name])));
  $("agreement-plot").dataset.raters = String(agreement.raters.length);
  const grid = $("params");
  grid.replaceChildren();
  if (!policies.length) return;
  const versions = policies.map((p) => p.version);
  policies[0].param_names.forEach((name, i) => {
    const box = el("div", { class: "chart", "data-param": name });
    grid.append(box);
    paramPlot(box, pretty(name), unitOf(name), versions,
      policies.map((p) => p.mean_at_static[i]), policies.map((p) => p.mean_at_dynamic[i]),
      [policies[0].static_m_per_s, policies[0].dynamic_m_per_s]);
  });
}

async function admin(path, body, done) {
  $("admin-result").textContent = "…";
  try {
    const out = await api(path, { method: "POST", body, caller });
    $("admin-result").textContent = done(out);
    refresh();
  } catch (err) {
    $("admin-result").textContent = `Failed: ${err.message}`;
  }
}

async function exportAs(format) {
  try {
    await download(`/api/sessions/${sid}/export?format=${format}`, caller,
      `handover-session-${sid}.${format === "json" ? "json" : "zip"}`);
  } catch (err) {
    showError(errorBox, err, "The export failed");
  }
}

function start() {
  if (!sid) { showError(errorBox, "No session given: open the dashboard from the home page."); return; }
  if (!isAdmin) {
    showError(errorBox, "The dashboard is the researcher's: it shows every rater's answers, which raters do not see. Type the admin token on the home page.");
    return;
  }
  $("who").textContent = "Admin";
  $("admin").hidden = !isAdmin;
  $("rate-link").href = `rate.html?session=${sid}`;
  $("copy-link").addEventListener("click", async () => {
    try { await navigator.clipboard.writeText($("join-link").href); $("admin-result").textContent = "Join link copied."; } catch {
      $("admin-result").textContent = "Copying is not allowed here: select the link and copy it.";
    }
  });
  $("refit").addEventListener("click", () => admin(`/api/sessions/${sid}/refit`, undefined, (o) => o.message));
  $("synthetic").addEventListener("click", () => admin(`/api/sessions/${sid}/synthetic-rater`, {},
    (o) => `Synthetic rater: ${o.scores} scores, ${o.preferences} comparisons, ${o.skips} skips (stopped: ${o.reason}).`));
  $("pause").addEventListener("click", () => admin(`/api/sessions/${sid}/state`, { state: "paused" }, () => "Paused: raters are told to wait."));
  $("resume").addEventListener("click", () => admin(`/api/sessions/${sid}/state`, { state: "active" }, () => "Resumed."));
  for (const id of ["filter", "filter-state", "filter-outcome"]) $(id).addEventListener("input", renderTable);
  $("export-json").addEventListener("click", () => exportAs("json"));
  $("export-csv").addEventListener("click", () => exportAs("csv"));
  refresh();
  setInterval(refresh, 4000);
}

start();
