// SPDX-License-Identifier: GPL-3.0-or-later
// Property controls generated from the hal property model (GET /api/v1/devices): allowed values as a
// <select>, limits as a number input with its unit, booleans as a checkbox, read-only values as text.
// Every control carries data-property="DEVICE.PROPERTY"; each device shows its health (ready, errors)
// and its back end's counters (data-health-of="DEVICE", data-state ok | errors | down). A refused write shows the daemon's message
// beside the control, and the control returns to the device's value.
import { get, put, errorText, el, guard } from './api.js';

const values = new Map();     // "device.property" -> current value (as the daemon last said)
const specs = new Map();      // "device.property" -> property JSON
const roles = new Map();      // role -> [device names]
const listeners = new Set();
let signature = '';
let refreshing = false;

export const propertyValue = (key) => values.get(key);
export const propertySpec = (key) => specs.get(key);
export const devicesOfRole = (role) => roles.get(role) || [];
export function onPropertyChange(fn) { listeners.add(fn); }
function notify() { for (const fn of listeners) fn(); }

// The one control per property; focus.position_um lives in the focus panel.
function slotFor(key) {
  return key.endsWith('.position_um') && specs.get(key)?.unit === 'um' ? document.getElementById('focus-slot') : null;
}

function controlFor(dev, p, key) {
  const locked = dev.locked_for_run;
  const common = { 'data-property': key, 'aria-label': key, title: p.description || key };
  if (p.read_only || (p.pre_init_only && dev.initialized)) {
    return el('span', { ...common, class: 'value-ro', 'data-readonly': 'true' }, display(p.value));
  }
  let c;
  if (Array.isArray(p.allowed) && p.allowed.length > 0) {
    c = el('select', common, ...p.allowed.map((v) => el('option', { value: String(v) }, String(v))));
  } else if (p.type === 'boolean') {
    c = el('input', { ...common, type: 'checkbox' });
  } else if (p.type === 'integer' || p.type === 'real') {
    c = el('input', { ...common, type: 'number', step: p.type === 'integer' ? '1' : 'any', min: p.lower, max: p.upper });
  } else {
    c = el('input', { ...common, type: 'text' });
  }
  c.disabled = locked;
  guard(c, 'operator');
  c.addEventListener('change', () => write(key, c));
  return c;
}

function display(v) {
  if (typeof v === 'number') return Number.isInteger(v) ? String(v) : String(+v.toFixed(4));
  return String(v);
}

function setControl(c, v) {
  if (!c || c.tagName === 'SPAN') { if (c) c.textContent = display(v); return; }
  if (c.type === 'checkbox') c.checked = !!v;
  else c.value = typeof v === 'number' ? display(v) : String(v);
}

function parse(key, c) {
  const p = specs.get(key);
  if (c.type === 'checkbox') return c.checked;
  if (p.type === 'integer' || p.type === 'real') {
    const n = Number(c.value);
    return c.value.trim() === '' || Number.isNaN(n) ? c.value : n;
  }
  return c.value;
}

function message(key) { return document.querySelector(`[data-message-for="${CSS.escape(key)}"]`); }

// PUT the control's value; on refusal show why and go back to the device's value.
export async function write(key, c, value) {
  const [device, property] = key.split('.');
  const v = value !== undefined ? value : parse(key, c);
  const msg = message(key);
  if (c) c.dataset.pending = 'true';
  const r = await put(`/api/v1/devices/${encodeURIComponent(device)}/properties/${encodeURIComponent(property)}`, { value: v });
  if (c) delete c.dataset.pending;
  if (r.ok) {
    if (msg) { msg.textContent = ''; delete msg.dataset.refused; }
    values.set(key, r.body.value);
    setControl(c || control(key), r.body.value);
    if (c) c.removeAttribute('aria-invalid');
    notify();
    return r;
  }
  if (msg) { msg.textContent = errorText(r); msg.dataset.refused = 'true'; }
  const target = c || control(key);
  if (target) target.setAttribute('aria-invalid', 'true');
  const now = await get(`/api/v1/devices/${encodeURIComponent(device)}/properties/${encodeURIComponent(property)}`);
  if (now.ok) values.set(key, now.body.value);
  setControl(target, values.get(key));
  return r;
}

export const control = (key) => document.querySelector(`[data-property="${CSS.escape(key)}"]`);

function build(list) {
  const root = document.getElementById('devices');
  root.replaceChildren();
  document.getElementById('focus-slot').replaceChildren();
  for (const dev of list) {
    const card = el('div', { class: 'device', dataset: { device: dev.name } },
      el('h3', {}, dev.name, ' ', el('span', { class: 'muted' }, `${dev.role} · ${dev.backend}`),
        el('span', { class: 'muted', dataset: { lockedFor: dev.name } })),
      el('p', { class: 'device-health muted', dataset: { healthOf: dev.name } }));
    for (const p of dev.properties) {
      const key = `${dev.name}.${p.name}`;
      specs.set(key, p);
      const c = controlFor(dev, p, key);
      const unit = p.unit ? el('span', { class: 'unit' }, p.unit) : null;
      const ro = c.tagName === 'SPAN' ? el('span', { class: 'unit' }, p.read_only ? '(read-only)' : '(set at start-up)') : null;
      const limits = p.lower !== undefined || p.upper !== undefined ? el('span', { class: 'unit' }, `${p.lower ?? ''}–${p.upper ?? ''}`) : null;
      const row = el('div', { class: 'prop' }, el('span', { class: 'name' }, p.name),
        el('span', {}, c, unit, limits, ro), el('span', { class: 'prop-msg', 'data-message-for': key, role: 'alert' }));
      (slotFor(key) || card).append(row);
    }
    root.append(card);
  }
}

// Fetches the devices; builds the controls when the set of properties changed, else updates values
// (not the one being edited).
export async function refreshDevices() {
  if (refreshing) return;
  refreshing = true;
  try {
    const r = await get('/api/v1/devices');
    if (!r.ok) return;
    document.getElementById('instrument').textContent = r.body.instrument || '';
    const list = r.body.devices;
    roles.clear();
    for (const d of list) roles.set(d.role, [...(roles.get(d.role) || []), d.name]);
    const sig = list.map((d) => d.name + ':' + d.properties.map((p) => p.name).join(',')).join(';');
    if (sig !== signature) {
      signature = sig;
      build(list);
    }
    for (const dev of list) {
      const lockNote = document.querySelector(`[data-locked-for="${CSS.escape(dev.name)}"]`);
      if (lockNote) lockNote.textContent = dev.locked_for_run ? ' · held by the run' : '';
      const health = document.querySelector(`[data-health-of="${CSS.escape(dev.name)}"]`);
      if (health) {
        // Health first (an error count that grows is what an operator must see), then the back end's counters.
        const counters = Object.entries(dev.counters || {}).map(([k, v]) => `${k} ${v}`).join(' · ');
        health.textContent = `${dev.initialized ? 'ready' : 'not initialised'} · errors ${dev.errors}${counters ? ' · ' + counters : ''}`;
        health.dataset.state = !dev.initialized ? 'down' : dev.errors > 0 ? 'errors' : 'ok';
      }
      for (const p of dev.properties) {
        const key = `${dev.name}.${p.name}`;
        specs.set(key, p);
        values.set(key, p.value);
        const c = control(key);
        if (!c) continue;
        if (c.tagName !== 'SPAN') {
          c.disabled = dev.locked_for_run;
          guard(c, 'operator');
        }
        if (document.activeElement === c || c.dataset.pending) continue;
        setControl(c, p.value);
      }
    }
    notify();
  } finally {
    refreshing = false;
  }
}
