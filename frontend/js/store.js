// What the browser remembers: each session's rater (id and name), whether it logged in as
// the admin, and answers not yet acknowledged. No token: the server keeps those as
// httpOnly cookies that no script reads, and a request names the one it uses
// (api.js `caller`; docs/server.md, "Tokens in the browser").
import { api } from "./api.js";

const RATER = (sessionId) => `handover.rater.${sessionId}`;
const RATER_PREFIX = "handover.rater.";
const ADMIN = "handover.admin";
const ADMIN_LOGGED_IN = "cookie";
const OUTBOX = (sessionId) => `handover.outbox.${sessionId}`;

function read(key) {
  try { return JSON.parse(localStorage.getItem(key)); } catch { return null; }
}

export const store = {
  rater(sessionId) { return read(RATER(sessionId)); },
  setRater(sessionId, rater) {
    localStorage.setItem(RATER(sessionId), JSON.stringify({ id: rater.id, name: rater.name }));
  },
  forgetRater(sessionId) { localStorage.removeItem(RATER(sessionId)); },
  /** The sessions this browser rates in. */
  raterSessions() {
    return Object.keys(localStorage).filter((k) => k.startsWith(RATER_PREFIX))
      .map((k) => k.slice(RATER_PREFIX.length));
  },
  isAdmin() { return localStorage.getItem(ADMIN) === ADMIN_LOGGED_IN; },
  setAdmin(loggedIn) {
    if (loggedIn) localStorage.setItem(ADMIN, ADMIN_LOGGED_IN); else localStorage.removeItem(ADMIN);
  },
  /** The caller to read a session as: the admin if logged in, else the session's rater. */
  readCaller(sessionId) {
    if (this.isAdmin()) return "admin";
    return this.rater(sessionId) ? `rater:${sessionId}` : "";
  },
  /** An answer sent but not yet acknowledged (kept across reloads, resent as it was). */
  outbox(sessionId) { return read(OUTBOX(sessionId)); },
  setOutbox(sessionId, request) {
    if (request) localStorage.setItem(OUTBOX(sessionId), JSON.stringify(request));
    else localStorage.removeItem(OUTBOX(sessionId));
  },
};

/** Clear a cookie on the server (`admin` or `rater:<session id>`) and forget it here. */
export async function logOut(caller) {
  if (caller === "admin") store.setAdmin(false);
  else store.forgetRater(caller.slice("rater:".length));
  try { await api("/api/logout", { method: "POST", body: { caller } }); } catch { /* gone already */ }
}

/** Tokens an older version of these pages kept in localStorage become cookies, once: a
 *  returning rater stays the same rater, and no token is left where scripts read it. */
export async function upgradeStoredTokens() {
  const kept = [];
  const admin = localStorage.getItem(ADMIN);
  if (admin && admin !== ADMIN_LOGGED_IN) kept.push([ADMIN, admin]);
  for (const sid of store.raterSessions()) {
    const rater = store.rater(sid);
    if (rater && rater.token) kept.push([RATER(sid), rater.token]);
  }
  for (const [key, token] of kept) {
    let out;
    try {
      out = await api("/api/login", { method: "POST", body: { token } });
    } catch (err) {
      if (err.status === 401) localStorage.removeItem(key);  // a token the server does not know
      continue;  // anything else (unreachable, busy): kept, and tried again on the next page
    }
    localStorage.removeItem(key);
    if (out.caller === "admin") store.setAdmin(true);
    else store.setRater(out.rater.session_id, out.rater);
  }
}
