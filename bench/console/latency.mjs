// SPDX-License-Identifier: GPL-3.0-or-later
// The console's live view, measured in a real browser (Debian's chromium, headless, puppeteer-core from
// tests/browser/node_modules): for each format and time scale, live mode for --seconds, then the
// frame's acquisition time stamp -> painted latency (p50, p95: the page's own figures, window.lithoscanLive),
// frames painted per second, and the daemon's frames acquired / shown / dropped (GET /api/v1/live);
// where the time goes: the medians of acquired -> announced (SSE), fetched, decoded, painted. Each case
// with each live encoding of the page: grey (frame.grey reduced to the view, the default) and png
// (frame.png at full size, the page opened with ?live=png), one after the other on the same daemon.
//   node bench/console/latency.mjs --lithoscand build/release/bin/lithoscand [--seconds 10] [--formats 512,2048] [--time-scales 1,0] [--encodings grey,png]
// --profile FILE: that instrument profile instead of the simulated confocal (one case, its own format;
// bench/console/camera.sh runs config/camera-confocal.yaml on Aravis's fake camera this way).
// Prints one TSV row per case. Loopback only.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { launchBrowser, parseArgs, simProfile, sleep, startDaemon } from './common.mjs';

const args = parseArgs();
const seconds = Number(args.seconds || 10);
const formats = args.profile ? ['profile'] : (args.formats || '512,2048').split(',').map(Number);
const timeScales = args.profile ? ['-'] : (args['time-scales'] || '1,0').split(',').map(Number);
const encodings = (args.encodings || 'grey,png').split(',');
const work = fs.mkdtempSync(path.join(os.tmpdir(), 'lithoscan-latency-'));

const profile = (format, timeScale) => (args.profile ? fs.readFileSync(args.profile, 'utf8') : simProfile('Latency bench', timeScale, format));
const daemon = (name, format, timeScale) => startDaemon(args.lithoscand, path.join(work, name), profile(format, timeScale));

const put = (url, p, value) => fetch(url + p, { method: 'PUT', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ value }) });
const browser = await launchBrowser();
console.log('format\ttime_scale\tencoding\tseconds\tpainted_per_s\tp50_ms\tp95_ms\tacquired\tshown\tdropped\tbin\tannounced_p50\tfetched_p50\tdecoded_p50');
try {
  for (const format of formats) {
    for (const ts of timeScales) {
      const d = await daemon(`f${format}-t${ts}`, format, ts);
      try {
        await put(d.url, '/api/v1/devices/laser/properties/enabled', true);
        for (const enc of encodings) {
          const page = await browser.newPage();
          await page.setViewport({ width: 1280, height: 800 });
          await page.goto(d.url + (enc === 'png' ? '/?live=png' : '/'), { waitUntil: 'load' });
          await page.waitForSelector('body[data-ready="true"]', { timeout: 15000 });
          await page.click('[data-action="live"]');
          await page.waitForFunction(() => window.lithoscanLive.painted >= 1, { timeout: 30000 });
          await page.evaluate(() => { window.lithoscanLive.latencies.length = 0; window.lithoscanLive.stages.length = 0; window.lithoscanLive.painted = 0; });
          const before = (await (await fetch(d.url + '/api/v1/live')).json()).counters;
          await sleep(seconds * 1000);
          const r = await page.evaluate(() => ({ painted: window.lithoscanLive.painted, lat: [...window.lithoscanLive.latencies],
            stages: [...window.lithoscanLive.stages], bin: window.lithoscanLive.bin }));
          const after = (await (await fetch(d.url + '/api/v1/live')).json()).counters;
          const lat = r.lat.sort((a, b) => a - b);
          const q = (p) => (lat.length ? lat[Math.min(lat.length - 1, Math.floor(p * lat.length))].toFixed(0) : 'n/a');
          const med = (k) => {
            const v = r.stages.map((s) => s[k]).sort((a, b) => a - b);
            return v.length ? v[Math.floor(v.length / 2)].toFixed(0) : 'n/a';
          };
          console.log([format, ts, enc, seconds, (r.painted / seconds).toFixed(2), q(0.5), q(0.95), after.acquired - before.acquired,
            after.shown - before.shown, after.dropped - before.dropped, r.bin, med('announced'), med('fetched'), med('decoded')].join('\t'));
          // Live off between the encodings: the next page starts from a fresh scan.
          await fetch(d.url + '/api/v1/live', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: '{"on": false}' });
          await page.close();
        }
      } finally {
        d.child.kill('SIGTERM');
      }
    }
  }
} finally {
  await browser.close();
  fs.rmSync(work, { recursive: true, force: true });
}
