// SPDX-License-Identifier: GPL-3.0-or-later
// The console's start: ask whether this client is logged in (GET /api/v1/session); show the login
// prompt or the console; then keep the devices and the queue fresh (every console polls the same
// daemon, so two consoles show the same state) and wire the stop-all button. A session whose token's
// role may not use a control sees it disabled (roles: docs/api.md#tokens-and-roles).
import { get, post, errorText, setRole, guard } from './api.js';
import { initLive } from './live.js';
import { refreshDevices } from './devices.js';
import { initZstack } from './zstack.js';
import { initRuns, refreshRuns } from './runs.js';

let started = false;

// What each button needs beyond reading; zooming and logging in need nothing.
const actionRole = { 'release-queue': 'admin' };
const free = new Set(['zoom-in', 'zoom-out', 'zoom-fit', 'login']);
function applyRole() {
  for (const b of document.querySelectorAll('[data-action]')) {
    if (!free.has(b.dataset.action)) guard(b, actionRole[b.dataset.action] || 'operator');
  }
  for (const c of document.querySelectorAll('.zstack-panel input, .zstack-panel select, .live-panel select')) guard(c, 'operator');
}

function connection(state) {
  const b = document.getElementById('connection');
  b.dataset.state = state;
  b.textContent = document.body.dataset.role && document.body.dataset.role !== 'admin' && state === 'connected'
    ? `${state} (${document.body.dataset.role})` : state;
}

function showLogin(message) {
  document.getElementById('app').hidden = true;
  document.getElementById('login').hidden = false;
  document.getElementById('login-message').textContent = message || '';
  connection('login required');
}

async function stopAll() {
  const r = await post('/api/v1/stop');
  const banner = document.getElementById('banner');
  banner.hidden = false;
  if (r.ok) {
    // What each device did (docs/safety.md); a device that could not be made safe is named first.
    const failed = (r.body.safe_state || []).filter((d) => !d.ok);
    const safe = (r.body.safe_state || []).filter((d) => d.ok && (d.action || Object.keys(d.settings || {}).length))
      .map((d) => `${d.device}: ${[d.action, ...Object.entries(d.settings || {}).map(([k, v]) => `${k} = ${v}`)].filter(Boolean).join(', ')}`);
    banner.textContent = (failed.length ? `NOT SAFE: ${failed.map((d) => `${d.device} (${d.error})`).join('; ')}. ` : '') +
      `Stop-all: ${r.body.stopped.join('; ')}. ${safe.join('; ')}.`;
    banner.dataset.state = failed.length ? 'failed' : 'stopped';
  } else {
    banner.textContent = `Stop-all failed: ${errorText(r)}`;
    banner.dataset.state = 'failed';
  }
  refreshRuns();
  refreshDevices();
}

async function poll() {
  const h = await get('/healthz');
  connection(h.ok ? 'connected' : 'disconnected');
  if (h.ok) await Promise.all([refreshRuns(), refreshDevices()]);
  applyRole();
}

async function startConsole(session) {
  if (started) return;
  started = true;
  setRole(session && session.caller ? session.caller.role : 'admin');
  document.getElementById('login').hidden = true;
  document.getElementById('app').hidden = false;
  await refreshDevices();
  await Promise.all([initLive(), initZstack()]);
  initRuns();
  await refreshRuns();
  applyRole();
  connection('connected');
  document.body.dataset.ready = 'true';
  setInterval(poll, 1000);
}

async function boot() {
  document.getElementById('stop-all').addEventListener('click', stopAll);
  document.addEventListener('unauthorized', () => { if (!started) showLogin(); });
  document.getElementById('login-form').addEventListener('submit', async (e) => {
    e.preventDefault();
    const r = await post('/api/v1/session', { token: document.getElementById('login-token').value });
    if (r.ok) startConsole(r.body);
    else showLogin(errorText(r));
  });
  const s = await get('/api/v1/session');
  if (s.ok && s.body.authenticated) startConsole(s.body);
  else showLogin(s.ok ? '' : errorText(s));
}

boot();
