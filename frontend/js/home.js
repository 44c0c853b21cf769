// Home: the sessions with their state, joining, and (admin) creating a session.
import { api, showError, el } from "./api.js";
import { store, logOut, upgradeStoredTokens } from "./store.js";

const $ = (id) => document.getElementById(id);

async function loadSessions() {
  const body = $("sessions");
  try {
    const rows = await api("/api/sessions", { caller: store.isAdmin() ? "admin" : undefined });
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
    if (err.status === 401) {  // the admin cookie expired: ask without it
      store.setAdmin(false);
      showAdmin();
      loadSessions();
      return;
    }
    showError($("error"), err, "Could not load the sessions");
  }
}

function showAdmin() {
  const admin = store.isAdmin();
  $("admin-state").textContent = admin ? "This browser is logged in as the admin." : "Not logged in as the admin.";
  $("admin-token").value = "";
  document.body.classList.toggle("is-admin", admin);
  if (admin) $("researcher").open = true;
}

async function saveAdmin(event) {
  event.preventDefault();
  const token = $("admin-token").value.trim();
  if (!token) { $("admin-state").textContent = "Type the token first."; return; }
  let out;
  try {
    out = await api("/api/login", { method: "POST", body: { token } });  // sets the cookie
  } catch (err) {
    $("admin-token").value = "";
    if (err.status === 401) { $("admin-state").textContent = `Not accepted: ${err.message}`; return; }
    $("admin-state").textContent = `Could not check the token: ${err.message}`;
    return;
  }
  if (out.caller === "rater") {  // a rater moving to this browser: rate as them
    store.setRater(out.rater.session_id, out.rater);
    showAdmin();
    $("admin-state").textContent = `That is not the admin token: it is rater ${out.rater.name}'s of session ${out.rater.session_id}, and this browser now rates as them.`;
    loadSessions();
    return;
  }
  store.setAdmin(true);
  showAdmin();
  $("admin-state").textContent = "Token accepted: this browser is logged in as the admin (an httpOnly cookie no script reads).";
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
  if (!store.isAdmin()) { showError($("create-error"), "Only the admin creates sessions: type the admin token above first."); return; }
  const name = $("c-name").value.trim();
  if (!name) { showError($("create-error"), "name: give the session a name"); $("c-name").focus(); return; }
  const preset = $("c-protocol").value;
  const config = {
    protocol_preset: preset || undefined,
    n_initial_trials: numberOf("c-initial"), batch_size: numberOf("c-batch"), max_trials: numberOf("c-max"),
    kl_bound: numberOf("c-kl"), query_strategy: $("c-query").value, ask_scores: $("c-scores").value === "true",
    score_model: $("c-model").value, raters_per_trial: numberOf("c-raters"), seed: numberOf("c-seed"),
    rater_noise: $("c-noise").value, repeat_fraction: numberOf("c-repeats"),
    watch_gate: $("c-watch").value === "true",
    contexts: { preset: $("c-speeds").value, dynamic_fraction: numberOf("c-dyn") },
    ...($("c-reward").value === "smooth"
      ? { reward_hyperparameters: "fixed", reward_lengthscale: 5, reward_signal_std: 1 } : {}),
  };
  if (preset) {  // the preset sets the KL bound and the reward model (the server fills them)
    for (const key of ["kl_bound", "reward_hyperparameters", "reward_lengthscale", "reward_signal_std"]) delete config[key];
  }
  for (const key of Object.keys(config)) if (config[key] === undefined) delete config[key];
  if (config.contexts.dynamic_fraction === undefined) delete config.contexts.dynamic_fraction;
  $("create-submit").disabled = true;
  try {
    const s = await api("/api/sessions", { method: "POST", body: { name, config }, caller: "admin" });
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

/** The protocol presets (GET /api/protocol-presets): choosing one shows its settings in the
 *  KL bound and reward model fields, read-only, and why it is offered. */
async function loadPresets() {
  let presets = [];
  try { presets = await api("/api/protocol-presets"); } catch { return; }  // custom only
  const select = $("c-protocol");
  for (const p of presets) select.append(el("option", { value: p.name, text: p.name }));
  const show = () => {
    const chosen = presets.find((p) => p.name === select.value);
    $("c-protocol-why").textContent = chosen ? chosen.why : "";
    $("c-kl").disabled = $("c-reward").disabled = Boolean(chosen);
    if (!chosen) return;
    $("c-kl").value = String(chosen.config.kl_bound);
    $("c-reward").value = chosen.config.reward_hyperparameters === "fixed" ? "smooth" : "evidence";
  };
  select.addEventListener("change", show);
  select.value = "paper";
  show();
}

$("admin-form").addEventListener("submit", saveAdmin);
$("admin-forget").addEventListener("click", async () => { await logOut("admin"); showAdmin(); loadSessions(); });
$("create-form").addEventListener("submit", create);
await upgradeStoredTokens();
showAdmin();
loadSessions();
loadPresets();
