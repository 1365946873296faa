// SPDX-License-Identifier: GPL-3.0-or-later
// The run queue (GET /api/v1/runs and /queue, polled: every console sees the same state), each row
// data-run="ID" data-state="STATE" with progress, time left and pause/resume/abort; the selected run's
// event log (its SSE stream), files with download links and report.
import { get, post, errorText, el, fmt, may } from './api.js';
import { showRunSlice } from './live.js';
import { showModel, showPreview, clearModel } from './model.js';

let selected = null;
let events = null;
let details = new Map();   // id -> GET /runs/{id} of active runs
const terminal = new Set(['done', 'failed', 'aborted', 'interrupted']);

export function selectRun(id) {
  if (selected === id) return;
  selected = id;
  for (const tr of document.querySelectorAll('#runs tr[data-run]')) tr.classList.toggle('selected', tr.dataset.run === id);
  document.getElementById('run-title').textContent = id || '';
  document.getElementById('run-events').replaceChildren();
  clearModel();
  if (events) events.close();
  events = null;
  if (!id) return;
  events = new EventSource(`/api/v1/runs/${encodeURIComponent(id)}/events`);
  for (const kind of ['state', 'start', 'descriptor', 'event', 'resume', 'suspend', 'progress', 'result', 'preview', 'stop', 'warning', 'error']) {
    events.addEventListener(kind, (e) => onDocument(kind, e));
  }
  refreshSelected();
}

function onDocument(kind, e) {
  let doc;
  try {
    doc = JSON.parse(e.data);
  } catch {
    return;
  }
  const body = doc.doc || {};
  // Documents version 2 (Bluesky's event model): an event's values are in its `data`.
  const data = body.data || {};
  const list = document.getElementById('run-events');
  const summary =
    kind === 'state' ? body.state + (body.reason ? `: ${body.reason.message}` : '')
    : kind === 'event' ? (data.slice !== undefined ? `slice ${data.slice} stored${data.z_um != null ? ` at z ${fmt(data.z_um, 2)} µm` : ''}`
      : `sector ${data.sector} of station ${data.station} stored (${data.sectors_stored} in all)`)
    : kind === 'start' ? `start ${body.kind ?? ''} (${body.uid ?? ''})`
    : kind === 'descriptor' ? `descriptor ${body.name ?? ''}: ${Object.keys(body.data_keys || {}).length} data keys`
    : kind === 'resume' ? `resumed from ${body.first_slice ?? body.first_sector ?? 0}`
    : kind === 'suspend' ? `suspended: ${body.reason ?? body.state}`
    : kind === 'progress' ? `${body.step} ${body.stage} ${fmt(100 * (body.fraction || 0), 0)} %`
    : kind === 'result' ? `${body.step}: ${body.state}${body.files ? ' (' + body.files.length + ' files)' : ''}`
    : kind === 'preview' ? `model: generation ${body.generation}${body.final ? ' (final)' : ''}, ${body.slices} slices, ${body.triangles} triangles`
    : kind === 'stop' ? `stop: ${body.exit_status} ${body.state}${body.reason ? ' (' + body.reason + ')' : ''}`
    : JSON.stringify(body).slice(0, 160);
  list.append(el('li', { dataset: { kind, seq: String(doc.seq) } }, `${kind}: ${summary}`));
  while (list.children.length > 300) list.firstChild.remove();
  list.scrollTop = list.scrollHeight;
  if (kind === 'event') showRunSlice(data);
  if (kind === 'preview' && selected) showPreview(selected);
  // A run that has ended sends nothing more: close its stream rather than let EventSource reconnect.
  if ((kind === 'state' && terminal.has(body.state)) && events) events.close();
  if (kind === 'state' || kind === 'result' || kind === 'stop') refreshSelected();
}

async function refreshSelected() {
  if (!selected) return;
  const id = selected;
  const [run, files] = await Promise.all([get(`/api/v1/runs/${encodeURIComponent(id)}`), get(`/api/v1/runs/${encodeURIComponent(id)}/files`)]);
  if (selected !== id) return;
  const report = document.getElementById('run-report');
  report.replaceChildren();
  if (run.ok) {
    const r = run.body;
    const add = (k, v) => report.append(el('dt', {}, k), el('dd', {}, v));
    add('state', r.state);
    add('name', r.name);
    if (r.plan && r.plan.zstack) {
      const z = r.plan.zstack;
      add('z range', `${fmt(z.start_um, 2)} µm, ${z.slices} × ${fmt(z.step_um, 2)} µm`);
    }
    add('stored', `${r.progress.slices_stored ?? r.progress.sectors_stored} of ${r.progress.slices_planned ?? r.progress.sectors_planned}`);
    if (r.timings && r.timings.wall_s !== undefined) add('wall time', `${fmt(r.timings.wall_s, 1)} s`);
    if (r.reason) add('reason', r.reason.message);
    const results = (r.processing && r.processing.results) || [];
    for (const res of results) add(res.step, `${res.state} in ${fmt(res.seconds, 2)} s`);
  }
  const list = document.getElementById('run-files');
  list.replaceChildren();
  if (files.ok) {
    for (const f of files.body.files) {
      const href = `/api/v1/runs/${encodeURIComponent(id)}/files/${f.path.split('/').map(encodeURIComponent).join('/')}`;
      list.append(el('li', {}, el('a', { href, download: f.path.split('/').pop() }, f.path), ` (${(f.bytes / 1024).toFixed(1)} kB)`));
    }
    const summary = files.body.files.find((f) => f.path.endsWith('summary.json'));
    if (summary) loadSummary(id, summary.path);
    showModel(id, files.body.files);
  }
}

async function loadSummary(id, path) {
  const r = await get(`/api/v1/runs/${encodeURIComponent(id)}/files/${path}`);
  if (!r.ok || !r.body || selected !== id) return;
  const report = document.getElementById('run-report');
  const interesting = ['porosity', 'porosity_estimate', 'mean', 'slices'];
  for (const [k, v] of Object.entries(r.body)) {
    if (typeof v === 'number' && interesting.some((w) => k.includes(w))) report.append(el('dt', {}, k), el('dd', {}, fmt(v, 4)));
  }
}

async function control(id, action) {
  const r = await post(`/api/v1/runs/${encodeURIComponent(id)}/${action}`);
  const msg = document.getElementById('start-message');
  if (!r.ok) msg.textContent = `${action}: ${errorText(r)}`;
  refreshRuns();
}

function timeLeft(run) {
  const d = details.get(run.id);
  if (!d || !d.timings || !(d.timings.slices_per_s > 0)) return '–';
  const left = ((d.progress.slices_planned ?? 0) - (d.progress.slices_stored ?? 0)) / d.timings.slices_per_s;
  return left >= 60 ? `${Math.floor(left / 60)} min ${Math.round(left % 60)} s` : `${Math.round(left)} s`;
}

function row(run) {
  const stored = run.slices_stored ?? run.sectors_stored ?? 0;
  const planned = run.slices_planned ?? run.sectors_planned ?? 0;
  const active = run.state === 'running' || run.state === 'paused';
  const button = (action, enabled) =>
    el('button', { type: 'button', 'data-action': action, disabled: !enabled || !may('operator'),
      title: may('operator') ? '' : 'needs role operator', onclick: (e) => { e.stopPropagation(); control(run.id, action); } }, action);
  const tr = el('tr', { dataset: { run: run.id, state: run.state }, class: run.id === selected ? 'selected' : '' },
    el('td', {}, run.name || run.id, el('br'), el('span', { class: 'muted' }, run.id)),
    el('td', { class: 'state' }, run.state, run.reason && terminal.has(run.state) && run.state !== 'done' ? el('div', { class: 'muted' }, run.reason.message) : null),
    el('td', {}, el('progress', { max: String(planned || 1), value: String(stored) }), ` ${stored} / ${planned}`),
    el('td', {}, active ? timeLeft(run) : ''),
    el('td', { class: 'actions' }, button('pause', run.state === 'running'), button('resume', run.state === 'paused'),
      button('abort', !terminal.has(run.state))));
  tr.addEventListener('click', () => selectRun(run.id));
  return tr;
}

let refreshing = false;
export async function refreshRuns() {
  if (refreshing) return;
  refreshing = true;
  try {
    const [runs, queue] = await Promise.all([get('/api/v1/runs'), get('/api/v1/queue')]);
    if (!runs.ok) return;
    const list = runs.body.runs.slice().reverse();   // newest first
    for (const r of list.filter((x) => x.state === 'running' || x.state === 'paused')) {
      const d = await get(`/api/v1/runs/${encodeURIComponent(r.id)}`);
      if (d.ok) details.set(r.id, d.body);
    }
    const tbody = document.querySelector('#runs tbody');
    const old = new Map([...tbody.children].map((tr) => [tr.dataset.run, tr]));
    const rows = list.slice(0, 50).map((r) => {
      const prev = old.get(r.id);
      const fresh = row(r);
      // Replace a row only when it changed, so clicks and tests do not race a rebuild.
      return prev && prev.outerHTML === fresh.outerHTML ? prev : fresh;
    });
    tbody.replaceChildren(...rows);
    if (queue.ok) {
      const q = queue.body;
      const held = document.getElementById('queue-held');
      held.hidden = !q.held;
      held.querySelector('span').textContent = q.held ? `Queue held: ${q.reason}` : '';
      document.getElementById('queue-state').textContent =
        `${q.queued} queued${q.active ? ' · running ' + q.active : ''}${q.waiting_for_live ? ' · waiting for live mode to end' : ''}`;
    }
    if (selected && old.get(selected)?.dataset.state !== list.find((r) => r.id === selected)?.state) refreshSelected();
  } finally {
    refreshing = false;
  }
}

export function initRuns() {
  document.querySelector('[data-action="release-queue"]').addEventListener('click', async () => {
    await post('/api/v1/queue/resume');
    refreshRuns();
  });
}
