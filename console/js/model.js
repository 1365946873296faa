// SPDX-License-Identifier: GPL-3.0-or-later
// The 3D model view (data-view="model"): the selected run's model, a step's mesh.ply
// (results/reconstruct/mesh.ply of a z-stack, results/tunnel/mesh.ply of a tunnel scan) in WebGL,
// rotatable (drag), zoomable (wheel, pinch), coloured as the file is. three.js is Debian's libjs-three,
// served by lithoscand under /console/vendor/three/; nothing comes from another host. When three.js or
// WebGL is missing, the view says so and the files list still offers the mesh.
//
// The growing model (issue 18): a z-stack with `reconstruct` publishes results/reconstruct/preview.bin
// every few slices (the mesh so far, reduced by vertex clustering; docs/file-formats.md) and announces
// each generation in the run's events (`preview`); the view loads the newest (GET /api/v1/runs/ID/preview,
// If-None-Match: its generation), keeps the camera where the operator turned it, and at the end shows
// the finished mesh's preview (final: mesh.ply reduced, mesh.ply's colours). A run without a preview
// (a tunnel scan) shows its mesh.ply as before.
//
// The view's element carries data-state (empty | loading | shown | error), data-faces and data-vertices
// once a model is shown, data-source (preview | mesh), data-generation and data-final of a preview, for
// tests and scripts.

const kPreview = 'results/reconstruct/preview.bin';
const kMeshes = ['results/reconstruct/mesh.ply', 'results/tunnel/mesh.ply', 'results/traces/mesh.ply'];
const kMaxBytes = 64 * 1024 * 1024;  // larger models: download them (the decimated preview is issue 23's)

let three = null;     // {THREE, OrbitControls, PLYLoader} once loaded
let view = null;      // {renderer, scene, camera, controls, mesh}
let shownKey = '';    // run id + path + size of the model on screen
// The preview of the selected run: its ETag shown, a load in flight, another generation announced meanwhile.
let preview = { id: '', etag: '', loading: false, again: false, fitted: false };

function container() {
  return document.querySelector('[data-view="model"]');
}

function say(state, text) {
  const c = container();
  c.dataset.state = state;
  let p = c.querySelector('p.model-message');
  if (!p) {
    p = document.createElement('p');
    p.className = 'model-message muted';
    c.prepend(p);
  }
  p.textContent = text;
  p.hidden = !text;
}

async function loadThree() {
  if (three) return three;
  const base = '/console/vendor/three';
  const [THREE, controls, loader] = await Promise.all([
    import(`${base}/build/three.module.js`),
    import(`${base}/examples/jsm/controls/OrbitControls.js`),
    import(`${base}/examples/jsm/loaders/PLYLoader.js`),
  ]);
  three = { THREE, OrbitControls: controls.OrbitControls, PLYLoader: loader.PLYLoader };
  return three;
}

function ensureView(THREE, OrbitControls) {
  if (view) return view;
  const c = container();
  const canvas = document.createElement('canvas');
  canvas.className = 'model-canvas';
  c.append(canvas);
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x1f2630);
  // Light from all around (sky above, a dimmer ground below: pores cut by the top of a slab show their
  // inner walls), a key light from above the stack, and a head light that follows the camera, so that
  // whatever faces the operator is lit however the model is turned.
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8890a0, 0.45));
  const sun = new THREE.DirectionalLight(0xffffff, 0.3);
  sun.position.set(0.3, -0.5, 1);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1e6);
  const headLight = new THREE.DirectionalLight(0xffffff, 0.5);
  headLight.position.set(0, 0, 1);  // in the camera's frame: shines where it looks
  headLight.target.position.set(0, 0, -1);
  camera.add(headLight, headLight.target);
  scene.add(camera);
  // z (the stack's axis) up before the controls are made: OrbitControls orbits about the up its camera
  // had then (a drag sideways turns the sample about z).
  camera.up.set(0, 0, 1);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = false;
  const render = () => renderer.render(scene, camera);
  controls.addEventListener('change', render);
  const resize = () => {
    const w = Math.max(1, c.clientWidth);
    const h = Math.max(1, Math.round(w * 0.6));
    renderer.setSize(w, h, false);
    canvas.style.width = `${w}px`;
    canvas.style.height = `${h}px`;
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    render();
  };
  new ResizeObserver(resize).observe(c);
  view = { renderer, scene, camera, controls, mesh: null, render, resize };
  resize();
  return view;
}

// Replaces the mesh on screen (geometry and material are freed with the old one).
function replaceMesh(v, mesh) {
  if (v.mesh) {
    v.scene.remove(v.mesh);
    v.mesh.geometry.dispose();
    v.mesh.material.dispose();
  }
  v.mesh = mesh;
  v.scene.add(mesh);
}

// Looks at the box from the front-left, steeply from above (a z-stack is a flat slab: from above its
// pores are rings and cups, not slivers), as the first view of a model.
function fitCamera(v, THREE, lo, hi) {
  const center = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
  const radius = Math.max(1e-6, 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  v.controls.target.copy(center);
  v.camera.position.set(center.x + radius * 0.75, center.y - radius * 1.05, center.z + radius * 2.1);
  v.camera.up.set(0, 0, 1);
  // The box framed (a z-stack's whole planned stack), outlined: the model grows inside it.
  if (v.frame) {
    v.scene.remove(v.frame);
    v.frame.geometry.dispose();
    v.frame.material.dispose();
  }
  v.frame = new THREE.Box3Helper(new THREE.Box3(new THREE.Vector3(...lo), new THREE.Vector3(...hi)), new THREE.Color(0x5a6878));
  v.scene.add(v.frame);
  v.camera.near = radius / 100;
  v.camera.far = radius * 100;
  v.camera.updateProjectionMatrix();
  v.controls.update();
}

// mesh.ply's colours are the raw intensity one voxel out of the pore: mostly the dark matrix, in a
// narrow band of greys. For the screen they are stretched: each channel v -> lo + (1 - lo) * (v - p2) /
// (p98 - p2) between the 2nd and 98th percentiles of the model's own greys, with lo = 0.4 so that the
// darkest surface still shows its shading. `values` 0..`scale`; returns floats 0..1 for a colour attribute.
export function legibleColours(values, scale) {
  const bins = new Uint32Array(256);
  for (let i = 0; i < values.length; ++i) bins[Math.min(255, Math.round((values[i] / scale) * 255))]++;
  const at = (q) => {
    let seen = 0;
    for (let b = 0; b < 256; ++b) {
      seen += bins[b];
      if (seen > q * values.length) return b / 255;
    }
    return 1;
  };
  const p2 = at(0.02);
  const p98 = Math.max(at(0.98), p2 + 1 / 255);
  const floor = 0.4;
  const out = new Float32Array(values.length);
  for (let i = 0; i < values.length; ++i) {
    const t = Math.min(1, Math.max(0, (values[i] / scale - p2) / (p98 - p2)));
    out[i] = floor + (1 - floor) * t;
  }
  return out;
}

// preview.bin (docs/file-formats.md): header of 80 bytes, float32 positions, uint8 colours, padding to
// 4 bytes, uint32 indices; little-endian.
export function parsePreview(buf) {
  const dv = new DataView(buf);
  const magic = String.fromCharCode(dv.getUint8(0), dv.getUint8(1), dv.getUint8(2), dv.getUint8(3));
  if (buf.byteLength < 80 || magic !== 'LSPV') throw new Error('not a preview (no LSPV magic)');
  if (dv.getUint32(4, true) !== 1 || dv.getUint32(8, true) !== 80) throw new Error(`preview version ${dv.getUint32(4, true)} is not 1`);
  const h = {
    flags: dv.getUint32(12, true),
    generation: Number(dv.getBigUint64(16, true)),
    slices: dv.getUint32(24, true),
    slicesPlanned: dv.getUint32(28, true),
    vertices: dv.getUint32(32, true),
    triangles: dv.getUint32(36, true),
    cell: dv.getFloat32(40, true),
    volume: [0, 1, 2].map((i) => dv.getFloat32(44 + 4 * i, true)),
    lo: [0, 1, 2].map((i) => dv.getFloat32(56 + 4 * i, true)),
    hi: [0, 1, 2].map((i) => dv.getFloat32(68 + 4 * i, true)),
  };
  const coloursAt = 80 + 12 * h.vertices;
  const indicesAt = (coloursAt + 3 * h.vertices + 3) & ~3;
  if (buf.byteLength !== indicesAt + 12 * h.triangles) throw new Error(`preview of ${buf.byteLength} bytes for ${h.vertices} vertices and ${h.triangles} triangles`);
  return {
    header: h,
    positions: new Float32Array(buf, 80, 3 * h.vertices),
    colours: new Uint8Array(buf, coloursAt, 3 * h.vertices),
    indices: new Uint32Array(buf, indicesAt, 3 * h.triangles),
  };
}

// Loads the newest preview of run `id` (a generation announced, or the files list has one). Loads one at
// a time; an announcement during a load loads again after it.
export async function showPreview(id) {
  if (preview.id !== id) preview = { id, etag: '', loading: false, again: false, fitted: false };
  if (preview.loading) {
    preview.again = true;
    return;
  }
  preview.loading = true;
  try {
    do {
      preview.again = false;
      await loadPreview(id);
    } while (preview.again && preview.id === id);
  } finally {
    if (preview.id === id) preview.loading = false;
  }
}

async function loadPreview(id) {
  const c = container();
  try {
    if (!preview.etag) say('loading', 'Loading the growing model ...');
    const { THREE, OrbitControls } = await loadThree();
    const headers = preview.etag ? { 'If-None-Match': preview.etag } : {};
    const res = await fetch(`/api/v1/runs/${encodeURIComponent(id)}/preview`, { credentials: 'same-origin', headers });
    if (res.status === 304 || res.status === 404) return;  // the same generation; none yet
    if (!res.ok) throw new Error(`preview: HTTP ${res.status}`);
    const etag = res.headers.get('ETag') || '';
    const p = parsePreview(await res.arrayBuffer());
    if (preview.id !== id) return;  // another run was selected meanwhile
    const h = p.header;
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(p.positions, 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(legibleColours(p.colours, 255), 3));
    geometry.setIndex(new THREE.BufferAttribute(p.indices, 1));
    geometry.computeVertexNormals();
    const v = ensureView(THREE, OrbitControls);
    const material = new THREE.MeshStandardMaterial({ color: 0xffffff, vertexColors: THREE.VertexColors, roughness: 0.75, metalness: 0.0, side: THREE.DoubleSide });
    replaceMesh(v, new THREE.Mesh(geometry, material));
    if (!preview.fitted) {
      // The whole planned stack from the first generation on, so the model grows into a fixed view.
      const hasVolume = h.volume[0] > 0 && h.volume[1] > 0;
      fitCamera(v, THREE, hasVolume ? [0, 0, 0] : h.lo, hasVolume ? h.volume : h.hi);
      preview.fitted = true;
    }
    v.resize();
    preview.etag = etag;
    shownKey = `${id}/${kPreview}`;
    const final = (h.flags & 1) !== 0;
    c.dataset.source = 'preview';
    c.dataset.generation = String(h.generation);
    c.dataset.final = String(final);
    c.dataset.faces = String(h.triangles);
    c.dataset.vertices = String(h.vertices);
    const of = h.slicesPlanned ? ` of ${h.slicesPlanned}` : '';
    say('shown', final
      ? `The model: mesh.ply reduced to ${h.triangles.toLocaleString()} triangles (grid ${h.cell.toFixed(2)} µm). Drag to rotate, wheel or pinch to zoom.`
      : `Growing model: ${h.slices}${of} slices, ${h.triangles.toLocaleString()} triangles (generation ${h.generation}). Drag to rotate, wheel or pinch to zoom.`);
  } catch (e) {
    say('error', `The growing model cannot be shown here: ${e.message || e}.`);
  }
}

// Shows the model among `files` (GET /runs/{id}/files) of run `id`, if there is one and it is not
// shown already: the preview when the run has one, else the step's mesh.ply.
export async function showModel(id, files) {
  if (files.some((x) => x.path === kPreview)) return showPreview(id);
  const f = files.find((x) => kMeshes.includes(x.path));
  if (!f) {
    if (!shownKey) say('empty', 'No model yet: a z-stack with reconstruct, or a laser scan with tunnel, makes one.');
    return;
  }
  const key = `${id}/${f.path}/${f.bytes}`;
  if (key === shownKey) return;
  if (f.bytes > kMaxBytes) {
    say('error', `${f.path} is ${(f.bytes / 1e6).toFixed(0)} MB: too large to show here; download it from the files list.`);
    return;
  }
  shownKey = key;
  say('loading', `Loading ${f.path} (${(f.bytes / 1e6).toFixed(1)} MB) ...`);
  try {
    const { THREE, OrbitControls, PLYLoader } = await loadThree();
    const url = `/api/v1/runs/${encodeURIComponent(id)}/files/${f.path.split('/').map(encodeURIComponent).join('/')}`;
    const res = await fetch(url, { credentials: 'same-origin' });
    if (!res.ok) throw new Error(`${f.path}: HTTP ${res.status}`);
    const geometry = new PLYLoader().parse(await res.arrayBuffer());
    if (shownKey !== key) return;  // another run was selected meanwhile
    geometry.computeVertexNormals();
    geometry.computeBoundingSphere();
    const v = ensureView(THREE, OrbitControls);
    const colours = geometry.getAttribute('color') !== undefined;
    if (colours) geometry.setAttribute('color', new THREE.BufferAttribute(legibleColours(geometry.getAttribute('color').array, 1), 3));
    const material = new THREE.MeshStandardMaterial({
      color: colours ? 0xffffff : 0xb8c4d0, vertexColors: colours ? THREE.VertexColors : THREE.NoColors,
      roughness: 0.8, metalness: 0.0, side: THREE.DoubleSide,
    });
    replaceMesh(v, new THREE.Mesh(geometry, material));
    geometry.computeBoundingBox();
    const b = geometry.boundingBox;
    fitCamera(v, THREE, [b.min.x, b.min.y, b.min.z], [b.max.x, b.max.y, b.max.z]);
    v.resize();
    const faces = geometry.index ? geometry.index.count / 3 : geometry.getAttribute('position').count / 3;
    const c = container();
    c.dataset.source = 'mesh';
    c.dataset.faces = String(faces);
    c.dataset.vertices = String(geometry.getAttribute('position').count);
    say('shown', `${f.path}: ${faces.toLocaleString()} faces. Drag to rotate, wheel or pinch to zoom.`);
  } catch (e) {
    shownKey = '';
    say('error', `The model cannot be shown here: ${e.message || e}. Download ${f.path} from the files list.`);
  }
}

// Another run selected: forget the model shown (the next showModel loads that run's).
export function clearModel() {
  shownKey = '';
  preview = { id: '', etag: '', loading: false, again: false, fitted: false };
  const c = container();
  for (const k of ['faces', 'vertices', 'source', 'generation', 'final']) delete c.dataset[k];
  if (view && view.mesh) {
    view.scene.remove(view.mesh);
    view.mesh.geometry.dispose();
    view.mesh.material.dispose();
    view.mesh = null;
    view.render();
  }
  if (view && view.frame) {
    view.scene.remove(view.frame);
    view.frame = null;
    view.render();
  }
  say('empty', '');
}
