// SPDX-License-Identifier: GPL-3.0-or-later
// The live view: live mode on/off (POST /api/v1/live), frames announced on /api/v1/live/events (SSE)
// and fetched as 8-bit grey reduced to the view's size (GET /api/v1/live/frame.grey?max=: full
// resolution once zoomed in far enough), newest wins (a frame announced while one is loading replaces
// the waiting one; the statistics shown are those of the frame served, the newest); drawn to the canvas with zoom and pan; histogram, min/max/mean and a saturation warning from the
// frame's statistics. During a run the view shows the run's newest stored slice instead; during a
// laser scan its live deviation map or its newest sector seen from above (the channel list then
// offers those two views).
import { get, post, errorText, fmt } from './api.js';

const canvas = () => document.getElementById('live-canvas');
const view = { zoom: 1, x: 0, y: 0, image: null };
let state = { on: false, available_channels: [] };
// Live frames fetched at once. 2 was measured (bench/console/camera.sh, docs/console.md): no more frames
// painted on a loaded machine, a higher latency; kept at 1.
const kInFlight = 1;
let loading = 0;        // fetches in flight
let drawnId = 0;        // the newest live frame drawn (X-Frame-Id), 0 after a run's slice
let pending = null;     // the newest frame announced while kInFlight were loading
const announced = new Map();  // the last announcements by frame id: the stats of the frame served
let source = null;
const latencies = [];   // ms, frame acquired -> painted, the last 200
const stages = [];      // per frame painted: ms from acquired to announced, fetched, decoded, painted
// The live stream's encoding: 'grey' (the default) or 'png' (frame.png, full size), ?live=png in the
// page's address (the latency bench compares the two).
const encoding = new URLSearchParams(location.search).get('live') === 'png' ? 'png' : 'grey';
let lastFrame = null;   // the newest frame's announcement, for a sharper copy after a zoom
let shownBin = 1;       // the reduction of the frame shown
// Read by the browser tests and by anyone measuring: frames painted and the latency figures.
window.lithoscanLive = { painted: 0, lastFrameId: 0, latencies, stages, p95: null, encoding, bin: 1 };

function channel() { return document.getElementById('live-channel').value; }

function showState(s) {
  state = s;
  const btn = document.querySelector('[data-action="live"]');
  btn.setAttribute('aria-pressed', s.on ? 'true' : 'false');
  btn.textContent = s.on ? 'Live off' : 'Live on';
  btn.dataset.state = s.on ? 'on' : 'off';
  const sel = document.getElementById('live-channel');
  const chans = s.available_channels || [];
  if (!laserMode && sel.options.length !== chans.length) {
    const keep = sel.value;
    sel.replaceChildren(...chans.map((c) => new Option(c, c)));
    if (chans.includes(keep)) sel.value = keep;
  }
  if (s.on && s.channels && s.channels.length) sel.value = s.channels[0];
  document.getElementById('live-empty').hidden = s.on || view.image !== null;
  if (s.counters) showCounters(s.counters);
}

function showCounters(c) {
  document.getElementById('stat-counters').textContent = `${c.shown} / ${c.dropped} (of ${c.acquired})`;
}

function draw() {
  const cv = canvas();
  const ctx = cv.getContext('2d');
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = '#000';
  ctx.fillRect(0, 0, cv.width, cv.height);
  if (!view.image) return;
  // view.image: {source (a bitmap or canvas, maybe reduced), width, height (the frame's own size)}.
  const img = view.image;
  const fit = Math.min(cv.width / img.width, cv.height / img.height);
  const s = fit * view.zoom;
  ctx.imageSmoothingEnabled = view.zoom < 2;
  ctx.setTransform(s, 0, 0, s, cv.width / 2 + view.x - (img.width * s) / 2, cv.height / 2 + view.y - (img.height * s) / 2);
  ctx.drawImage(img.source, 0, 0, img.width, img.height);
}

// The largest side the view needs: the canvas's pixels at the current zoom.
const wantedSide = () => Math.ceil(Math.max(canvas().width, canvas().height) * view.zoom);

// A grey frame (frame.grey's bytes and X-Frame) into a canvas of its own size.
const greyCanvas = document.createElement('canvas');
function greyImage(bytes, meta) {
  const w = meta.width, h = meta.height;
  if (bytes.length !== w * h) throw new Error(`grey frame of ${bytes.length} bytes, ${w} x ${h} expected`);
  if (greyCanvas.width !== w || greyCanvas.height !== h) { greyCanvas.width = w; greyCanvas.height = h; }
  const ctx = greyCanvas.getContext('2d');
  const data = ctx.createImageData(w, h);
  const rgba = new Uint32Array(data.data.buffer);  // little endian: 0xAABBGGRR
  for (let i = 0; i < bytes.length; ++i) rgba[i] = 0xff000000 | (bytes[i] * 0x010101);
  ctx.putImageData(data, 0, 0);
  return { source: greyCanvas, width: meta.frame_width, height: meta.frame_height };
}

function histogram(stats) {
  const cv = document.getElementById('histogram');
  const ctx = cv.getContext('2d');
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (!stats || !stats.histogram) return;
  const h = stats.histogram;
  const peak = Math.max(1, ...h);
  const w = cv.width / h.length;
  for (let i = 0; i < h.length; ++i) {
    const bar = (Math.log1p(h[i]) / Math.log1p(peak)) * cv.height;
    ctx.fillStyle = i === h.length - 1 && h[i] > 0 ? '#d64545' : '#4c9be8';
    ctx.fillRect(i * w, cv.height - bar, Math.max(1, w - 1), bar);
  }
}

function showStats(frame) {
  const stats = frame.channels.find((c) => c.name === channel()) || frame.channels[0];
  if (!stats) return;
  document.getElementById('stat-min').textContent = fmt(stats.min, 0);
  document.getElementById('stat-max').textContent = `${fmt(stats.max, 0)} / ${stats.full_scale}`;
  document.getElementById('stat-mean').textContent = fmt(stats.mean, 1);
  document.getElementById('stat-frame').textContent = `#${frame.id} · ${stats.width}×${stats.height} · z ${fmt(frame.z_um, 1)} µm`;
  const sat = document.getElementById('saturation');
  // Saturation: more than 0.1 % of the pixels at the digitiser's top.
  sat.hidden = !(stats.saturated_fraction > 0.001);
  sat.textContent = `Saturated: ${(stats.saturated_fraction * 100).toFixed(2)} % of the pixels at ${stats.full_scale}: lower the gain or the laser power`;
  sat.dataset.saturated = sat.hidden ? 'false' : 'true';
  histogram(stats);
  if (frame.counters) showCounters(frame.counters);
}

async function paint(url, announcement, fallback = null) {
  let frame = announcement;
  ++loading;
  try {
    let res = await fetch(url, { cache: 'no-store', credentials: 'same-origin' });
    // No deviation map yet (no tunnel step, or no sector processed): the newest sector instead.
    if (!res.ok && fallback) res = await fetch(`/api/v1/live.png?channel=${fallback}&t=${Date.now()}`, { cache: 'no-store', credentials: 'same-origin' });
    if (!res.ok) return;
    // The daemon serves the newest frame: two fetches may get the same one, or overtake each other.
    const servedId = Number(res.headers.get('X-Frame-Id') || 0);
    const live = frame && !frame.again;
    if (live && servedId && servedId <= drawnId) return;
    if (live) frame = announced.get(servedId) || frame;  // newer than announced when the scan is faster than the page
    const now = () => performance.timeOrigin + performance.now();
    let fetched, bin = 1;
    if (res.headers.get('Content-Type') === 'application/octet-stream') {
      const meta = JSON.parse(res.headers.get('X-Frame'));
      const bytes = new Uint8Array(await res.arrayBuffer());
      fetched = now();
      view.image = greyImage(bytes, meta);
      bin = meta.bin;
    } else {
      const blob = await res.blob();
      fetched = now();
      const bitmap = await createImageBitmap(blob);
      view.image = { source: bitmap, width: bitmap.width, height: bitmap.height };
    }
    const decoded = now();
    if (live && servedId && servedId <= drawnId) return;  // the other fetch drew a newer frame meanwhile
    if (live) drawnId = servedId;
    else if (!frame) drawnId = 0;
    shownBin = bin;
    window.lithoscanLive.bin = bin;
    canvas().dataset.bin = String(bin);
    document.getElementById('live-empty').hidden = true;
    draw();
    if (frame && !frame.again) {
      showStats(frame);
      window.lithoscanLive.lastFrameId = frame.id;
      // Painted: after the next frame of the display. Measured on the side: the next frame's fetch
      // starts now, not after the display's frame.
      requestAnimationFrame(() => setTimeout(() => {
        const ms = now() - frame.acquired_unix_us / 1000;
        const t0 = frame.acquired_unix_us / 1000;
        stages.push({ announced: frame.announced - t0, fetched: fetched - t0, decoded: decoded - t0, painted: ms });
        if (stages.length > 200) stages.shift();
        latencies.push(ms);
        if (latencies.length > 200) latencies.shift();
        const sorted = [...latencies].sort((a, b) => a - b);
        window.lithoscanLive.p95 = sorted[Math.min(sorted.length - 1, Math.floor(0.95 * sorted.length))];
        document.getElementById('stat-latency').textContent = `${fmt(ms, 0)} ms (p95 ${fmt(window.lithoscanLive.p95, 0)})`;
      }, 0));
    }
    if (frame && frame.again) return;  // the same frame, sharper: not another frame painted
    window.lithoscanLive.painted++;
    canvas().dataset.frame = String(window.lithoscanLive.painted);
  } catch {
    // A frame that failed to load is skipped: the next one replaces it.
  } finally {
    --loading;
    if (pending && loading < (pending.frame ? kInFlight : 1)) {
      const next = pending;
      pending = null;
      paint(next.url, next.frame, next.fallback);
    }
  }
}

function frameUrl(frame) {
  const chan = encodeURIComponent(channel());
  if (encoding === 'png') return `/api/v1/live/frame.png?channel=${chan}&id=${frame.id}`;
  return `/api/v1/live/frame.grey?channel=${chan}&max=${wantedSide()}&id=${frame.id}`;
}

let liveGeneration = -1;  // the scan the frame ids belong to: a new one (live off and on) counts from 1

function onFrame(frame) {
  if (frame.generation !== liveGeneration) {
    liveGeneration = frame.generation;
    drawnId = 0;
    announced.clear();
  }
  frame.announced = performance.timeOrigin + performance.now();
  lastFrame = frame;
  announced.set(frame.id, frame);
  if (announced.size > 16) announced.delete(announced.keys().next().value);
  const url = frameUrl(frame);
  if (loading >= kInFlight) pending = { url, frame };
  else paint(url, frame);
}

// Zoomed in further than the frame shown resolves: the same (newest) frame again, sharper, unless the
// next one is on its way anyway.
function sharpen() {
  if (!state.on || encoding !== 'grey' || !lastFrame || loading > 0 || shownBin <= 1) return;
  const frameSide = Math.max(view.image ? view.image.width : 0, view.image ? view.image.height : 0);
  if (Math.max(1, Math.floor(frameSide / wantedSide())) >= shownBin) return;
  paint(frameUrl(lastFrame), { ...lastFrame, again: true });
}

// The views of a laser scan in progress (GET /api/v1/live.png?channel=plan|deviation): the newest
// sector seen from above, and the tunnel step's live deviation map.
const laserViews = ['deviation', 'plan'];
let laserMode = false;
let lastLaser = {};

function setLaserMode(on, data) {
  const sel = document.getElementById('live-channel');
  if (on !== laserMode) {
    laserMode = on;
    if (on) {
      sel.replaceChildren(...laserViews.map((v) => new Option(v === 'plan' ? 'plan (newest sector)' : 'deviation map', v)));
      sel.value = 'deviation';
    } else {
      sel.replaceChildren();
      showState(state);  // the detector channels again
    }
    canvas().dataset.view = on ? 'laser' : 'frames';
  }
  if (on && data) {
    lastLaser = data;
    document.getElementById('stat-frame').textContent =
      `sector ${data.sector} of station ${data.station} · ${data.sectors_stored} stored`;
  }
}

// A slice or a sector stored by the run in progress (runs.js announces them with the event's data).
export function showRunSlice(data = {}) {
  if (state.on) return;
  const laser = data.sector !== undefined;
  setLaserMode(laser, data);
  const url = `/api/v1/live.png?channel=${encodeURIComponent(channel())}&t=${Date.now()}`;
  if (loading > 0) pending = { url, frame: null, fallback: laser ? 'plan' : null };
  else paint(url, null, laser ? 'plan' : null);
}

function connect() {
  if (source) source.close();
  source = new EventSource('/api/v1/live/events');
  source.addEventListener('live', (e) => showState(JSON.parse(e.data)));
  source.addEventListener('frame', (e) => onFrame(JSON.parse(e.data)));
}

async function toggle() {
  const msg = document.getElementById('start-message');
  const r = await post('/api/v1/live', { on: !state.on, channel: channel() || undefined });
  if (!r.ok) {
    msg.textContent = `Live mode: ${errorText(r)}`;
    msg.dataset.refused = 'true';
    return;
  }
  msg.textContent = '';
  showState({ ...state, ...r.body });
}

export async function setLive(on) {
  if (state.on === on) return { ok: true };
  const r = await post('/api/v1/live', { on });
  if (r.ok) showState({ ...state, ...r.body });
  return r;
}
export const liveOn = () => state.on;

function zoomBy(f, cx, cy) {
  const cv = canvas();
  const nz = Math.min(64, Math.max(1, view.zoom * f));
  const k = nz / view.zoom;
  // Keep the point under (cx, cy) (canvas pixels from the centre) where it is.
  view.x = cx - (cx - view.x) * k;
  view.y = cy - (cy - view.y) * k;
  view.zoom = nz;
  if (nz === 1) { view.x = 0; view.y = 0; }
  cv.dataset.zoom = String(nz);
  draw();
  sharpen();
}

export async function initLive() {
  const cv = canvas();
  document.querySelector('[data-action="live"]').addEventListener('click', toggle);
  document.getElementById('live-channel').addEventListener('change', async () => {
    if (laserMode) {
      showRunSlice(lastLaser);
      return;
    }
    if (state.on) {
      const r = await post('/api/v1/live', { on: true, channel: channel() });
      if (r.ok) showState({ ...state, ...r.body });
    }
  });
  document.querySelector('[data-action="zoom-in"]').addEventListener('click', () => zoomBy(1.5, 0, 0));
  document.querySelector('[data-action="zoom-out"]').addEventListener('click', () => zoomBy(1 / 1.5, 0, 0));
  document.querySelector('[data-action="zoom-fit"]').addEventListener('click', () => zoomBy(1 / view.zoom, 0, 0));
  const toCanvas = (e) => {
    const r = cv.getBoundingClientRect();
    return [((e.clientX - r.left) / r.width - 0.5) * cv.width, ((e.clientY - r.top) / r.height - 0.5) * cv.height, cv.width / r.width];
  };
  cv.addEventListener('wheel', (e) => {
    e.preventDefault();
    const [x, y] = toCanvas(e);
    zoomBy(e.deltaY < 0 ? 1.25 : 0.8, x, y);
  }, { passive: false });
  let drag = null;
  cv.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY }; cv.setPointerCapture(e.pointerId); });
  cv.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const [, , scale] = toCanvas(e);
    view.x += (e.clientX - drag.x) * scale;
    view.y += (e.clientY - drag.y) * scale;
    drag = { x: e.clientX, y: e.clientY };
    draw();
  });
  cv.addEventListener('pointerup', () => { drag = null; });
  cv.addEventListener('pointercancel', () => { drag = null; });
  const r = await get('/api/v1/live');
  if (r.ok) showState(r.body);
  connect();
  draw();
}
