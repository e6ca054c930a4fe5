// REST client for the aggregator: JSON in and out, {"error"} bodies as ApiError, and the token login on 401.

import { $ } from './util.js';

/** An error answered by the server (status >= 400) or a network failure (status 0); `body` is the parsed answer (its extra fields, e.g. a refused fit's residuals). */
export class ApiError extends Error {
  constructor(status, message, body = null) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.body = body;
  }
}

let loginPromise = null;
const loginListeners = [];

/** Registers a callback run after a successful login (the live socket reconnects with the new cookie). */
export function onLogin(fn) {
  loginListeners.push(fn);
}

/**
 * Calls the API at a path relative to the page (e.g. 'api/sessions'), returning parsed JSON,
 * text for non-JSON answers, or null for 204. A 401 opens the login box and retries once signed in.
 */
export async function api(method, path, body) {
  for (;;) {
    let res;
    try {
      res = await fetch(path, {
        method,
        credentials: 'same-origin',
        // X-Boothcap marks a bodiless write as this page's own: the aggregator refuses writes
        // that a cross-site form or beacon could send (no JSON type, no custom header).
        headers: body === undefined
          ? { Accept: 'application/json', 'X-Boothcap': '1' }
          : { 'Content-Type': 'application/json', Accept: 'application/json', 'X-Boothcap': '1' },
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: 'no-store',
      });
    } catch (err) {
      throw new ApiError(0, `Aggregator unreachable (${method} ${path})`);
    }
    if (res.status === 401 && !path.endsWith('api/login')) {
      await requireLogin();
      continue;
    }
    return parse(res, method, path);
  }
}

async function parse(res, method, path) {
  if (res.status === 204) return null;
  const type = res.headers.get('Content-Type') || '';
  const text = await res.text();
  let data = text;
  if (type.includes('json') && text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) {
    const message = data && typeof data === 'object' && typeof data.error === 'string'
      ? data.error
      : `${method} ${path} failed: ${res.status} ${res.statusText}`;
    throw new ApiError(res.status, message, data && typeof data === 'object' ? data : null);
  }
  return data;
}

/** Opens the login box (once, however many requests are waiting) and resolves when signed in. */
export function requireLogin() {
  if (!loginPromise) {
    loginPromise = showLogin().finally(() => {
      loginPromise = null;
    });
  }
  return loginPromise;
}

function showLogin() {
  const box = $('login');
  const form = $('login-form');
  const input = $('login-token');
  const error = $('login-error');
  const submit = $('login-submit');
  box.hidden = false;
  error.hidden = true;
  input.value = '';
  setTimeout(() => input.focus(), 0);
  return new Promise((resolve) => {
    const onSubmit = async (ev) => {
      ev.preventDefault();
      const token = input.value.trim();
      if (!token) {
        error.textContent = 'Enter the token.';
        error.hidden = false;
        return;
      }
      submit.disabled = true;
      try {
        await api('POST', 'api/login', { token });
        form.removeEventListener('submit', onSubmit);
        box.hidden = true;
        resolve();
        for (const fn of loginListeners) fn();
      } catch (err) {
        error.textContent = err.status === 401 || err.status === 403 ? 'Wrong token.' : err.message;
        error.hidden = false;
        input.select();
      } finally {
        submit.disabled = false;
      }
    };
    form.addEventListener('submit', onSubmit);
  });
}
