// SPDX-License-Identifier: GPL-3.0-or-later
// Focus and z-stack set-up: jog the focus drive (step choice or the numeric field), mark the top and the
// bottom of the sample from the current focus; the range, the number of slices and the suggested step
// (Nyquist: half the axial FWHM, 0.88 λ / (n − √(n² − NA²)), as hal/optics computes it) follow, with the
// hal's axial undersampling warning; start submits the z-stack with the chosen processing steps.
import { get, post, errorText, el, fmt } from './api.js';
import { propertyValue, devicesOfRole, onPropertyChange, write, control } from './devices.js';
import { liveOn, setLive } from './live.js';
import { selectRun } from './runs.js';

const marks = { top: null, bottom: null };
let stepEdited = false;

const one = (role) => devicesOfRole(role)[0];
const prop = (role, name) => propertyValue(`${one(role)}.${name}`);
const focusKey = () => `${one('focus_drive')}.position_um`;

export function suggestedStep() {
  const nm = Number(prop('laser_source', 'wavelength_nm'));
  const na = Number(prop('objective_turret', 'numerical_aperture'));
  const n = Number(prop('objective_turret', 'refractive_index')) || 1.0;
  if (!(nm > 0) || !(na > 0) || na >= n) return null;
  const axial = (0.88 * nm * 1e-3) / (n - Math.sqrt(n * n - na * na));
  return { step: axial / 2, axial, nm, na };
}

function range() {
  if (marks.top === null || marks.bottom === null) return null;
  return { start: Math.min(marks.top, marks.bottom), end: Math.max(marks.top, marks.bottom) };
}

function update() {
  const s = suggestedStep();
  const stepInput = document.getElementById('z-step');
  document.getElementById('z-suggested').textContent = s ? fmt(s.step, 2) : '–';
  const r = range();
  const slicesInput = document.getElementById('z-slices');
  if (s && !stepEdited) {
    // The marked range exactly, in steps no coarser than the suggested one.
    if (r && r.end > r.start) {
      const n = Math.ceil((r.end - r.start) / s.step - 1e-9) + 1;
      slicesInput.value = String(n);
      // (Rounded down, so that the last slice is not beyond the bottom.)
      stepInput.value = String(Math.floor(((r.end - r.start) / (n - 1)) * 1e4) / 1e4);
    } else {
      stepInput.value = String(+s.step.toFixed(4));
    }
  }
  const step = Number(stepInput.value);
  if (r && step > 0 && stepEdited) slicesInput.value = String(Math.floor((r.end - r.start) / step + 1e-6) + 1);
  document.getElementById('top-um').textContent = marks.top === null ? '–' : `${fmt(marks.top, 2)} µm`;
  document.getElementById('bottom-um').textContent = marks.bottom === null ? '–' : `${fmt(marks.bottom, 2)} µm`;
  const slices = Number(slicesInput.value);
  document.getElementById('z-range').textContent = r
    ? `z ${fmt(r.start, 2)} to ${fmt(r.start + (slices - 1) * step, 2)} µm: ${slices} slices of ${fmt(step, 2)} µm`
    : 'Mark the top and the bottom of the sample.';
  const warn = document.getElementById('z-warning');
  warn.hidden = !(s && step > s.step * 1.0001);
  if (s) {
    warn.textContent = `z-step ${fmt(step, 2)} µm undersamples the axial resolution of NA ${s.na} at ${s.nm} nm ` +
      `(axial FWHM ${fmt(s.axial, 2)} µm; Nyquist step <= ${fmt(s.step, 2)} µm)`;
  }
}

async function currentFocus() {
  const key = focusKey();
  const [d, p] = key.split('.');
  const r = await get(`/api/v1/devices/${encodeURIComponent(d)}/properties/${p}`);
  return r.ok ? Number(r.body.value) : Number(propertyValue(key));
}

async function jog(sign) {
  const step = Number(document.getElementById('jog-step').value);
  const z = await currentFocus();
  await write(focusKey(), control(focusKey()), +(z + sign * step).toFixed(4));
}

async function mark(which) {
  marks[which] = await currentFocus();
  update();
}

async function loadSteps() {
  const r = await get('/api/v1/steps');
  const box = document.getElementById('steps');
  if (!r.ok) return;
  for (const s of r.body.steps) {
    box.append(el('label', { title: s.description },
      el('input', { type: 'checkbox', value: s.name, 'data-step': s.name, checked: s.name === 'summary' }), s.name));
  }
}

function plan() {
  const r = range();
  const step = Number(document.getElementById('z-step').value);
  const slices = Number(document.getElementById('z-slices').value);
  const channels = devicesOfRole('detector')
    .filter((d) => propertyValue(`${d}.enabled`) !== false)
    .map((d) => propertyValue(`${d}.channel`) || d);
  const fx = Number(prop('scan_head', 'format_x'));
  const fy = Number(prop('scan_head', 'format_y'));
  const settings = {
    objective: prop('objective_turret', 'objective'),
    laser_nm: Number(prop('laser_source', 'wavelength_nm')),
    format: fx === fy ? fx : { x: fx, y: fy },
    scan_hz: Number(prop('scan_head', 'line_hz')),
    zoom: Number(prop('scan_head', 'zoom')),
    channels,
  };
  const power = prop('laser_source', 'power_pct');
  if (power !== undefined) settings.laser_power_pct = Number(power);
  const processing = [...document.querySelectorAll('#steps input:checked')].map((i) => i.value);
  return {
    kind: 'zstack',
    name: document.getElementById('z-name').value || 'console z-stack',
    settings,
    zstack: { start_um: r ? r.start : Number(propertyValue(focusKey())), step_um: step, slices },
    processing,
  };
}

async function start() {
  const msg = document.getElementById('start-message');
  msg.dataset.refused = 'false';
  if (!range()) {
    msg.textContent = 'Mark the top and the bottom first.';
    msg.dataset.refused = 'true';
    return;
  }
  const r = await post('/api/v1/runs', plan());
  if (!r.ok) {
    msg.textContent = `Refused: ${errorText(r)}`;
    msg.dataset.refused = 'true';
    return;
  }
  // A run waits in the queue while live mode holds the devices: the console turns live off for it.
  if (liveOn()) await setLive(false);
  msg.textContent = `Run ${r.body.id} queued (${r.body.slices_planned} slices).`;
  msg.dataset.run = r.body.id;
  selectRun(r.body.id);
}

export async function initZstack() {
  document.querySelector('[data-action="jog-up"]').addEventListener('click', () => jog(+1));
  document.querySelector('[data-action="jog-down"]').addEventListener('click', () => jog(-1));
  document.querySelector('[data-action="mark-top"]').addEventListener('click', () => mark('top'));
  document.querySelector('[data-action="mark-bottom"]').addEventListener('click', () => mark('bottom'));
  document.querySelector('[data-action="start"]').addEventListener('click', start);
  document.getElementById('z-step').addEventListener('input', () => { stepEdited = true; update(); });
  document.getElementById('z-slices').addEventListener('input', () => {
    // Slices chosen: the step follows from the marked range.
    const r = range();
    const n = Number(document.getElementById('z-slices').value);
    if (r && n > 1) {
      document.getElementById('z-step').value = String(Math.floor(((r.end - r.start) / (n - 1)) * 1e4) / 1e4);
      stepEdited = true;
    }
    update();
  });
  onPropertyChange(update);
  await loadSteps();
  update();
}
