// Join a session as a rater (name + join code, or a join link ?session=ID&code=CODE); the
// server keeps the token as this browser's httpOnly cookie, so a returning rater continues.
import { api, param, showError, el } from "./api.js";
import { store, upgradeStoredTokens } from "./store.js";

const $ = (id) => document.getElementById(id);
const errorBox = $("error");

async function start() {
  // The form is handled from the start; its button (disabled in the page) is enabled once
  // the sessions are listed, so an early click can neither submit the form natively
  // (reloading the page) nor join before a session is chosen.
  $("join-form").addEventListener("submit", join);
  await upgradeStoredTokens();
  const wanted = param("session");
  if (param("code")) $("code").value = param("code");
  let sessions = [];
  try {
    sessions = await api("/api/sessions");
  } catch (err) {
    showError(errorBox, err, "Could not load the sessions");
  }
  const select = $("session");
  for (const s of sessions) {
    select.append(el("option", { value: s.id, text: `${s.name} (session ${s.id}, ${s.state})` }));
  }
  if (wanted) select.value = wanted;
  if (wanted && !sessions.some((s) => String(s.id) === wanted)) {
    showError(errorBox, `Session ${wanted} does not exist on this server: check the join link.`);
  }
  showContinue();
  select.addEventListener("change", showContinue);
  $("join-submit").disabled = false;
  $("name").focus();
}

function showContinue() {
  const sid = $("session").value;
  const known = sid ? store.rater(sid) : null;
  const box = $("continue");
  box.replaceChildren();
  box.hidden = !known || param("switch") === "1";
  if (known) {
    box.append("This browser already rates in this session as ",
      el("strong", { text: known.name }), ". ",
      el("a", { class: "button primary", href: `rate.html?session=${sid}`, text: `Continue as ${known.name}` }),
      " or join below under another name.");
  }
}

async function join(event) {
  event.preventDefault();
  const sid = $("session").value;
  const name = $("name").value.trim();
  const code = $("code").value.trim();
  if (!sid) { showError(errorBox, "Choose a session."); return; }
  if (!name) { showError(errorBox, "Type your name (anything the researcher will recognise)."); $("name").focus(); return; }
  if (!code) { showError(errorBox, "Type the join code the researcher gave you, or open their join link."); $("code").focus(); return; }
  $("join-submit").disabled = true;
  try {
    const rater = await api(`/api/sessions/${sid}/raters`,
      { method: "POST", body: { name, join_code: code, cookie: true } });
    store.setRater(sid, rater);
    location.href = `rate.html?session=${sid}`;
  } catch (err) {
    showError(errorBox, err, "Could not join");
    $("join-submit").disabled = false;
  }
}

start();
