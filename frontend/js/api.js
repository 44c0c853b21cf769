// The HTTP API, with readable errors: every failure becomes an ApiError whose message is
// the server's `detail` (or what went wrong on the way), never a bare status code.

export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;  // 0: the server could not be reached
  }
  get retryable() { return this.status === 0 || this.status === 429 || this.status >= 500; }
}

function describe(status, data, text) {
  const detail = data && data.detail;
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => (d && d.msg ? `${(d.loc || []).join(".")}: ${d.msg}` : String(d)))
      .join("; ");
  }
  if (text && text.length < 300) return `${status}: ${text}`;
  return `the server answered ${status}`;
}

/** `caller`: whose httpOnly cookie the request uses, "admin" or "rater:<session id>"
 *  (app/api/cookies.py); without it the request carries no identity. */
export async function api(path, { method = "GET", body, caller, signal } = {}) {
  const headers = {};
  if (caller) headers["X-Handover-Caller"] = caller;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, {
      method, headers, signal, body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(0, "the server could not be reached (network error)");
  }
  const text = await response.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = null; }
  if (!response.ok) throw new ApiError(response.status, describe(response.status, data, text));
  return data;
}

/** Download a file that needs a caller's cookie (a plain link cannot name it). */
export async function download(path, caller, fallbackName) {
  let response;
  try {
    response = await fetch(path, { headers: caller ? { "X-Handover-Caller": caller } : {} });
  } catch {
    throw new ApiError(0, "the server could not be reached (network error)");
  }
  if (!response.ok) {
    const text = await response.text();
    let data = null;
    try { data = JSON.parse(text); } catch { data = null; }
    throw new ApiError(response.status, describe(response.status, data, text));
  }
  const disposition = response.headers.get("Content-Disposition") || "";
  const match = /filename="([^"]+)"/.exec(disposition);
  const blob = await response.blob();
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = match ? match[1] : fallbackName;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

export function newClientId() {
  if (crypto.randomUUID) return crypto.randomUUID();
  return `${Date.now().toString(36)}-${Math.random().toString(36).slice(2, 12)}`;
}

export function param(name) {
  return new URLSearchParams(location.search).get(name);
}

/** Put a message into an element meant for errors (role=alert), or clear it. */
export function showError(element, err, prefix = "") {
  if (!element) return;
  if (!err) { element.textContent = ""; return; }
  const message = err instanceof Error ? err.message : String(err);
  element.textContent = prefix ? `${prefix}: ${message}` : message;
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export function fmt(value, digits = 2) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : value.toFixed(digits);
  return String(value);
}
