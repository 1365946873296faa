// SPDX-License-Identifier: GPL-3.0-or-later
// The 3D model view (data-view="model"): the selected run's model, a step's mesh.ply
// (results/reconstruct/mesh.ply of a z-stack, results/tunnel/mesh.ply of a tunnel scan) in WebGL,
// rotatable (drag), zoomable (wheel, pinch), coloured as the file is. three.js is Debian's libjs-three,
// served by lithoscand under /console/vendor/three/; nothing comes from another host. When three.js or
// WebGL is missing, the view says so and the files list still offers the mesh.
//
// The view's element carries data-state (empty | loading | shown | error), data-faces and data-vertices
// once a model is shown, for tests and scripts.

const kMeshes = ['results/reconstruct/mesh.ply', 'results/tunnel/mesh.ply', 'results/traces/mesh.ply'];
const kMaxBytes = 64 * 1024 * 1024;  // larger models: download them (the decimated preview is issue 23's)

let three = null;     // {THREE, OrbitControls, PLYLoader} once loaded
let view = null;      // {renderer, scene, camera, controls, mesh}
let shownKey = '';    // run id + path + size of the model on screen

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
  scene.background = new THREE.Color(0x15181d);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x606070, 1.4));
  const sun = new THREE.DirectionalLight(0xffffff, 1.0);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1e6);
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

// Shows the model among `files` (GET /runs/{id}/files) of run `id`, if there is one and it is not
// shown already.
export async function showModel(id, files) {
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
    const material = new THREE.MeshStandardMaterial({
      color: colours ? 0xffffff : 0xb8c4d0, vertexColors: colours ? THREE.VertexColors : THREE.NoColors,
      roughness: 0.8, metalness: 0.0, side: THREE.DoubleSide,
    });
    if (v.mesh) {
      v.scene.remove(v.mesh);
      v.mesh.geometry.dispose();
      v.mesh.material.dispose();
    }
    v.mesh = new THREE.Mesh(geometry, material);
    v.scene.add(v.mesh);
    const s = geometry.boundingSphere;
    v.controls.target.copy(s.center);
    v.camera.position.set(s.center.x + s.radius * 1.6, s.center.y - s.radius * 1.6, s.center.z + s.radius * 1.2);
    v.camera.up.set(0, 0, 1);
    v.camera.near = s.radius / 100;
    v.camera.far = s.radius * 100;
    v.camera.updateProjectionMatrix();
    v.controls.update();
    v.resize();
    const faces = geometry.index ? geometry.index.count / 3 : geometry.getAttribute('position').count / 3;
    const c = container();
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
  const c = container();
  delete c.dataset.faces;
  delete c.dataset.vertices;
  if (view && view.mesh) {
    view.scene.remove(view.mesh);
    view.mesh.geometry.dispose();
    view.mesh.material.dispose();
    view.mesh = null;
    view.render();
  }
  say('empty', '');
}
