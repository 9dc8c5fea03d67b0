// isocast viewer: the JSON API under /v1 (bearer token from the URL
// fragment, JSON error bodies turned into ApiError naming the field) and
// latest-wins request channels.

const token = new URLSearchParams(location.hash.slice(1)).get('token');

// A refused request: the server's {"error", "field", "code"?} body, or the
// HTTP status.
export class ApiError extends Error {
  constructor(status, message, field, code) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.field = field || null;
    this.code = code || null;  // e.g. "render_unknown": this node holds no such render
  }
  describe() {
    return `${this.message}${this.field ? ` (field: ${this.field})` : ''} [HTTP ${this.status}]`;
  }
}

// fetch('/v1' + path) with the token and a JSON body when `json` is given;
// `accept`: the Accept header (frames: image/jpeg or image/png).
export function api(path, { method = 'GET', json, signal, accept } = {}) {
  const headers = {};
  if (token) headers.Authorization = 'Bearer ' + token;
  if (accept) headers.Accept = accept;
  const init = { method, headers, signal };
  if (json !== undefined) {
    headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(json);
  }
  return fetch('/v1' + path, init);
}

// Throws ApiError for a non-2xx answer, reading the JSON error body if any.
export async function check(response) {
  if (response.ok) return response;
  let message = response.statusText || 'request failed', field = null, code = null;
  try {
    const body = await response.json();
    if (body && body.error) { message = body.error; field = body.field; code = body.code; }
  } catch (_) { /* not JSON: keep the status text */ }
  throw new ApiError(response.status, message, field, code);
}

export async function apiJson(path, options) {
  const r = await check(await api(path, options));
  return r.json();
}

export function isAbort(err) {
  return err && err.name === 'AbortError';
}

// Latest wins: starting a request aborts the one still in flight on the
// same channel (the server also drops our superseded pending renders).
export class Channel {
  constructor() { this.controller = null; }
  start() {
    if (this.controller) this.controller.abort();
    this.controller = new AbortController();
    return this.controller.signal;
  }
  done(signal) {
    if (this.controller && this.controller.signal === signal) this.controller = null;
  }
  get active() { return this.controller !== null; }
}
