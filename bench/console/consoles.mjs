// SPDX-License-Identifier: GPL-3.0-or-later
// Ten consoles open during a run (issue 18's target: ten browser consoles open during a run at time
// scale 1 cost zero lost slices). A real lithoscand on loopback and Debian's chromium (headless,
// puppeteer-core from tests/browser/node_modules): the same z-stack plan runs alternately with no page
// open and with --pages consoles open (each in its own browser context, loaded and following the run:
// the live view paints every stored slice). Per run: the slices planned, acquired and stored (run.json's counters),
// the engine's lost or dropped counters, the run's wall time, and what the pages painted.
//   node bench/console/consoles.mjs --lithoscand build/release/bin/lithoscand [--pages 10] [--slices 24]
//                                   [--format 256] [--time-scale 1] [--repeat 2]
// Prints one TSV row per run, then the verdict. Loopback only.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { launchBrowser, median, parseArgs, simProfile, sleep, startDaemon } from './common.mjs';

const args = parseArgs();
const pages = Number(args.pages || 10);
const slices = Number(args.slices || 24);
const format = Number(args.format || 256);
const timeScale = Number(args['time-scale'] ?? 1);
const repeat = Number(args.repeat || 2);
const work = fs.mkdtempSync(path.join(os.tmpdir(), 'lithoscan-consoles-'));
const { url, child } = await startDaemon(args.lithoscand, work, simProfile('Consoles bench', timeScale));

const plan = {
  kind: 'zstack', name: 'consoles-bench', time_scale: timeScale, processing: ['summary'],
  settings: { objective: '20x', laser_nm: 488, format, scan_hz: 400, channels: ['fluorescence'] },
  zstack: { start_um: 0, step_um: 1, slices },
};

async function oneRun(open) {
  const browser = open > 0 ? await launchBrowser() : null;
  const tabs = [];
  try {
    for (let i = 0; i < open; ++i) {
      // Each console in its own browser context, as ten operators' browsers are: one browser allows 6
      // connections a host over HTTP/1.1, and a console holds one or two event streams (docs/console.md).
      const context = await browser.createBrowserContext();
      const page = await context.newPage();
      await page.setViewport({ width: 1280, height: 800 });
      try {
        await page.goto(url + '/', { waitUntil: 'load', timeout: 60000 });
        await page.waitForSelector('body[data-ready="true"]', { timeout: 60000 });
      } catch (e) {
        throw new Error(`console ${i + 1} of ${open} did not load: ${e.message}\n${fs.readFileSync(path.join(work, 'log'), 'utf8').slice(-2000)}`);
      }
      tabs.push(page);
    }
    const painted0 = await Promise.all(tabs.map((p) => p.evaluate(() => window.lithoscanLive?.painted ?? 0)));
    const res = await fetch(url + '/api/v1/runs', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(plan) });
    const run = await res.json();
    // Each operator selects the run: its event stream, and the live view of every stored slice.
    await Promise.all(tabs.map(async (p) => {
      await p.waitForSelector(`#runs tr[data-run="${run.id}"]`, { timeout: 60000 });
      await p.click(`#runs tr[data-run="${run.id}"]`);
    }));
    let state = run.state;
    for (let i = 0; i < 6000 && !['done', 'failed', 'aborted', 'interrupted'].includes(state); ++i) {
      await sleep(100);
      state = (await (await fetch(`${url}/api/v1/runs/${run.id}`)).json()).state;
    }
    const painted = await Promise.all(tabs.map((p, i) => p.evaluate(() => window.lithoscanLive?.painted ?? 0).then((n) => n - painted0[i])));
    const runJson = JSON.parse(fs.readFileSync(path.join(work, 'storage', 'runs', run.id, 'run.json'), 'utf8'));
    const c = runJson.counters || {};
    return { state, planned: slices, acquired: c.slices_acquired, stored: c.slices_stored, lost: c.frames_dropped ?? 0,
      wall: runJson.wall_s, painted };
  } finally {
    if (browser) await browser.close();
  }
}

console.log('pages\tstate\tplanned\tacquired\tstored\tlost\twall_s\tpainted_per_page(min/max)');
let ok = true;
const walls = { 0: [], [pages]: [] };
try {
  for (let r = 0; r < repeat; ++r) {
    for (const open of [0, pages]) {
      const x = await oneRun(open);
      walls[open].push(x.wall);
      const pmin = x.painted.length ? Math.min(...x.painted) : '-', pmax = x.painted.length ? Math.max(...x.painted) : '-';
      console.log([open, x.state, x.planned, x.acquired, x.stored, x.lost, x.wall?.toFixed(2), `${pmin}/${pmax}`].join('\t'));
      ok = ok && x.state === 'done' && x.stored === slices && x.acquired === slices && x.lost === 0;
    }
  }
} finally {
  child.kill('SIGTERM');
  fs.rmSync(work, { recursive: true, force: true });
}
console.log(`${pages} consoles during a ${slices}-slice ${format} x ${format} z-stack at time scale ${timeScale}: ` +
  `${ok ? 'zero lost slices in every run' : 'SLICES LOST or a run not done'}; median wall ${median(walls[0]).toFixed(2)} s alone, ` +
  `${median(walls[pages]).toFixed(2)} s with the consoles`);
process.exit(ok ? 0 : 1);
