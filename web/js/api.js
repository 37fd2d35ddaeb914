/* The eadc-lab REST API (same origin), its errors in words, the API token,
 * and the banner that shows what went wrong. */
import {$} from "./format.js";

const TOKEN_KEY = "eadc-lab.token";

export class ApiError extends Error {
  constructor(status, detail, path) {
    super(ApiError.words(status, detail, path));
    this.status = status;
    this.detail = detail;
  }

  static words(status, detail, path) {
    if (status === 0) return `The server at ${location.host} cannot be reached (${detail}). Is eadc serve running?`;
    let text;
    if (typeof detail === "string") text = detail;
    else if (Array.isArray(detail)) text = detail.map(e => `${e.key}: ${e.message}`).join("; ");
    else if (detail && typeof detail.detail !== "undefined") return ApiError.words(status, detail.detail, path);
    else text = detail ? JSON.stringify(detail) : "";
    return `${status} on ${path}${text ? ": " + text : ""}`;
  }
}

export async function api(method, path, body) {
  const headers = {Accept: "application/json"};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = `Bearer ${token}`;
  let res;
  try {
    res = await fetch(path, {method, headers, body: body === undefined ? undefined : JSON.stringify(body)});
  } catch (err) {
    throw new ApiError(0, err.message, path);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = text; }
  }
  if (!res.ok) throw new ApiError(res.status, data && data.detail !== undefined ? data.detail : data, path);
  return data;
}

/* --- banner (409, 401, 5xx, network; and notices) ------------------------- */
export function showBanner(text, kind = "error") {
  $("banner-text").textContent = text;
  $("banner").className = `banner ${kind}`;
  $("banner").hidden = false;
}

export function hideBanner() { $("banner").hidden = true; }

export function reportError(err, what) {
  if (!(err instanceof ApiError)) {
    showBanner(`${what}: ${err.message || err}`);
  } else if (err.status === 401) {
    showTokenBox(true);
    showBanner(`${what}: this server needs an API token. Enter it in the "API token" box at the top right `
      + `(the token eadc serve printed at start) and try again. Server said: ${err.message}`, "error");
  } else if (err.status === 0) {
    showBanner(err.message, "error");
  } else if (err.status >= 500) {
    showBanner(`${what}: the server failed (${err.message})`, "error");
  } else {
    showBanner(`${what}: ${err.message}`, "error");
  }
}

/* --- token ------------------------------------------------------------------ */
export function showTokenBox(focus = false) {
  $("token-box").hidden = false;
  $("token").value = localStorage.getItem(TOKEN_KEY) || "";
  if (focus) $("token").focus();
}

export function saveToken(ev) {
  ev.preventDefault();
  const value = $("token").value.trim();
  if (value) localStorage.setItem(TOKEN_KEY, value);
  else localStorage.removeItem(TOKEN_KEY);
  showBanner(value ? "Token saved in this browser: it is sent with Start, Stop, Replay, Notes and Delete."
                   : "Token removed from this browser.", "info");
}
