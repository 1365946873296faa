// SPDX-License-Identifier: GPL-3.0-or-later
// The console's one way to the daemon: same-origin fetches of /api/v1 (the session cookie goes with
// them), answers as {ok, status, body}, and the daemon's own error message for a refusal.

export async function call(method, path, body) {
  const init = { method, headers: {}, credentials: 'same-origin' };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    return { ok: false, status: 0, body: { error: { code: 'unreachable', message: `the daemon is not reachable (${e.message})` } } };
  }
  let parsed = null;
  const text = await res.text();
  try {
    parsed = text ? JSON.parse(text) : null;
  } catch {
    parsed = { raw: text };
  }
  if (res.status === 401) document.dispatchEvent(new CustomEvent('unauthorized'));
  return { ok: res.ok, status: res.status, body: parsed };
}

// The session's role (GET /api/v1/session: read, operator or admin; admin when the daemon needs no
// token). Controls a role may not use are disabled, with the role they need in their title; the API
// refuses them anyway (403).
const rank = { read: 0, operator: 1, admin: 2 };
let role = 'admin';
export function setRole(r) {
  role = rank[r] === undefined ? 'read' : r;
  document.body.dataset.role = role;
}
export const may = (needed) => rank[role] >= rank[needed];
export function guard(elem, needed) {
  if (may(needed)) {
    if (elem.dataset.needsRole) {
      delete elem.dataset.needsRole;
      elem.title = elem.dataset.titleBefore || '';
    }
    return false;
  }
  if (!elem.dataset.needsRole) elem.dataset.titleBefore = elem.title || '';
  elem.dataset.needsRole = needed;
  elem.disabled = true;
  elem.title = `needs role ${needed} (this session: ${role})`;
  return true;
}

export const get = (path) => call('GET', path);
export const post = (path, body) => call('POST', path, body ?? {});
export const put = (path, body) => call('PUT', path, body);

// "message (allowed: a, b)" or "message (limits: lo to hi unit)" from an error answer.
export function errorText(r) {
  const e = r.body && r.body.error;
  if (!e) return `HTTP ${r.status}`;
  let t = e.message || e.code;
  if (Array.isArray(e.allowed) && !t.includes('allowed')) t += ` (allowed: ${e.allowed.join(', ')})`;
  else if ((e.lower !== undefined || e.upper !== undefined) && !t.includes('limit')) {
    t += ` (limits: ${e.lower ?? '−∞'} to ${e.upper ?? '∞'}${e.unit ? ' ' + e.unit : ''})`;
  }
  return t;
}

// Element helper: el('td', {class: 'x', dataset: {run: id}}, 'text', child, ...).
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k === 'class') e.className = v;
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (v === true) e.setAttribute(k, '');
    else if (v !== false && v !== undefined && v !== null) e.setAttribute(k, v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

export function fmt(x, digits = 1) {
  return typeof x === 'number' && Number.isFinite(x) ? x.toFixed(digits) : '–';
}
