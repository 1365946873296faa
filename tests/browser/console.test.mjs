// SPDX-License-Identifier: GPL-3.0-or-later
// The operator console in a real browser: Debian's chromium, headless, driven by puppeteer-core, against
// a lithoscand with the simulated confocal on a free loopback port. CTest label: browser.
//   node console.test.mjs --lithoscand PATH --out DIR [--chromium PATH]
// Exits 0 when every check passes, 1 on the first failure, 77 when chromium or puppeteer-core is absent.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const args = Object.fromEntries(
  process.argv.slice(2).reduce((acc, a, i, all) => (a.startsWith('--') ? [...acc, [a.slice(2), all[i + 1]]] : acc), []));
const out = path.resolve(args.out || 'browser-screenshots');
const chromium = args.chromium || ['/usr/bin/chromium', '/usr/bin/chromium-browser'].find((p) => fs.existsSync(p));
if (!args.lithoscand || !fs.existsSync(args.lithoscand)) {
  console.error('needs --lithoscand PATH (the daemon under test)');
  process.exit(2);
}
if (!chromium) {
  console.log('SKIP: needs Chromium (Debian package chromium: tools/install-deps.sh)');
  process.exit(77);
}
let puppeteer;
try {
  puppeteer = (await import('puppeteer-core')).default;
} catch {
  console.log('SKIP: needs puppeteer-core (npm ci in tests/browser: tools/install-deps.sh)');
  process.exit(77);
}

const t0 = Date.now();
const elapsed = () => ((Date.now() - t0) / 1000).toFixed(1);
fs.mkdirSync(out, { recursive: true });
const work = fs.mkdtempSync(path.join(os.tmpdir(), 'lithoscan-browser-'));
const daemons = [];
let browser;
let failures = 0;

function profile(timeScale) {
  return `name: Browser-test confocal
devices:
  - {name: laser, role: laser_source, backend: sim-confocal}
  - {name: objectives, role: objective_turret, backend: sim-confocal}
  - {name: scanner, role: scan_head, backend: sim-confocal, settings: {format_x: 256, format_y: 256}}
  - {name: focus, role: focus_drive, backend: sim-confocal, settings: {speed_um_s: 2000, settle_ms: 1}}
  - {name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}
  - {name: reflection, role: detector, backend: sim-confocal, channel: reflection}
  - {name: transmission, role: detector, backend: sim-confocal, channel: transmission}
backends:
  sim-confocal:
    seed: 77
    time_scale: ${timeScale}
    focus_range_um: [-100, 400]
    phantom: {size_um: [1000, 1000, 300]}
`;
}

const sourceDir = path.resolve(path.dirname(new URL(import.meta.url).pathname), '../..');
// The shipped simulated tunnel scanner with its design file made absolute.
// config/sim-tunnel.yaml; `sectorMs` > 0 paces every sector that much later (the simulator's
// extra_sector_ms, in wall time whatever the time scale or the machine's speed).
function tunnelProfile(sectorMs = 0) {
  const text = fs.readFileSync(path.join(sourceDir, 'config/sim-tunnel.yaml'), 'utf8')
    .replace('design_file: designs/example-circular.yaml', `design_file: ${path.join(sourceDir, 'config/designs/example-circular.yaml')}`)
    .replace(/^ {4}# faults: .*$/m, sectorMs > 0 ? `    faults: {extra_sector_ms: ${sectorMs}}` : '$&');
  if (sectorMs > 0 && !text.includes(`extra_sector_ms: ${sectorMs}}`)) throw new Error('config/sim-tunnel.yaml lost its faults line');
  return text;
}

async function startDaemon(name, env = {}, config = '', profileText = '') {
  const dir = path.join(work, name);
  fs.mkdirSync(dir, { recursive: true });
  fs.writeFileSync(path.join(dir, 'profile.yaml'), profileText || profile(0.1));
  const extra = [];
  if (config) {
    fs.writeFileSync(path.join(dir, 'lithoscand.yaml'), config);
    extra.push('--config', path.join(dir, 'lithoscand.yaml'));
  }
  const portFile = path.join(dir, 'port');
  const log = fs.openSync(path.join(dir, 'lithoscand.log'), 'a');
  const child = spawn(args.lithoscand, ['--listen', '127.0.0.1:0', '--storage', path.join(dir, 'storage'), '--profile',
    path.join(dir, 'profile.yaml'), '--port-file', portFile, ...extra], { stdio: ['ignore', log, log], env: { ...process.env, ...env } });
  daemons.push(child);
  for (let i = 0; i < 300; ++i) {
    if (fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim()) {
      const url = `http://127.0.0.1:${fs.readFileSync(portFile, 'utf8').trim()}`;
      try {
        if ((await fetch(url + '/healthz')).ok) return { url, dir, child };
      } catch { /* not yet */ }
    }
    if (child.exitCode !== null) break;
    await sleep(50);
  }
  throw new Error(`lithoscand did not start; its log:\n${fs.readFileSync(path.join(dir, 'lithoscand.log'), 'utf8')}`);
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function until(what, fn, timeoutMs = 15000) {
  const end = Date.now() + timeoutMs;
  let last;
  while (Date.now() < end) {
    try {
      last = await fn();
      if (last) return last;
    } catch (e) {
      last = e;
    }
    await sleep(50);
  }
  throw new Error(`timed out waiting for ${what} (last: ${last instanceof Error ? last.message : JSON.stringify(last)})`);
}

// Waits for `fn` as long as `progress` (the daemon's or the page's state: sectors stored, views painted)
// keeps changing: fails when it has stood still for `stallMs`, not after a fixed time, so a loaded machine
// that is slow but working does not fail the check.
async function whileProgressing(what, fn, progress, stallMs = 60000) {
  let last = await progress();
  let since = Date.now();
  for (;;) {
    const r = await fn().catch(() => null);
    if (r) return r;
    const now = await progress().catch(() => last);
    if (JSON.stringify(now) !== JSON.stringify(last)) {
      last = now;
      since = Date.now();
    } else if (Date.now() - since > stallMs) {
      throw new Error(`timed out waiting for ${what}: nothing moved for ${stallMs / 1000} s (last: ${JSON.stringify(last)})`);
    }
    await sleep(100);
  }
}

async function check(name, fn) {
  const t = Date.now();
  try {
    await fn();
    console.log(`ok   ${name} (${((Date.now() - t) / 1000).toFixed(1)} s)`);
  } catch (e) {
    ++failures;
    console.log(`FAIL ${name}: ${e.message}`);
  }
}

async function api(base, method, p, body) {
  const r = await fetch(base + p, { method, headers: body ? { 'Content-Type': 'application/json' } : {}, body: body ? JSON.stringify(body) : undefined });
  return { status: r.status, body: await r.json().catch(() => null) };
}

async function openConsole(url, viewport = { width: 1280, height: 800 }) {
  const page = await browser.newPage();
  await page.setViewport(viewport);
  page.problems = [];
  page.on('console', (m) => { if (m.type() === 'error') page.problems.push(`console: ${m.text()}`); });
  page.on('pageerror', (e) => page.problems.push(`page error: ${e.message}`));
  page.on('requestfailed', (r) => {
    const err = r.failure()?.errorText || '';
    if (!err.includes('ERR_ABORTED')) page.problems.push(`request failed: ${r.url()} ${err}`);
  });
  page.on('request', (r) => { if (!r.url().startsWith(url) && !r.url().startsWith('data:') && !r.url().startsWith('blob:')) page.problems.push(`foreign request: ${r.url()}`); });
  await page.goto(url + '/', { waitUntil: 'load' });
  return page;
}

// `tall`: the page's top `tall` pixels (live view, z-stack, runs, the selected run) rather than the viewport.
const shot = (page, name, tall = 0) =>
  page.screenshot({ path: path.join(out, `${name}.png`), ...(tall ? { clip: { x: 0, y: 0, width: 1280, height: tall }, captureBeyondViewport: true } : {}) });
// The model canvas sampled on a 160 x 100 grid: the RGB of each sample (the canvas keeps its drawing buffer).
const kSamples = 160 * 100;
const modelPixels = (page) => page.$eval('[data-view="model"] canvas', (c) => {
  const g = document.createElement('canvas');
  g.width = 160; g.height = 100;
  const x = g.getContext('2d');
  x.drawImage(c, 0, 0, 160, 100);
  return Array.from(x.getImageData(0, 0, 160, 100).data).filter((_, i) => i % 4 !== 3);
});
const rgbDistance = (a, b, i) => Math.abs(a[i] - b[i]) + Math.abs(a[i + 1] - b[i + 1]) + Math.abs(a[i + 2] - b[i + 2]);
// Samples away from the view's background (0x15181d) by more than a little.
const painted = (px) => {
  let n = 0;
  for (let i = 0; i < px.length; i += 3) n += Math.abs(px[i] - 0x15) + Math.abs(px[i + 1] - 0x18) + Math.abs(px[i + 2] - 0x1d) > 12;
  return n;
};
// The growing model's header as the daemon serves it (docs/file-formats.md "preview.bin"): null before the first.
async function previewHeader(base, id) {
  const r = await fetch(`${base}/api/v1/runs/${id}/preview`);
  if (r.status !== 200) return null;
  const dv = new DataView(await r.arrayBuffer());
  return { generation: Number(dv.getBigUint64(16, true)), slices: dv.getUint32(24, true), triangles: dv.getUint32(36, true), final: (dv.getUint32(12, true) & 1) !== 0 };
}
const model = (page) => page.$eval('[data-view="model"]', (v) => ({ ...v.dataset, text: v.textContent }));

// Expected refusals (the out-of-limits focus) log a failed resource load in the console: not a page error.
const realProblems = (page) => page.problems.filter((p) => !/status of (400|404|409)/.test(p));

try {
  const d = await startDaemon('main');
  browser = await puppeteer.launch({
    executablePath: chromium,
    headless: true,
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-dev-shm-usage', '--no-first-run', '--disable-extensions',
      '--disable-background-networking',
      '--disable-renderer-backgrounding', '--disable-background-timer-throttling', '--disable-backgrounding-occluded-windows', '--disable-component-update', '--disable-sync', '--metrics-recording-only'],
  });
  const page = await openConsole(d.url);
  let runId;

  await check('the console loads from the daemon with no page errors and a Content-Security-Policy', async () => {
    await page.waitForSelector('body[data-ready="true"]', { timeout: 15000 });
    const res = await fetch(d.url + '/');
    const csp = res.headers.get('content-security-policy') || '';
    if (!csp.includes("script-src 'self'")) throw new Error(`CSP is '${csp}'`);
    if (/<script(?![^>]*src=)/.test(await res.text())) throw new Error('index.html has an inline script');
    await until('the property controls', () => page.$('[data-property="laser.wavelength_nm"]'));
    await shot(page, '01-loaded');
    if (realProblems(page).length) throw new Error(realProblems(page).join('; '));
  });

  await check('live on: the live view changes at the frame rate', async () => {
    await page.click('[data-action="live"]');
    await until('live on', async () => (await api(d.url, 'GET', '/api/v1/live')).body.on);
    await page.waitForFunction(() => window.lithoscanLive.painted >= 2, { timeout: 10000 });
    // Two more frames painted, each newer: at least one a second unloaded (the simulator at time scale 0);
    // under load (CI runs two tests side by side) the same frames take longer, so the window follows them.
    const a = await page.evaluate(() => ({ n: window.lithoscanLive.painted, id: window.lithoscanLive.lastFrameId, t: performance.now() }));
    await page.waitForFunction((n, id) => window.lithoscanLive.painted >= n + 2 && window.lithoscanLive.lastFrameId > id,
      { timeout: 15000 }, a.n, a.id).catch(() => {});
    const b = await page.evaluate(() => ({ n: window.lithoscanLive.painted, id: window.lithoscanLive.lastFrameId, t: performance.now(), p95: window.lithoscanLive.p95 }));
    const state = (await api(d.url, 'GET', '/api/v1/live')).body;
    const seconds = (b.t - a.t) / 1000;
    console.log(`     live: ${b.n - a.n} frames painted in ${seconds.toFixed(2)} s; frames acquired ${state.counters.acquired}, shown ${state.counters.shown}, ` +
      `dropped ${state.counters.dropped}; ready->painted p95 ${b.p95?.toFixed(0)} ms`);
    if (!(b.n - a.n >= 2) || b.id <= a.id) throw new Error(`the view did not change in 15 s: ${JSON.stringify({ a, b })}`);
    await shot(page, '02-live', 1000);
  });

  await check('the live stream: frames as 8-bit grey reduced to the view, the same picture at full resolution', async () => {
    const encoding = await page.evaluate(() => window.lithoscanLive.encoding);
    if (encoding !== 'grey') throw new Error(`the live view's encoding is ${encoding}`);
    // Live mode is on (the check before): both sizes of one frame, retried until the two requests
    // happened to get the same frame id.
    let full, small;
    for (let i = 0; i < 50; ++i) {
      [full, small] = await page.evaluate(async () => Promise.all(['', '&max=64'].map(async (q) => {
        const res = await fetch(`/api/v1/live/frame.grey?channel=fluorescence${q}`);
        if (!res.ok) return { status: res.status };
        const px = new Uint8Array(await res.arrayBuffer());
        return { status: res.status, meta: JSON.parse(res.headers.get('X-Frame')), n: px.length, mean: px.reduce((a, b) => a + b, 0) / px.length };
      })));
      if (full.status === 200 && small.status === 200 && full.meta.id === small.meta.id) break;
      await sleep(20);
    }
    if (full.meta.id !== small.meta.id) throw new Error(`never the same frame twice: ${JSON.stringify({ full: full.meta, small: small.meta })}`);
    const m = full.meta, s = small.meta;
    if (m.bin !== 1 || m.width !== m.frame_width || full.n !== m.width * m.height) throw new Error(`full resolution: ${JSON.stringify(m)}, ${full.n} bytes`);
    const bin = Math.floor(Math.max(m.frame_width, m.frame_height) / 64);
    if (s.bin !== bin || s.width !== Math.ceil(m.frame_width / bin) || small.n !== s.width * s.height || s.frame_width !== m.frame_width) {
      throw new Error(`max=64 of a ${m.frame_width}-wide frame: ${JSON.stringify(s)}, ${small.n} bytes`);
    }
    // Binning averages: the reduced frame's mean grey is the full frame's (within the rounding of the stretch).
    if (Math.abs(small.mean - full.mean) > 3) throw new Error(`mean grey ${small.mean.toFixed(1)} reduced, ${full.mean.toFixed(1)} at full resolution`);
    const bad = await api(d.url, 'GET', '/api/v1/live/frame.grey?max=wide');
    if (bad.status !== 400 || !JSON.stringify(bad.body).includes("'max'")) throw new Error(`max=wide: ${bad.status} ${JSON.stringify(bad.body)}`);
    console.log(`     frame.grey: ${m.frame_width} x ${m.frame_height}, bin ${s.bin} at max=64: ${s.width} x ${s.height}; mean grey ${full.mean.toFixed(1)} / ${small.mean.toFixed(1)}`);
  });

  await check('live off and on again: the view goes on with the new scan (its frame ids start again at 1)', async () => {
    await page.click('[data-action="live"]');
    await page.waitForSelector('[data-action="live"][data-state="off"]', { timeout: 10000 });
    const before = await page.evaluate(() => window.lithoscanLive.painted);
    await page.click('[data-action="live"]');
    await page.waitForSelector('[data-action="live"][data-state="on"]', { timeout: 10000 });
    await page.waitForFunction((n) => window.lithoscanLive.painted >= n + 2, { timeout: 20000 }, before)
      .catch(async () => { throw new Error(`painted ${before} before, ${await page.evaluate(() => window.lithoscanLive.painted)} 20 s after live on again`); });
  });

  await check('set the laser line to 561 from its control and read it back from the API', async () => {
    await page.select('[data-property="laser.wavelength_nm"]', '561');
    await until('laser.wavelength_nm = 561', async () => (await api(d.url, 'GET', '/api/v1/devices/laser/properties/wavelength_nm')).body.value === 561);
  });

  await check('an out-of-limits focus is refused visibly and the control returns to the device value', async () => {
    const sel = '[data-property="focus.position_um"]';
    await page.$eval(sel, (e) => { e.value = '5000'; e.dispatchEvent(new Event('change')); });
    const msg = await until('the refusal beside the control', () =>
      page.$eval('[data-message-for="focus.position_um"]', (e) => e.textContent));
    const value = await until('the control back at the device value', async () => {
      const v = await page.$eval(sel, (e) => e.value);
      return v !== '5000' ? v : null;
    });
    const device = (await api(d.url, 'GET', '/api/v1/devices/focus/properties/position_um')).body.value;
    if (Number(value) !== device) throw new Error(`the control shows ${value}, the device ${device}`);
    console.log(`     refused: "${msg}"`);
    await shot(page, '03-refused');
  });

  async function focusTo(z) {
    await page.$eval('[data-property="focus.position_um"]', (e, v) => { e.value = String(v); e.dispatchEvent(new Event('change')); }, z);
    await until(`focus at ${z}`, async () => Math.abs((await api(d.url, 'GET', '/api/v1/devices/focus/properties/position_um')).body.value - z) < 1e-6);
  }

  await check('mark top at 10 um and bottom at 30 um, start: the run has that range and its row reaches done', async () => {
    await focusTo(10);
    await page.click('[data-action="mark-top"]');
    await focusTo(30);
    await page.click('[data-action="mark-bottom"]');
    await page.waitForFunction(() => document.getElementById('bottom-um').textContent.startsWith('30'), { timeout: 5000 });
    await page.$eval('#steps input[data-step="reconstruct"]', (e) => { e.checked = true; });
    await shot(page, '04-zstack');
    await page.click('[data-action="start"]');
    runId = await until('the run id', () => page.$eval('#start-message', (e) => e.dataset.run));
    const plan = (await api(d.url, 'GET', `/api/v1/runs/${runId}`)).body.plan.zstack;
    const last = plan.start_um + (plan.slices - 1) * plan.step_um;
    if (Math.abs(plan.start_um - 10) > 1e-6 || last > 30 + 1e-3 || last < 30 - plan.step_um) throw new Error(`plan z range ${JSON.stringify(plan)}`);
    await page.waitForSelector(`#runs tr[data-run="${runId}"][data-state="done"]`, { timeout: 30000 });
    await until('the run files listed', () => page.$('#run-files a'));
    await shot(page, '05-done', 1700);
  });

  await check('the model view shows the run\'s reconstructed mesh (WebGL, three.js from the daemon)', async () => {
    await page.waitForSelector('[data-view="model"][data-state="shown"]', { timeout: 30000 }).catch(async (e) => {
      const msg = await page.$eval('[data-view="model"]', (v) => `${v.dataset.state}: ${v.textContent}`);
      throw new Error(`${e.message}; the view says ${msg}`);
    });
    // The finished model's preview (mesh.ply reduced), as report.json's live_preview says.
    await page.waitForSelector('[data-view="model"][data-final="true"]', { timeout: 30000 });
    const faces = Number(await page.$eval('[data-view="model"]', (v) => v.dataset.faces));
    const report = (await api(d.url, 'GET', `/api/v1/runs/${runId}/files/results/reconstruct/report.json`)).body;
    if (!(faces > 100)) throw new Error(`the model view shows ${faces} faces`);
    if (report.live_preview?.triangles !== faces || faces > report.counts.faces) {
      throw new Error(`the view has ${faces} faces, report.json's preview ${report.live_preview?.triangles} of ${report.counts.faces}`);
    }
    // The canvas is drawn: not one flat colour.
    const distinct = await page.$eval('[data-view="model"] canvas', (c) => {
      const g = document.createElement('canvas');
      g.width = 64; g.height = 40;
      const x = g.getContext('2d');
      x.drawImage(c, 0, 0, 64, 40);
      const px = x.getImageData(0, 0, 64, 40).data;
      const set = new Set();
      for (let i = 0; i < px.length; i += 4) set.add((px[i] >> 3) * 1024 + (px[i + 1] >> 3) * 32 + (px[i + 2] >> 3));
      return set.size;
    });
    if (distinct < 8) throw new Error(`the model canvas has ${distinct} colours: nothing drawn`);
    await page.$eval('[data-view="model"]', (v) => v.scrollIntoView());
    await shot(page, '05b-model');
    await page.evaluate(() => window.scrollTo(0, 0));   // (the sticky header would cover controls scrolled to the top edge)
  });

  await check('the model grows during a z-stack: live generations painted, rotatable, then the finished model; no slice lost', async () => {
    // The first run's plan again with more slices and a preview every 4 slices; the run is paused once
    // the daemon serves a preview of a quarter of the stack (the daemon's state, not a clock), so the
    // checks do not race the run.
    const plan = (await api(d.url, 'GET', `/api/v1/runs/${runId}`)).body.plan;
    plan.name = 'growing model';
    plan.zstack.slices = 32;
    plan.processing = [{ reconstruct: { preview_every: 4, preview_every_s: 0.3 } }];
    const r = await api(d.url, 'POST', '/api/v1/runs', plan);
    if (r.status !== 201) throw new Error(`submit: ${r.status} ${JSON.stringify(r.body)}`);
    const id = r.body.id;
    try {
      await whileProgressing('a preview of 8 slices', async () => (await previewHeader(d.url, id))?.slices >= 8,
        async () => (await api(d.url, 'GET', `/api/v1/runs/${id}`)).body?.progress?.slices_stored);
      await api(d.url, 'POST', `/api/v1/runs/${id}/pause`);
      await until('the run row', () => page.$(`#runs tr[data-run="${id}"]`));
      await page.$eval(`#runs tr[data-run="${id}"]`, (e) => e.click());
      await page.waitForFunction(() => {
        const v = document.querySelector('[data-view="model"]');
        return v.dataset.state === 'shown' && v.dataset.source === 'preview' && v.dataset.final === 'false';
      }, { timeout: 30000 }).catch(async (e) => { throw new Error(`${e.message}; the view: ${JSON.stringify(await model(page))}`); });
      const first = await model(page);
      const run = (await api(d.url, 'GET', `/api/v1/runs/${id}`)).body;
      if (!['paused', 'running'].includes(run.state)) throw new Error(`a live generation was shown, but the run is ${run.state}`);
      const before = await modelPixels(page);
      if (painted(before) < 100) throw new Error(`the growing model painted ${painted(before)} of ${kSamples} samples`);
      // The view with its message (docs/images/console-model.png), then rotate: drag sideways across the
      // canvas (in the viewport, below the sticky header).
      await page.$eval('[data-view="model"] canvas', (c) => c.scrollIntoView({ block: 'center' }));
      await page.$eval('header', (h) => { h.style.visibility = 'hidden'; });  // (sticky: it would cover the view's top)
      await (await page.$('[data-view="model"]')).screenshot({ path: path.join(out, '05c-model-growing.png') });
      await page.$eval('header', (h) => { h.style.visibility = ''; });
      const box = await (await page.$('[data-view="model"] canvas')).boundingBox();
      await page.mouse.move(box.x + box.width * 0.4, box.y + box.height * 0.5);
      await page.mouse.down();
      for (let i = 1; i <= 8; ++i) await page.mouse.move(box.x + box.width * (0.4 + 0.03 * i), box.y + box.height * 0.5);
      await page.mouse.up();
      const after = await modelPixels(page);
      let changed = 0;
      for (let i = 0; i < before.length; i += 3) changed += rgbDistance(before, after, i) > 12;
      if (changed < 100) throw new Error(`rotating changed ${changed} of ${kSamples} samples`);
      await shot(page, '05d-model-rotated');
      await page.evaluate(() => window.scrollTo(0, 0));
      await api(d.url, 'POST', `/api/v1/runs/${id}/resume`);
      // Newer generations arrive through the run's events; the finished model's preview last.
      const generation = async () => Number(await page.$eval('[data-view="model"]', (v) => v.dataset.generation));
      await whileProgressing('a newer generation shown', async () => (await generation()) > Number(first.generation),
        async () => (await api(d.url, 'GET', `/api/v1/runs/${id}`)).body?.progress?.slices_stored);
      await page.waitForSelector(`#runs tr[data-run="${id}"][data-state="done"]`, { timeout: 60000 });
      await page.waitForSelector('[data-view="model"][data-final="true"]', { timeout: 30000 })
        .catch(async (e) => { throw new Error(`${e.message}; the view: ${JSON.stringify(await model(page))}`); });
      const last = await model(page);
      const done = (await api(d.url, 'GET', `/api/v1/runs/${id}`)).body;
      if (done.progress.slices_stored !== 32) throw new Error(`${done.progress.slices_stored} of 32 slices stored with the console open`);
      if (painted(await modelPixels(page)) < 100) throw new Error('the finished model is not painted');
      console.log(`     model: generation ${first.generation} (${first.faces} triangles) while the run was paused, ` +
        `generation ${last.generation} final (${last.faces} triangles); rotating changed ${changed} of ${kSamples} samples`);
    } finally {
      await api(d.url, 'POST', `/api/v1/runs/${id}/abort`);  // (ended: refused, harmless) the checks after it need the devices
      await until('the growing run ended', async () => ['done', 'aborted', 'failed'].includes((await api(d.url, 'GET', `/api/v1/runs/${id}`)).body?.state), 60000);
    }
  });

  await check('pause, resume and abort a run from its row', async () => {
    await page.$eval('#z-slices', (e) => { e.value = '400'; e.dispatchEvent(new Event('input')); });
    await page.$eval('#start-message', (e) => { delete e.dataset.run; });
    await page.click('[data-action="start"]');
    const id = await until('the second run', () => page.$eval('#start-message', (e) => e.dataset.run));
    const rowSel = (state) => `#runs tr[data-run="${id}"][data-state="${state}"]`;
    await page.waitForSelector(rowSel('running'), { timeout: 15000 });
    // (A DOM click: the row is redrawn as the run progresses, so a mouse click could land on a stale row.)
    const press = (sel) => page.$eval(sel, (e) => e.click());
    await press(`${rowSel('running')} [data-action="pause"]`);
    await page.waitForSelector(rowSel('paused'), { timeout: 15000 });
    await shot(page, '06-paused');
    await press(`${rowSel('paused')} [data-action="resume"]`);
    await page.waitForSelector(rowSel('running'), { timeout: 15000 });
    await press(`${rowSel('running')} [data-action="abort"]`);
    await page.waitForSelector(rowSel('aborted'), { timeout: 15000 });
  });

  await check('two consoles open at once see the same state', async () => {
    const other = await openConsole(d.url);
    await other.waitForSelector('body[data-ready="true"]', { timeout: 15000 });
    await page.bringToFront();   // (input goes to the tab in front)
    await page.click('[data-action="live"]');   // on again, from the first console
    await other.waitForSelector('[data-action="live"][aria-pressed="true"]', { timeout: 10000 });
    const rows = (p) => p.$$eval('#runs tr[data-run]', (trs) => trs.map((t) => `${t.dataset.run}=${t.dataset.state}`).join(' '));
    await until('the same rows', async () => (await rows(page)) === (await rows(other)));
    // Stop-all from the second console: live off in both, the queue held.
    await other.bringToFront();
    await other.click('[data-action="stop-all"]');
    await other.waitForSelector('#banner:not([hidden])', { timeout: 10000 });
    const banner = await other.$eval('#banner', (b) => b.textContent);
    if (!banner.includes('laser: enabled = false') || !banner.includes('scanning stopped')) {
      throw new Error(`the stop-all banner does not say what each device did: ${banner}`);
    }
    await page.bringToFront();
    await page.waitForSelector('[data-action="live"][aria-pressed="false"]', { timeout: 10000 });
    await page.waitForSelector('#queue-held:not([hidden])', { timeout: 10000 });
    const laser = (await api(d.url, 'GET', '/api/v1/devices/laser/properties/enabled')).body.value;
    if (laser !== false) throw new Error('stop-all left the laser enabled');
    await shot(other, '07-stop-all');
    if (realProblems(other).length) throw new Error(realProblems(other).join('; '));
    await other.close();
  });

  await check('a touch viewport of 820 x 1180 has no horizontal scroll and 44 px touch targets', async () => {
    const tab = await openConsole(d.url, { width: 820, height: 1180, isMobile: true, hasTouch: true });
    await tab.waitForSelector('body[data-ready="true"]', { timeout: 15000 });
    const r = await tab.evaluate(() => {
      const small = [...document.querySelectorAll('button, select, input:not([type=checkbox])')]
        .filter((e) => e.offsetParent !== null)
        .map((e) => [e.dataset.action || e.dataset.property || e.id || e.tagName, e.getBoundingClientRect()])
        .filter(([, b]) => b.height < 44 || b.width < 44).map(([n, b]) => `${n} ${b.width.toFixed(0)}x${b.height.toFixed(0)}`);
      return { scroll: document.documentElement.scrollWidth, width: window.innerWidth, small };
    });
    await tab.screenshot({ path: path.join(out, '08-touch.png'), fullPage: false });
    await tab.close();
    if (r.scroll > r.width) throw new Error(`horizontal scroll: ${r.scroll} > ${r.width}`);
    if (r.small.length) throw new Error(`small touch targets: ${r.small.join(', ')}`);
  });

  if (realProblems(page).length) await check('no page errors during the session', async () => { throw new Error(realProblems(page).join('; ')); });

  await check('with a token: a wrong token gets the login prompt and nothing else', async () => {
    const t = await startDaemon('token', { LITHOSCAND_TOKEN: 'browser-test-token' });
    const p = await openConsole(t.url);
    await p.waitForSelector('#login:not([hidden])', { timeout: 10000 });
    await p.type('#login-token', 'wrong');
    await p.click('[data-action="login"]');
    await until('the refusal', () => p.$eval('#login-message', (e) => e.textContent));
    if (await p.$eval('#app', (e) => !e.hidden)) throw new Error('the console showed without a valid token');
    const devices = await p.evaluate(async () => (await fetch('/api/v1/devices')).status);
    if (devices !== 401) throw new Error(`the API answered ${devices} without a session`);
    await shot(p, '09-login');
    await p.$eval('#login-token', (e) => { e.value = ''; });
    await p.type('#login-token', 'browser-test-token');
    await p.click('[data-action="login"]');
    await p.waitForSelector('body[data-ready="true"]', { timeout: 10000 });
    const cookie = (await p.cookies()).find((c) => c.name === 'lithoscan_session');
    if (!cookie || !cookie.httpOnly || cookie.sameSite !== 'Strict') throw new Error(`session cookie ${JSON.stringify(cookie)}`);
    await p.close();
  });

  await check('a laser scan: the live view shows its deviation map (and the newest sector) as the sectors arrive', async () => {
    // 150 ms a sector: the 72 sectors take at least 11 s. (The plan's time scale alone did not make it
    // last: at 1 degree steps a sector is 1,500 points, 3 ms of the instrument's time, and one run
    // ended in 0.8 s, before the page had painted two views from it.)
    const t = await startDaemon('laser', {}, '', tunnelProfile(150));
    const p = await openConsole(t.url);
    await p.waitForSelector('body[data-ready="true"]', { timeout: 15000 });
    const plan = { kind: 'laser_scan', name: 'console tunnel', settings: { h_step_deg: 1.0, v_step_deg: 1.0 }, time_scale: 1.0,
      stations: [{ x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5 }, { x: 28.4621, y: 18.0153, z: 54.6419, heading_deg: 67.5 }],
      processing: [{ tunnel: { design: path.join(sourceDir, 'config/designs/example-circular.yaml') } }] };
    const r = await api(t.url, 'POST', '/api/v1/runs', plan);
    if (r.status !== 201 && r.status !== 202 && r.status !== 200) throw new Error(`submit: ${r.status} ${JSON.stringify(r.body)}`);
    const id = r.body.id;
    await until('the run row', () => p.$(`[data-run="${id}"]`));
    await p.click(`[data-run="${id}"]`);
    const stored = async () => (await api(t.url, 'GET', `/api/v1/runs/${id}`)).body?.progress?.sectors_stored ?? 0;
    await whileProgressing('the deviation view', () => p.$eval('#live-canvas', (e) => e.dataset.view === 'laser'), stored);
    // Two more views painted from sectors (stored ones announced by the run's events, replayed from the
    // start when the run is selected, or new ones); the wait lasts as long as the scan (stored sectors) or
    // the page (views painted) moves.
    const first = await p.evaluate(() => window.lithoscanLive.painted);
    const progress = async () => [await stored(), await p.evaluate(() => window.lithoscanLive.painted)];
    await whileProgressing('two views painted from sectors', async () => (await p.evaluate(() => window.lithoscanLive.painted)) >= first + 2, progress);
    const views = await p.$$eval('#live-channel option', (o) => o.map((x) => x.value));
    if (views.join() !== 'deviation,plan') throw new Error(`views offered: ${views}`);
    const frame = await p.$eval('#stat-frame', (e) => e.textContent);
    if (!/sector \d+ of station \d+/.test(frame)) throw new Error(`the sector line: ${frame}`);
    // Paused, so that the scan is still the run in progress, with its views, when the plan view is chosen.
    await api(t.url, 'POST', `/api/v1/runs/${id}/pause`);
    await p.evaluate(() => window.scrollTo(0, 0));
    await shot(p, '11-laser-deviation', 1000);
    await p.select('#live-channel', 'plan');
    const before = await p.evaluate(() => window.lithoscanLive.painted);
    await until('the plan view painted', async () => (await p.evaluate(() => window.lithoscanLive.painted)) > before, 30000);
    await shot(p, '12-laser-plan', 1000);
    await api(t.url, 'POST', `/api/v1/runs/${id}/abort`);
    if (realProblems(p).length) throw new Error(realProblems(p).join('; '));
    await p.close();
  });

  await check('roles: a read-only token sees the controls disabled with the role they need; an operator can use them', async () => {
    const t = await startDaemon('roles', {}, `tokens:
  - {name: viewer, token: viewer-token-0123456789, role: read}
  - {name: op, token: operator-token-0123456789, role: operator}
`);
    const login = async (token) => {
      const p = await openConsole(t.url);
      try {
        await p.waitForSelector('#login:not([hidden])', { timeout: 10000 });
      } catch (e) {
        const seen = await p.evaluate(() => ({ login: document.getElementById('login')?.hidden, app: document.getElementById('app')?.hidden,
          connection: document.getElementById('connection')?.textContent, url: location.href }));
        throw new Error(`no login prompt: ${JSON.stringify(seen)} ${p.problems.join('; ')}`);
      }
      await p.type('#login-token', token);
      await p.click('[data-action="login"]');
      await p.waitForSelector('body[data-ready="true"]', { timeout: 10000 });
      await until('the device controls', () => p.$('[data-property="laser.wavelength_nm"]'));
      return p;
    };
    const state = (p) => p.evaluate(() => {
      const q = (s) => document.querySelector(s);
      return {
        role: document.body.dataset.role,
        start: q('[data-action="start"]').disabled,
        stop: q('[data-action="stop-all"]').disabled,
        live: q('[data-action="live"]').disabled,
        wavelength: q('[data-property="laser.wavelength_nm"]').disabled,
        title: q('[data-action="start"]').title,
        zoom: q('[data-action="zoom-in"]').disabled,
        badge: q('#connection').textContent,
      };
    });
    const viewer = await login('viewer-token-0123456789');
    await sleep(1200);  // a poll later: the refreshed controls stay disabled
    const v = await state(viewer);
    if (v.role !== 'read' || !v.start || !v.stop || !v.live || !v.wavelength || v.zoom) throw new Error(`viewer: ${JSON.stringify(v)}`);
    if (!v.title.includes('needs role operator') || !v.badge.includes('read')) throw new Error(`viewer's hints: ${JSON.stringify(v)}`);
    const refused = await viewer.evaluate(async () => (await fetch('/api/v1/live', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: '{"on": true}' })).status);
    if (refused !== 403) throw new Error(`the API answered ${refused} to a read-only session's live on`);
    await shot(viewer, '10-read-only');
    await viewer.evaluate(() => fetch('/api/v1/session/end', { method: 'POST' }));  // log out: the cookie is per host
    await viewer.close();
    const op = await login('operator-token-0123456789');
    await sleep(1200);
    const o = await state(op);
    if (o.role !== 'operator' || o.start || o.stop || o.live || o.wavelength) throw new Error(`operator: ${JSON.stringify(o)}`);
    const release = await op.$eval('[data-action="release-queue"]', (e) => e.dataset.needsRole);
    if (release !== 'admin') throw new Error(`release queue for an operator: needs ${release}`);
    await op.close();
  });
} catch (e) {
  ++failures;
  console.log(`FAIL ${e.stack || e}`);
} finally {
  if (browser) await browser.close().catch(() => {});
  for (const c of daemons) {
    c.kill('SIGTERM');
  }
  await Promise.all(daemons.map((c) => (c.exitCode !== null ? null : new Promise((r) => { c.on('exit', r); setTimeout(r, 5000); }))));
  if (failures === 0) fs.rmSync(work, { recursive: true, force: true });
  else console.log(`daemon logs kept in ${work}`);
}
console.log(`${failures === 0 ? 'all passed' : failures + ' failed'} in ${elapsed()} s; screenshots in ${out}`);
process.exit(failures === 0 ? 0 : 1);
