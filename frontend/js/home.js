// Home: the sessions with their state, joining, and (admin) creating a session.
import { api, showError, el } from "./api.js";
import { store } from "./store.js";

const $ = (id) => document.getElementById(id);

async function loadSessions() {
  const body = $("sessions");
  try {
    const rows = await api("/api/sessions", { token: store.adminToken() || undefined });
    body.replaceChildren(...rows.map((s) => {
      const mine = store.rater(s.id);
      return el("tr", { "data-session": s.id },
        el("td", { text: s.id }),
        el("td", { text: s.name }),
        el("td", {}, el("span", { class: `badge ${s.state}`, text: s.state })),
        el("td", { text: new Date(s.created_at).toLocaleString() }),
        el("td", {}, mine
          ? el("a", { href: `rate.html?session=${s.id}`, text: `Continue as ${mine.name}` })
          : el("a", { href: `join.html?session=${s.id}`, text: "Join" })),
        el("td", { class: "admin-only" }, el("a", { href: `dashboard.html?session=${s.id}`, text: "Dashboard" })));
    }));
    if (!rows.length) body.replaceChildren(el("tr", {}, el("td", { colspan: 6, text: "No sessions yet." })));
    showError($("error"), null);
  } catch (err) {
    if (err.status === 401) {  // a stale admin token: ask without it
      store.setAdminToken("");
      showAdmin();
      loadSessions();
      return;
    }
    showError($("error"), err, "Could not load the sessions");
  }
}

function showAdmin() {
  const token = store.adminToken();
  $("admin-state").textContent = token ? "An admin token is kept in this browser." : "No admin token yet.";
  $("admin-token").value = "";
  document.body.classList.toggle("is-admin", Boolean(token));
  if (token) $("researcher").open = true;
}

async function saveAdmin(event) {
  event.preventDefault();
  const token = $("admin-token").value.trim();
  if (!token) { $("admin-state").textContent = "Type the token first."; return; }
  try {
    // the largest id the API takes, a session that does not exist: 404 for an admin,
    // 401 for a wrong token
    await api("/api/sessions/9223372036854775807", { token });
  } catch (err) {
    if (err.status === 401) { $("admin-state").textContent = `Not accepted: ${err.message}`; return; }
    if (err.status === 403) { $("admin-state").textContent = "Not accepted: that is a rater's token, not the admin token."; return; }
    if (err.status !== 404) { $("admin-state").textContent = `Could not check the token: ${err.message}`; return; }
  }
  store.setAdminToken(token);
  showAdmin();
  $("admin-state").textContent = "Token accepted and kept in this browser.";
  loadSessions();
}

function numberOf(id) {
  const raw = $(id).value.trim();
  return raw === "" ? undefined : Number(raw);
}

async function create(event) {
  event.preventDefault();
  showError($("create-error"), null);
  $("create-result").textContent = "";
  const token = store.adminToken();
  if (!token) { showError($("create-error"), "Only the admin creates sessions: type the admin token above first."); return; }
  const name = $("c-name").value.trim();
  if (!name) { showError($("create-error"), "name: give the session a name"); $("c-name").focus(); return; }
  const config = {
    n_initial_trials: numberOf("c-initial"), batch_size: numberOf("c-batch"), max_trials: numberOf("c-max"),
    kl_bound: numberOf("c-kl"), query_strategy: $("c-query").value, ask_scores: $("c-scores").value === "true",
    score_model: $("c-model").value, raters_per_trial: numberOf("c-raters"), seed: numberOf("c-seed"),
    watch_gate: $("c-watch").value === "true",
    contexts: { preset: $("c-speeds").value, dynamic_fraction: numberOf("c-dyn") },
    ...($("c-reward").value === "smooth"
      ? { reward_hyperparameters: "fixed", reward_lengthscale: 5, reward_signal_std: 1 } : {}),
  };
  for (const key of Object.keys(config)) if (config[key] === undefined) delete config[key];
  if (config.contexts.dynamic_fraction === undefined) delete config.contexts.dynamic_fraction;
  $("create-submit").disabled = true;
  try {
    const s = await api("/api/sessions", { method: "POST", body: { name, config }, token });
    const link = `${location.origin}/ui/join.html?session=${s.id}&code=${encodeURIComponent(s.join_code)}`;
    $("create-result").replaceChildren("Created ", el("strong", { text: `${s.name} (session ${s.id})` }),
      ". Raters join with this link: ", el("a", { href: link, id: "new-join-link", text: link }), " · ",
      el("a", { href: `dashboard.html?session=${s.id}`, text: "open its dashboard" }));
    loadSessions();
  } catch (err) {
    showError($("create-error"), err, "The session was not created");
  } finally {
    $("create-submit").disabled = false;
  }
}

$("admin-form").addEventListener("submit", saveAdmin);
$("admin-forget").addEventListener("click", () => { store.setAdminToken(""); showAdmin(); loadSessions(); });
$("create-form").addEventListener("submit", create);
showAdmin();
loadSessions();
