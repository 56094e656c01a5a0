// Browser UI of the rescue-grasp operator process: 3D view (map mesh coloured by segment,
// robot, area-of-interest marker, view poses, gripper glyphs), procedure panel, depth image
// and process health. Data: WebSocket /api/ws (status JSON + binary depth frames), mesh from
// GET /api/mesh, commands by POST /api/command. World frame is z-up, metres.
//
// The 3D view is rendered on demand (camera moves, new data), not in a loop: an idle operator
// laptop, or a headless test browser with a software renderer, then does not spend a core on it.
//
// `window.rgTest` is a read-only hook for the browser test (processes/operator/ui/tests): it
// projects world points to page coordinates and finds a visible point of a segment, so that a
// test can click the scene with the real mouse through the same handlers an operator uses.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const token = new URLSearchParams(location.search).get('token') || '';
const authHeaders = token ? { Authorization: `Bearer ${token}` } : {};
const $ = (id) => document.getElementById(id);
const SELECTING = ['segmented', 'selected', 'candidates_ready', 'done', 'failed'];
const MOVING = ['exploring', 'executing'];
const MESH_MIN_INTERVAL_MS = 1500; // during exploration the segments change on every frame

// ---- scene --------------------------------------------------------------------------------
const view = $('view');
// A software rasteriser (SwiftShader, llvmpipe: a machine without GPU, a headless test
// browser) gets no multisampling and at most SOFTWARE_FPS frames a second.
const SOFTWARE_FPS = 5;
function softwareRenderer() {
  try {
    const gl = document.createElement('canvas').getContext('webgl2');
    const ext = gl?.getExtension('WEBGL_debug_renderer_info');
    const name = gl ? String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : '';
    gl?.getExtension('WEBGL_lose_context')?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software/i.test(name) ? name : '';
  } catch { return ''; }
}
const software = softwareRenderer();
const renderer = new THREE.WebGLRenderer({ antialias: !software });
renderer.setPixelRatio(software ? 1 : window.devicePixelRatio);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x15181c);
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 50);
camera.up.set(0, 0, 1);
camera.position.set(-0.6, -1.2, 1.0);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0.5, 0, 0);
controls.update();
scene.add(new THREE.HemisphereLight(0xffffff, 0x334455, 1.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(1, -1, 2);
scene.add(sun);
const grid = new THREE.GridHelper(3, 30, 0x445566, 0x2a3038);
grid.rotation.x = Math.PI / 2;
scene.add(grid);
scene.add(new THREE.AxesHelper(0.2));
// The ground plane z = 0: where a click lands when it hits no map surface.
const ground = new THREE.Mesh(new THREE.PlaneGeometry(10, 10), new THREE.MeshBasicMaterial({ visible: false }));
scene.add(ground);

let renderQueued = false;
let framesRendered = 0;
let lastFrameAt = -Infinity;
function requestRender() {
  if (renderQueued) return;
  renderQueued = true;
  const wait = software ? lastFrameAt + 1000 / SOFTWARE_FPS - performance.now() : 0;
  const frame = () => requestAnimationFrame(() => {
    renderQueued = false;
    lastFrameAt = performance.now();
    renderer.render(scene, camera);
    framesRendered++;
  });
  if (wait > 0) setTimeout(frame, wait); else frame();
}
controls.addEventListener('change', requestRender);

function resize() {
  const w = Math.max(1, view.clientWidth), h = Math.max(1, view.clientHeight);
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  requestRender();
}
new ResizeObserver(resize).observe(view);
resize();

function disposeTree(group) {
  for (const o of group.children) {
    o.traverse((c) => {
      c.geometry?.dispose();
      c.material?.dispose?.();
    });
  }
  group.clear();
}

// ---- state --------------------------------------------------------------------------------
let status = null;
let aoi = null; // the area being edited: {center: [x,y,z], radius}
let acceptedAoiKey = '';
let mesh = null; // {object, labels: Uint32Array, generation}
let lastSegmentsKey = '';
let statusFrames = 0;
let depthFrames = 0;
let wsOpen = false;

const aoiMarker = new THREE.Group();
// The area: the far inside of its sphere (so that it tints only what lies behind the map, not
// the map itself), its horizontal great circle, the centre and a stem down to the ground.
const aoiSphere = new THREE.Mesh(
  new THREE.SphereGeometry(1, 32, 16),
  new THREE.MeshBasicMaterial({ color: 0xffaa33, transparent: true, opacity: 0.15, depthWrite: false, side: THREE.BackSide }),
);
const aoiRing = new THREE.LineLoop(
  new THREE.BufferGeometry().setFromPoints(Array.from({ length: 64 }, (_, i) => new THREE.Vector3(Math.cos((i / 64) * 2 * Math.PI), Math.sin((i / 64) * 2 * Math.PI), 0))),
  new THREE.LineBasicMaterial({ color: 0xffaa33 }),
);
const aoiCentre = new THREE.Mesh(new THREE.SphereGeometry(0.006, 12, 8), new THREE.MeshBasicMaterial({ color: 0xffaa33 }));
const aoiStemGeom = new THREE.BufferGeometry().setAttribute('position', new THREE.BufferAttribute(new Float32Array(6), 3));
const aoiStem = new THREE.Line(aoiStemGeom, new THREE.LineBasicMaterial({ color: 0xffaa33 }));
aoiMarker.add(aoiSphere, aoiRing, aoiCentre);
aoiMarker.visible = false;
aoiStem.visible = false;
scene.add(aoiMarker, aoiStem);
const robotGroup = new THREE.Group();
scene.add(robotGroup);
const graspGroup = new THREE.Group();
scene.add(graspGroup);
const viewGroup = new THREE.Group();
scene.add(viewGroup);

function labelColor(label, selected) {
  if (label === 0) return new THREE.Color(0x777777);
  const c = new THREE.Color().setHSL(((label * 0.6180339887) % 1), 0.65, 0.55);
  if (selected != null && label !== selected) c.multiplyScalar(0.35);
  if (selected != null && label === selected) c.setRGB(1.0, 0.85, 0.2);
  return c;
}

// ---- API ----------------------------------------------------------------------------------
async function command(body) {
  const msg = $('message');
  msg.textContent = `${body.command}…`;
  msg.className = '';
  try {
    const r = await fetch(`/api/command${token ? `?token=${encodeURIComponent(token)}` : ''}`, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json', ...authHeaders },
      body: JSON.stringify(body),
    });
    const text = await r.text();
    let j = {};
    try { j = JSON.parse(text); } catch { j = { error: `HTTP ${r.status}: ${text.slice(0, 200)}` }; }
    msg.textContent = `${body.command}: ${j.message || j.error || `HTTP ${r.status}`}`;
    msg.className = r.ok ? '' : 'refused';
    return j;
  } catch (e) {
    msg.textContent = `${body.command}: no answer: ${e}`;
    msg.className = 'refused';
    return null;
  }
}

async function refreshMesh() {
  const r = await fetch('/api/mesh?segment=0', { headers: authHeaders });
  if (!r.ok) {
    const text = await r.text();
    let why = text;
    try { why = JSON.parse(text).error; } catch { /* not JSON */ }
    $('mapInfo').textContent = `map: ${why || `HTTP ${r.status}`}`;
    return;
  }
  const buf = await r.arrayBuffer();
  if (buf.byteLength < 16) { $('mapInfo').textContent = 'map: short answer'; return; }
  const dv = new DataView(buf);
  const n = dv.getUint32(0, true);
  const generation = Number(dv.getBigUint64(8, true));
  if (buf.byteLength < 16 + 76 * n) { $('mapInfo').textContent = `map: truncated answer (${n} triangles)`; return; }
  if (mesh) {
    scene.remove(mesh.object);
    mesh.object.geometry.dispose();
    mesh.object.material.dispose();
    mesh = null;
  }
  $('mapInfo').textContent = `map: ${n} triangles, generation ${generation}`;
  if (n === 0) { requestRender(); return; }
  const positions = new Float32Array(buf, 16, 9 * n);
  const normals = new Float32Array(buf, 16 + 36 * n, 9 * n);
  const labels = new Uint32Array(buf, 16 + 72 * n, n);
  const geom = new THREE.BufferGeometry();
  geom.setAttribute('position', new THREE.BufferAttribute(positions.slice(), 3));
  geom.setAttribute('normal', new THREE.BufferAttribute(normals.slice(), 3));
  geom.setAttribute('color', new THREE.BufferAttribute(new Float32Array(9 * n), 3));
  geom.computeBoundingSphere();
  const object = new THREE.Mesh(geom, new THREE.MeshStandardMaterial({ vertexColors: true, side: THREE.DoubleSide, roughness: 0.8 }));
  mesh = { object, labels: labels.slice(), generation, colouredFor: undefined };
  scene.add(object);
  colourMesh();
}

// One mesh request at a time, at most one per MESH_MIN_INTERVAL_MS; requests that arrive
// meanwhile are merged into the next one.
let meshWanted = false, meshBusy = false, meshTimer = null, meshLastAt = -Infinity;
function scheduleMesh() {
  meshWanted = true;
  pumpMesh();
}
function pumpMesh() {
  if (meshBusy || !meshWanted || meshTimer) return;
  const wait = meshLastAt + MESH_MIN_INTERVAL_MS - performance.now();
  if (wait > 0) {
    meshTimer = setTimeout(() => { meshTimer = null; pumpMesh(); }, wait);
    return;
  }
  meshWanted = false;
  meshBusy = true;
  refreshMesh()
    .catch((e) => { $('mapInfo').textContent = `map: ${e}`; })
    .finally(() => { meshBusy = false; meshLastAt = performance.now(); pumpMesh(); });
}

function colourMesh() {
  if (!mesh) return;
  const sel = status?.procedure?.selected_segment ?? null;
  if (mesh.colouredFor === sel) return;
  mesh.colouredFor = sel;
  const col = mesh.object.geometry.getAttribute('color');
  const cache = new Map();
  for (let t = 0; t < mesh.labels.length; t++) {
    const l = mesh.labels[t];
    let c = cache.get(l);
    if (!c) { c = labelColor(l, sel); cache.set(l, c); }
    for (let k = 0; k < 3; k++) col.setXYZ(3 * t + k, c.r, c.g, c.b);
  }
  col.needsUpdate = true;
  requestRender();
}

// ---- picking ------------------------------------------------------------------------------
const raycaster = new THREE.Raycaster();
function rayFromClient(clientX, clientY) {
  const rect = renderer.domElement.getBoundingClientRect();
  const p = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
  camera.updateMatrixWorld();
  raycaster.setFromCamera(p, camera);
}
function meshHitAt(clientX, clientY) {
  if (!mesh) return undefined;
  rayFromClient(clientX, clientY);
  return raycaster.intersectObject(mesh.object)[0];
}
function labelAt(clientX, clientY) {
  const hit = meshHitAt(clientX, clientY);
  return hit ? mesh.labels[hit.faceIndex] : null;
}

let downAt = null;
renderer.domElement.addEventListener('pointerdown', (e) => { downAt = e.button === 0 ? [e.clientX, e.clientY] : null; });
renderer.domElement.addEventListener('pointerup', (e) => {
  if (e.button !== 0 || !downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return; // a drag
  downAt = null;
  const phase = status?.procedure?.phase ?? 'idle';
  const selecting = !e.shiftKey && SELECTING.includes(phase);
  const meshHit = meshHitAt(e.clientX, e.clientY);
  if (selecting && meshHit) {
    const label = mesh.labels[meshHit.faceIndex];
    if (label > 0) command({ command: 'select', segment: label });
    return;
  }
  if (selecting) return; // a click beside the map does not move the area; shift-click does
  if (MOVING.includes(phase)) return; // the area cannot change while the arm moves
  const hit = meshHit || (rayFromClient(e.clientX, e.clientY), raycaster.intersectObject(ground)[0]);
  if (!hit) return;
  const mm = (v) => Math.round(1000 * v) / 1000 + 0; // millimetres, and no -0
  setAoi([mm(hit.point.x), mm(hit.point.y), mm(hit.point.z)], aoi?.radius ?? Number($('radius').value));
});

// ---- area of interest -----------------------------------------------------------------------
const aoiInputs = [$('aoiX'), $('aoiY'), $('aoiZ')];
function setAoi(center, radius) {
  aoi = { center: center.map(Number), radius: Number(radius) };
  aoiInputs.forEach((el, i) => { el.value = aoi.center[i].toFixed(3); el.disabled = false; });
  setRadiusInputs(aoi.radius);
  updateAoiMarker();
}
function setRadiusInputs(r) {
  $('radius').value = String(r);
  if (document.activeElement !== $('radiusValue')) $('radiusValue').value = Number(r).toFixed(2);
}
function updateAoiMarker() {
  updateButtons();
  if (!aoi) { aoiMarker.visible = aoiStem.visible = false; requestRender(); return; }
  aoiMarker.visible = aoiStem.visible = true;
  aoiMarker.position.set(...aoi.center);
  aoiSphere.scale.setScalar(aoi.radius);
  aoiRing.scale.setScalar(aoi.radius);
  const pos = aoiStemGeom.getAttribute('position');
  pos.setXYZ(0, aoi.center[0], aoi.center[1], 0);
  pos.setXYZ(1, ...aoi.center);
  pos.needsUpdate = true;
  aoiStemGeom.computeBoundingSphere();
  const accepted = status?.procedure?.aoi;
  const same = accepted && accepted.radius_m === aoi.radius && accepted.center_m.every((v, i) => v === aoi.center[i]);
  $('aoiPos').textContent = `centre ${aoi.center.map((v) => v.toFixed(3)).join(', ')} m, radius ${aoi.radius.toFixed(2)} m${same ? ' (explored)' : ''}`;
  requestRender();
}
aoiInputs.forEach((el, i) => {
  const apply = () => {
    const v = Number(el.value);
    if (aoi && el.value !== '' && Number.isFinite(v)) { aoi.center[i] = v; updateAoiMarker(); }
  };
  el.addEventListener('input', apply);
  el.addEventListener('change', apply);
});
function radiusFrom(el) {
  const v = Number(el.value);
  if (el.value === '' || !Number.isFinite(v)) return;
  if (el === $('radius')) $('radiusValue').value = v.toFixed(2); else $('radius').value = String(v);
  if (aoi) { aoi.radius = v; updateAoiMarker(); }
}
for (const el of [$('radius'), $('radiusValue')]) {
  el.addEventListener('input', () => radiusFrom(el));
  el.addEventListener('change', () => radiusFrom(el));
}

// Points the view at the area from the current direction, far enough to see the area and
// the exploration's view poses (when planned).
let userMovedCamera = false;
controls.addEventListener('change', () => { userMovedCamera = true; });
function frameArea(center, radius) {
  const target = new THREE.Vector3(...center);
  let extent = radius;
  for (const v of status?.views ?? []) extent = Math.max(extent, target.distanceTo(new THREE.Vector3(...v.position)) + 0.03);
  const dir = camera.position.clone().sub(controls.target);
  if (dir.lengthSq() < 1e-9) dir.set(-1, -1, 1);
  dir.normalize();
  const fit = extent / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2)) / Math.min(1, camera.aspect);
  const dist = Math.max(0.45, 4.2 * radius, 1.1 * fit);
  controls.target.copy(target);
  camera.position.copy(target).addScaledVector(dir, dist);
  controls.update();
  userMovedCamera = false;
  requestRender();
}

$('explore').onclick = () => {
  if (!aoi) return;
  const [, min, max] = status?.aoi_radius ?? [0, 0, Infinity];
  if (!(aoi.radius >= min && aoi.radius <= max)) {
    $('message').textContent = `the radius must be within [${min}, ${max}] m`;
    $('message').className = 'refused';
    return;
  }
  command({ command: 'aoi', center: aoi.center, radius: aoi.radius });
};
$('abort').onclick = () => command({ command: 'abort' });
window.addEventListener('keydown', (e) => { if (e.key === 'Escape') command({ command: 'abort' }); });
$('reset').onclick = () => command({ command: 'reset' });
$('execute').onclick = () => command({ command: 'execute', rank: 0 });
$('refreshMap').onclick = () => scheduleMesh();
$('frame').onclick = () => aoi && frameArea(aoi.center, aoi.radius);

// ---- robot, grasps, views ----------------------------------------------------------------
const linkMaterial = new THREE.MeshStandardMaterial({ color: 0x8899aa, metalness: 0.2, roughness: 0.6 });
function shapeGeometry(s) {
  switch (s.shape) {
    case 'box': return new THREE.BoxGeometry(s.size[0], s.size[1], s.size[2]);
    case 'cylinder': return new THREE.CylinderGeometry(s.size[0], s.size[0], s.size[1], 20).rotateX(Math.PI / 2);
    case 'capsule': return new THREE.CapsuleGeometry(s.size[0], s.size[1], 6, 16).rotateX(Math.PI / 2);
    default: return new THREE.SphereGeometry(s.size[0], 20, 12);
  }
}
let robotKey = '';
let robotPoseKey = '';
function updateRobot(shapes) {
  const key = shapes.map((s) => `${s.link}:${s.shape}:${s.size.join(',')}`).join(';');
  if (key !== robotKey) {
    robotGroup.children.forEach((m) => m.geometry.dispose());
    robotGroup.clear();
    for (const s of shapes) robotGroup.add(new THREE.Mesh(shapeGeometry(s), linkMaterial));
    robotKey = key;
  }
  const pose = shapes.map((s) => `${s.position.map((v) => v.toFixed(4))}${s.orientation.map((v) => v.toFixed(4))}`).join(';');
  if (pose === robotPoseKey) return;
  robotPoseKey = pose;
  shapes.forEach((s, i) => {
    const m = robotGroup.children[i];
    m.position.set(...s.position);
    m.quaternion.set(...s.orientation);
  });
  requestRender();
}

function gripperGlyph(g, best) {
  // Hand frame: z = approach, y = closing (GPD). Fingers at ±width/2 along y, palm behind.
  const mat = new THREE.MeshStandardMaterial({ color: best ? 0x33dd66 : 0x8899aa, transparent: !best, opacity: best ? 1 : 0.45 });
  const group = new THREE.Group();
  const w = Math.max(g.width, 0.02);
  const finger = new THREE.BoxGeometry(0.008, 0.008, 0.05);
  for (const side of [-1, 1]) {
    const f = new THREE.Mesh(finger, mat);
    f.position.set(0, side * (w / 2 + 0.004), 0);
    group.add(f);
  }
  const palm = new THREE.Mesh(new THREE.BoxGeometry(0.01, w + 0.016, 0.008), mat);
  palm.position.set(0, 0, -0.029);
  group.add(palm);
  const stem = new THREE.Mesh(new THREE.BoxGeometry(0.006, 0.006, 0.06), mat);
  stem.position.set(0, 0, -0.063);
  group.add(stem);
  group.position.set(...g.position);
  group.quaternion.set(...g.orientation);
  return group;
}
let graspsKey = '';
function updateGrasps(c) {
  const key = c ? `${c.segment}:${c.sampled}:${c.grasps.map((g) => g.score).join(',')}` : '';
  if (key === graspsKey) return;
  graspsKey = key;
  disposeTree(graspGroup);
  const list = $('grasps');
  const table = $('graspTable');
  table.innerHTML = '';
  requestRender();
  if (!c) { list.textContent = '—'; return; }
  c.grasps.forEach((g, i) => graspGroup.add(gripperGlyph(g, i === 0)));
  list.textContent = c.grasps.length
    ? `${c.grasps.length} ranked for segment ${c.segment}; best score ${c.grasps[0].score.toFixed(4)}`
    : `none valid for segment ${c.segment} (sampled ${c.sampled}; rejected IK ${c.rejected[0]}, collision ${c.rejected[1]}, limits ${c.rejected[2]})`;
  if (!c.grasps.length) return;
  table.innerHTML = '<tr><th>rank</th><th>score</th><th>width</th><th>approach</th></tr>';
  for (const g of c.grasps.slice(0, 8)) {
    const tr = document.createElement('tr');
    if (g.rank === 0) tr.className = 'best';
    tr.innerHTML = `<td>${g.rank}</td><td>${g.score.toFixed(4)}</td><td>${(1000 * g.width).toFixed(0)} mm</td><td>${g.approach.map((v) => v.toFixed(2)).join(', ')}</td>`;
    table.appendChild(tr);
  }
}
let viewsKey = '';
function updateViews(views) {
  const key = JSON.stringify(views);
  if (key === viewsKey) return;
  const firstViews = views.length > 0 && viewGroup.children.length === 0;
  viewsKey = key;
  disposeTree(viewGroup);
  // The views of a new area arrive after it was framed: frame it again with them, unless the
  // operator moved the camera meanwhile.
  if (firstViews && aoi && !userMovedCamera) frameArea(aoi.center, aoi.radius);
  for (const v of views) {
    const cone = new THREE.Mesh(
      new THREE.ConeGeometry(0.025, 0.05, 4, 1, true).rotateX(-Math.PI / 2).translate(0, 0, 0.025),
      new THREE.MeshBasicMaterial({ color: v.current ? 0xffdd33 : v.visited ? 0x557755 : 0x5588cc, wireframe: true }),
    );
    cone.position.set(...v.position);
    cone.quaternion.set(...v.orientation);
    viewGroup.add(cone);
  }
  requestRender();
}

// ---- panel --------------------------------------------------------------------------------
// A field of the status saying whether the executed grasp held the object (ground truth of
// the simulation): a boolean, or an object with a boolean `success`, in the procedure or the
// status, under a name that says success, verdict or outcome.
function graspOutcome(s) {
  for (const obj of [s.procedure, s]) {
    for (const [k, v] of Object.entries(obj ?? {})) {
      if (!/success|verdict|outcome/i.test(k)) continue;
      const ok = typeof v === 'boolean' ? v : v && typeof v === 'object' && typeof v.success === 'boolean' ? v.success : null;
      const why = v && typeof v === 'object' && Array.isArray(v.failures) && v.failures.length ? `: ${v.failures.join('; ')}` : '';
      return { key: k, ok, text: ok === null ? 'not judged yet' : `${ok ? 'grasp succeeded' : 'grasp failed'}${why}` };
    }
  }
  return null;
}

function updateButtons() {
  const p = status?.procedure;
  const phase = p?.phase ?? 'idle';
  $('execute').disabled = !(p && phase === 'candidates_ready' && p.candidate_count > 0);
  $('explore').disabled = !p || !aoi || MOVING.includes(phase);
  $('reset').disabled = !p || MOVING.includes(phase);
}

let segmentsTableKey = '';
let healthKey = '';
function updatePanel(s) {
  const p = s.procedure;
  $('phase').textContent = p.phase.replace('_', ' ');
  $('phase').className = p.phase;
  $('detail').textContent = p.detail + (p.phase === 'exploring' && p.views_total ? ` (${p.views_done}/${p.views_total} views)` : '');
  const outcome = graspOutcome(s);
  $('outcome').textContent = outcome ? `${outcome.key}: ${outcome.text}` : '';
  $('outcome').className = outcome?.ok === true ? 'ok' : outcome?.ok === false ? 'bad' : '';
  const [def, min, max] = s.aoi_radius;
  const r = $('radius');
  if (r.min !== String(min) || r.max !== String(max)) {
    r.min = min; r.max = max;
    $('radiusValue').min = min; $('radiusValue').max = max;
    if (!aoi) setRadiusInputs(def);
  }
  if (p.aoi) {
    const key = `${p.aoi.center_m.join(',')}:${p.aoi.radius_m}`;
    if (key !== acceptedAoiKey) {
      acceptedAoiKey = key;
      setAoi(p.aoi.center_m, p.aoi.radius_m);
      frameArea(p.aoi.center_m, p.aoi.radius_m);
    }
  } else {
    acceptedAoiKey = '';
  }
  updateButtons();
  const segs = $('segments');
  const segKey = JSON.stringify([s.segments, p.selected_segment]);
  if (segKey !== segmentsTableKey) {
    segmentsTableKey = segKey;
    segs.innerHTML = s.segments.length ? '<tr><th>id</th><th>voxels</th><th>centroid, m</th><th>size, m</th></tr>' : '';
    for (const g of s.segments) {
      const tr = document.createElement('tr');
      tr.className = 'seg' + (g.id === p.selected_segment ? ' sel' : '');
      tr.dataset.id = String(g.id);
      const c = labelColor(g.id, null).getHexString();
      const size = g.bbox_max.map((v, i) => (v - g.bbox_min[i]).toFixed(2)).join('×');
      tr.innerHTML = `<td><span class="swatch" style="background:#${c}"></span>${g.id}</td><td>${g.voxels}</td><td>${g.centroid.map((v) => v.toFixed(2)).join(', ')}</td><td>${size}</td>`;
      segs.appendChild(tr);
    }
  }
  const hKey = JSON.stringify(s.health.map((x) => [x.name, x.state, x.detail]));
  if (hKey !== healthKey) {
    healthKey = hKey;
    const h = $('health');
    h.innerHTML = '';
    for (const x of s.health) {
      const tr = document.createElement('tr');
      tr.dataset.name = x.name;
      const td = (text, cls) => { const e = document.createElement('td'); e.textContent = text; if (cls) e.className = cls; return e; };
      tr.append(td(x.name), td(x.state, x.state), td(x.detail));
      h.appendChild(tr);
    }
  }
}
// One listener for the table that is rebuilt: a click on a row selects its segment.
$('segments').addEventListener('click', (e) => {
  const tr = e.target.closest('tr[data-id]');
  if (tr) command({ command: 'select', segment: Number(tr.dataset.id) });
});

function onStatus(s) {
  const prevPhase = status?.procedure?.phase;
  status = s;
  statusFrames++;
  updatePanel(s);
  updateRobot(s.robot);
  updateGrasps(s.candidates);
  updateViews(s.views);
  const key = s.segments.map((g) => `${g.id}:${g.voxels}`).join(',');
  if (key !== lastSegmentsKey || (prevPhase !== s.procedure.phase && s.procedure.phase === 'segmented')) {
    if (s.segments.length) scheduleMesh();
    lastSegmentsKey = key;
  }
  if (!s.segments.length && mesh && s.procedure.phase === 'idle') {
    // Reset: the map is gone.
    scene.remove(mesh.object);
    mesh.object.geometry.dispose();
    mesh.object.material.dispose();
    mesh = null;
    $('mapInfo').textContent = '';
    requestRender();
  }
  colourMesh();
  $('hint').textContent = SELECTING.includes(s.procedure.phase)
    ? 'click a segment to select it · shift-click to place a new area · drag to orbit'
    : MOVING.includes(s.procedure.phase)
      ? 'the arm is moving · ABORT (or Esc) stops it'
      : 'click the scene to place the area of interest, adjust it, then Explore · drag to orbit';
}

// ---- depth --------------------------------------------------------------------------------
const depthCanvas = $('depth');
const depthCtx = depthCanvas.getContext('2d');
function onDepth(buf) {
  if (buf.byteLength < 24) return;
  const dv = new DataView(buf);
  if (dv.getUint32(0, true) !== 0x31545044) return; // "DPT1"
  const w = dv.getUint32(4, true), h = dv.getUint32(8, true), scale = dv.getFloat32(12, true);
  if (buf.byteLength < 24 + 2 * w * h) return;
  const px = new Uint16Array(buf, 24, w * h);
  if (depthCanvas.width !== w || depthCanvas.height !== h) { depthCanvas.width = w; depthCanvas.height = h; }
  const img = depthCtx.createImageData(w, h);
  let valid = 0;
  for (let i = 0; i < w * h; i++) {
    const d = px[i] * scale;
    const t = d > 0 ? Math.min(1, Math.max(0, (d - 0.2) / 1.3)) : -1;
    const o = 4 * i;
    if (t < 0) { img.data[o] = img.data[o + 1] = img.data[o + 2] = 0; } else {
      valid++;
      img.data[o] = 255 * (1 - t); img.data[o + 1] = 255 * (1 - Math.abs(2 * t - 1)); img.data[o + 2] = 255 * t;
    }
    img.data[o + 3] = 255;
  }
  depthCtx.putImageData(img, 0, 0);
  depthFrames++;
  $('depthInfo').textContent = `${w}×${h}, ${((100 * valid) / (w * h)).toFixed(0)} % valid, frame ${depthFrames}`;
}

// ---- WebSocket ----------------------------------------------------------------------------
function connect() {
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  const ws = new WebSocket(`${proto}://${location.host}/api/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => { wsOpen = true; };
  ws.onmessage = (e) => {
    if (typeof e.data !== 'string') { onDepth(e.data); return; }
    let s;
    try { s = JSON.parse(e.data); } catch { return; }
    if (s && s.procedure) onStatus(s);
  };
  ws.onclose = () => {
    wsOpen = false;
    $('phase').textContent = 'disconnected';
    $('phase').className = 'disconnected';
    setTimeout(connect, 1000);
  };
}
connect();

// ---- test hook ----------------------------------------------------------------------------
function projectToClient(v) {
  camera.updateMatrixWorld();
  const ndc = v.clone().project(camera);
  if (!(ndc.z > -1 && ndc.z < 1)) return null; // behind the camera or beyond the far plane
  const rect = renderer.domElement.getBoundingClientRect();
  return { x: rect.left + ((ndc.x + 1) / 2) * rect.width, y: rect.top + ((1 - ndc.y) / 2) * rect.height };
}
function clickable(p) {
  const rect = renderer.domElement.getBoundingClientRect();
  if (!p || p.x < rect.left + 4 || p.x > rect.right - 4 || p.y < rect.top + 4 || p.y > rect.bottom - 4) return false;
  return document.elementFromPoint(p.x, p.y) === renderer.domElement;
}
// A page point where a click hits segment `id` of the displayed mesh (it and four points 3 px
// around it), as near as possible to the segment's centroid on screen; null when none.
function screenPositionOf(id, maxTries = 80) {
  if (!mesh) return null;
  const pos = mesh.object.geometry.getAttribute('position');
  const seg = status?.segments?.find((g) => g.id === id);
  const tris = [];
  const c = new THREE.Vector3();
  for (let t = 0; t < mesh.labels.length; t++) {
    if (mesh.labels[t] !== id) continue;
    c.set(0, 0, 0);
    for (let k = 0; k < 3; k++) c.add(new THREE.Vector3().fromBufferAttribute(pos, 3 * t + k));
    c.divideScalar(3);
    tris.push(c.clone());
  }
  if (!tris.length) return null;
  const centre = seg ? new THREE.Vector3(...seg.centroid) : tris.reduce((a, b) => a.add(b), new THREE.Vector3()).divideScalar(tris.length);
  const cs = projectToClient(centre);
  const cands = [];
  for (const w of tris) {
    const p = projectToClient(w);
    if (!p) continue;
    cands.push({ p, w, d: cs ? Math.hypot(p.x - cs.x, p.y - cs.y) : 0 });
  }
  cands.sort((a, b) => a.d - b.d);
  let tries = 0;
  for (const { p, w } of cands) {
    if (!clickable(p)) continue;
    if (++tries > maxTries) break;
    if (labelAt(p.x, p.y) !== id) continue;
    if ([[3, 0], [-3, 0], [0, 3], [0, -3]].every(([dx, dy]) => labelAt(p.x + dx, p.y + dy) === id)) {
      return { x: p.x, y: p.y, world: [w.x, w.y, w.z] };
    }
  }
  return null;
}
window.rgTest = {
  status: () => status,
  aoi: () => (aoi ? { center: [...aoi.center], radius: aoi.radius } : null),
  project: (p) => projectToClient(new THREE.Vector3(...p)),
  clickable: (p) => clickable(p),
  labelAt,
  screenPositionOf,
  info: () => ({
    wsOpen,
    statusFrames,
    depthFrames,
    framesRendered,
    softwareRenderer: software,
    robotLinks: robotGroup.children.length,
    graspGlyphs: graspGroup.children.length,
    viewPoses: viewGroup.children.length,
    meshTriangles: mesh ? mesh.labels.length : 0,
    meshGeneration: mesh ? mesh.generation : null,
    meshLabels: mesh ? [...new Set(mesh.labels)].sort((a, b) => a - b) : [],
    meshColouredFor: mesh ? mesh.colouredFor : undefined,
  }),
};
