// Every call to the service goes through here: the API key (kept in sessionStorage, this
// tab only) is sent as X-API-Key, a 401 says so in the page, and error bodies become text.

const KEY = "saferoute.apiKey";

export class ApiError extends Error {
  constructor(status, message, detail) {
    super(message);
    this.status = status;
    this.detail = detail; // FastAPI's body: a string or a list of {loc, msg}
  }
}

export function apiKey() {
  return sessionStorage.getItem(KEY) || "";
}

export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY, key);
  else sessionStorage.removeItem(KEY);
}

export function notice(text) {
  document.getElementById("notice").textContent = text || "";
}

// "body.missions.2.start.lat: Input should be ..." for each error of a 422
export function describe(detail) {
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
  }
  return typeof detail === "string" ? detail : JSON.stringify(detail);
}

export async function request(path, options = {}) {
  const headers = new Headers(options.headers || {});
  const key = apiKey();
  if (key) headers.set("X-API-Key", key);
  let response;
  try {
    response = await fetch(path, { ...options, headers });
  } catch (err) {
    throw new ApiError(0, `the service is unreachable (${err.message})`);
  }
  if (response.status === 401) {
    const text = key
      ? "The service refused this API key (401). Enter the right key in \"API key\" above."
      : "This service needs an API key (401). Enter it in \"API key\" above and press \"Use key\".";
    notice(text);
    throw new ApiError(401, text);
  }
  if (!response.ok) {
    let body = null;
    try { body = await response.json(); } catch { /* not JSON */ }
    const detail = body && body.detail !== undefined ? body.detail : response.statusText;
    throw new ApiError(response.status, `${response.status}: ${describe(detail)}`, detail);
  }
  return response;
}

export async function getJson(path, options) {
  return (await request(path, options)).json();
}

export async function postJson(path, body) {
  return getJson(path, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
}

export async function getBlob(path) {
  return (await request(path)).blob();
}
