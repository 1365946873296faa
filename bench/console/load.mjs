// SPDX-License-Identifier: GPL-3.0-or-later
// The console's first load (issue 18's targets: first load <= 1 s on loopback; the page's own code,
// without three.js, <= 300 kB as served). A real lithoscand with the simulated confocal on loopback and
// Debian's chromium: --repeat times a fresh browser context (an empty cache) opens the console at
// 1280 x 800; per load, from the navigation's start: the load event, and the page ready
// (body[data-ready="true"]: the first device, live and queue answers shown); and the bytes the page
// fetched, its own (HTML, CSS, modules, icon) and three.js apart. Prints one TSV row per load, then the
// medians.
//   node bench/console/load.mjs --lithoscand build/release/bin/lithoscand [--repeat 5]
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { launchBrowser, median, parseArgs, simProfile, startDaemon } from './common.mjs';

const args = parseArgs();
const repeat = Number(args.repeat || 5);
const work = fs.mkdtempSync(path.join(os.tmpdir(), 'lithoscan-load-'));
const d = await startDaemon(args.lithoscand, work, simProfile('Load bench', 1));
const browser = await launchBrowser();
const rows = [];
console.log('load\tload_event_ms\tready_ms\town_bytes\tthree_bytes\trequests');
try {
  for (let i = 0; i < repeat; ++i) {
    const context = await browser.createBrowserContext();
    const page = await context.newPage();
    await page.setViewport({ width: 1280, height: 800 });
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    await page.goto(d.url + '/', { waitUntil: 'load', timeout: 30000 });
    const ready = await page.waitForFunction(() => document.body.dataset.ready === 'true' && performance.now(),
      { polling: 'mutation', timeout: 30000 });
    const readyMs = await ready.jsonValue();
    const r = await page.evaluate(() => {
      const nav = performance.getEntriesByType('navigation')[0];
      let own = nav.decodedBodySize, three = 0, requests = 1;
      for (const e of performance.getEntriesByType('resource')) {
        // Only the page's files: not the API's answers nor the live stream.
        if (new URL(e.name).pathname.startsWith('/api/')) continue;
        ++requests;
        if (/three/i.test(e.name)) three += e.decodedBodySize; else own += e.decodedBodySize;
      }
      return { load: nav.loadEventEnd, own, three, requests };
    });
    if (errors.length) throw new Error(`page errors: ${errors.join('; ')}`);
    rows.push({ load: r.load, ready: readyMs });
    console.log([i + 1, r.load.toFixed(0), readyMs.toFixed(0), r.own, r.three, r.requests].join('\t'));
    await context.close();
  }
} finally {
  await browser.close();
  d.child.kill('SIGTERM');
  fs.rmSync(work, { recursive: true, force: true });
}
const readyMedian = median(rows.map((x) => x.ready));
console.log(`console first load on loopback, ${repeat} fresh contexts: median load event ${median(rows.map((x) => x.load)).toFixed(0)} ms, ` +
  `ready ${readyMedian.toFixed(0)} ms (target <= 1000 ms: ${readyMedian <= 1000 ? 'reached' : 'not reached'})`);
