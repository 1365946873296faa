// SPDX-License-Identifier: GPL-3.0-or-later
// What the console benchmarks share: their arguments, a real lithoscand on an ephemeral loopback port
// with a given instrument profile, and Debian's chromium (headless, puppeteer-core from
// tests/browser/node_modules).
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { createRequire } from 'node:module';

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// --name value pairs of the command line as an object.
export function parseArgs(argv = process.argv.slice(2)) {
  return Object.fromEntries(argv.reduce((acc, a, i, all) => (a.startsWith('--') ? [...acc, [a.slice(2), all[i + 1]]] : acc), []));
}

// The simulated confocal's profile (one fluorescence channel) at a format and time scale.
export function simProfile(name, timeScale, format = 0) {
  const scanner = format ? `, settings: {format_x: ${format}, format_y: ${format}}` : '';
  return `name: ${name}
devices:
  - {name: laser, role: laser_source, backend: sim-confocal}
  - {name: objectives, role: objective_turret, backend: sim-confocal}
  - {name: scanner, role: scan_head, backend: sim-confocal${scanner}}
  - {name: focus, role: focus_drive, backend: sim-confocal}
  - {name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}
backends:
  sim-confocal: {seed: 5, time_scale: ${timeScale}}
`;
}

// lithoscand with `profileText` in `dir` (its storage, log and port file there), once /healthz answers:
// { url, child, dir }. Throws with the daemon's log when it does not start within 15 s.
export async function startDaemon(lithoscand, dir, profileText) {
  fs.mkdirSync(dir, { recursive: true });
  fs.writeFileSync(path.join(dir, 'profile.yaml'), profileText);
  const portFile = path.join(dir, 'port');
  const log = fs.openSync(path.join(dir, 'log'), 'a');
  const child = spawn(lithoscand, ['--listen', '127.0.0.1:0', '--storage', path.join(dir, 'storage'), '--profile',
    path.join(dir, 'profile.yaml'), '--port-file', portFile], { stdio: ['ignore', log, log] });
  for (let i = 0; i < 300; ++i) {
    if (fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim()) {
      const url = `http://127.0.0.1:${fs.readFileSync(portFile, 'utf8').trim()}`;
      try { if ((await fetch(url + '/healthz')).ok) return { url, child, dir }; } catch { /* not yet */ }
    }
    await sleep(50);
  }
  child.kill();
  throw new Error(`lithoscand did not start: ${fs.readFileSync(path.join(dir, 'log'), 'utf8')}`);
}

export function launchBrowser() {
  const require = createRequire(new URL('../../tests/browser/package.json', import.meta.url));
  const puppeteer = require('puppeteer-core');
  return puppeteer.launch({ executablePath: '/usr/bin/chromium', headless: true,
    args: ['--no-sandbox', '--disable-dev-shm-usage', '--disable-renderer-backgrounding', '--disable-background-timer-throttling'] });
}

export const median = (v) => [...v].sort((a, b) => a - b)[Math.floor(v.length / 2)];
