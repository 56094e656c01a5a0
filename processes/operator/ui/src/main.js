// Browser UI of the rescue-grasp operator process: 3D view (map mesh coloured by segment,
// robot, area-of-interest marker, view poses, gripper glyphs), procedure panel, depth image
// and process health. Data: WebSocket /api/ws (status JSON + binary depth frames), mesh from
// GET /api/mesh, commands by POST /api/command. World frame is z-up, metres.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const token = new URLSearchParams(location.search).get('token') || '';
const authHeaders = token ? { Authorization: `Bearer ${token}` } : {};
const $ = (id) => document.getElementById(id);

// ---- scene --------------------------------------------------------------------------------
const view = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: true });
renderer.setPixelRatio(window.devicePixelRatio);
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
const ground = new THREE.Mesh(new THREE.PlaneGeometry(10, 10), new THREE.MeshBasicMaterial({ visible: false }));
scene.add(ground);

function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

// ---- state --------------------------------------------------------------------------------
let status = null;
let aoi = null; // {center: [x,y,z], radius}
let mesh = null; // {object, labels: Uint32Array}
let lastSegmentsKey = '';

const aoiMarker = new THREE.Mesh(
  new THREE.SphereGeometry(1, 32, 16),
  new THREE.MeshBasicMaterial({ color: 0xffaa33, transparent: true, opacity: 0.18, depthWrite: false }),
);
aoiMarker.visible = false;
scene.add(aoiMarker);
const robotGroup = new THREE.Group();
scene.add(robotGroup);
const graspGroup = new THREE.Group();
scene.add(graspGroup);
const viewGroup = new THREE.Group();
scene.add(viewGroup);

function labelColor(label, selected) {
  if (label === 0) return new THREE.Color(0x777777);
  const c = new THREE.Color().setHSL(((label * 0.6180339887) % 1), 0.65, 0.55);
  if (selected !== null && label !== selected) c.multiplyScalar(0.35);
  if (selected !== null && label === selected) c.setRGB(1.0, 0.85, 0.2);
  return c;
}

// ---- API ----------------------------------------------------------------------------------
async function command(body) {
  const msg = $('message');
  try {
    const r = await fetch('/api/command', {
      method: 'POST',
      headers: { 'Content-Type': 'application/json', ...authHeaders },
      body: JSON.stringify(body),
    });
    const j = await r.json();
    msg.textContent = j.message || j.error || '';
    msg.className = r.ok ? '' : 'refused';
  } catch (e) {
    msg.textContent = `no answer: ${e}`;
    msg.className = 'refused';
  }
}

async function refreshMesh() {
  const r = await fetch('/api/mesh?segment=0', { headers: authHeaders });
  if (!r.ok) {
    $('message').textContent = `map: ${(await r.json()).error}`;
    return;
  }
  const buf = await r.arrayBuffer();
  const n = new DataView(buf).getUint32(0, true);
  const positions = new Float32Array(buf, 16, 9 * n);
  const normals = new Float32Array(buf, 16 + 36 * n, 9 * n);
  const labels = new Uint32Array(buf, 16 + 72 * n, n);
  const geom = new THREE.BufferGeometry();
  geom.setAttribute('position', new THREE.BufferAttribute(positions.slice(), 3));
  geom.setAttribute('normal', new THREE.BufferAttribute(normals.slice(), 3));
  geom.setAttribute('color', new THREE.BufferAttribute(new Float32Array(9 * n), 3));
  if (mesh) {
    scene.remove(mesh.object);
    mesh.object.geometry.dispose();
  }
  const object = new THREE.Mesh(geom, new THREE.MeshStandardMaterial({ vertexColors: true, side: THREE.DoubleSide, roughness: 0.8 }));
  mesh = { object, labels: labels.slice() };
  scene.add(object);
  colourMesh();
}

function colourMesh() {
  if (!mesh) return;
  const sel = status?.procedure?.selected_segment ?? null;
  const col = mesh.object.geometry.getAttribute('color');
  for (let t = 0; t < mesh.labels.length; t++) {
    const c = labelColor(mesh.labels[t], sel);
    for (let k = 0; k < 3; k++) col.setXYZ(3 * t + k, c.r, c.g, c.b);
  }
  col.needsUpdate = true;
}

// ---- picking ------------------------------------------------------------------------------
const raycaster = new THREE.Raycaster();
let downAt = null;
renderer.domElement.addEventListener('pointerdown', (e) => { downAt = [e.clientX, e.clientY]; });
renderer.domElement.addEventListener('pointerup', (e) => {
  if (!downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return; // a drag
  const rect = renderer.domElement.getBoundingClientRect();
  const p = new THREE.Vector2(((e.clientX - rect.left) / rect.width) * 2 - 1, -((e.clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(p, camera);
  const phase = status?.procedure?.phase ?? 'idle';
  const selecting = !e.shiftKey && ['segmented', 'selected', 'candidates_ready', 'done', 'failed'].includes(phase);
  const meshHit = mesh ? raycaster.intersectObject(mesh.object)[0] : undefined;
  if (selecting && meshHit) {
    const label = mesh.labels[meshHit.faceIndex];
    if (label > 0) command({ command: 'select', segment: label });
    return;
  }
  const hit = meshHit || raycaster.intersectObject(ground)[0];
  if (!hit) return;
  aoi = { center: [hit.point.x, hit.point.y, hit.point.z], radius: Number($('radius').value) };
  updateAoiMarker();
});

function updateAoiMarker() {
  if (!aoi) { aoiMarker.visible = false; return; }
  aoiMarker.visible = true;
  aoiMarker.position.set(...aoi.center);
  aoiMarker.scale.setScalar(aoi.radius);
  $('aoiPos').textContent = `centre ${aoi.center.map((v) => v.toFixed(3)).join(', ')} m`;
  $('explore').disabled = !status || ['exploring', 'executing'].includes(status.procedure.phase);
}

$('radius').addEventListener('input', () => {
  $('radiusValue').textContent = Number($('radius').value).toFixed(2);
  if (aoi) { aoi.radius = Number($('radius').value); updateAoiMarker(); }
});
$('explore').onclick = () => aoi && command({ command: 'aoi', center: aoi.center, radius: aoi.radius });
$('abort').onclick = () => command({ command: 'abort' });
$('reset').onclick = () => command({ command: 'reset' });
$('execute').onclick = () => command({ command: 'execute', rank: 0 });
$('refreshMap').onclick = () => refreshMesh();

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
function updateRobot(shapes) {
  if (robotGroup.children.length !== shapes.length) {
    robotGroup.clear();
    for (const s of shapes) robotGroup.add(new THREE.Mesh(shapeGeometry(s), linkMaterial));
  }
  shapes.forEach((s, i) => {
    const m = robotGroup.children[i];
    m.position.set(...s.position);
    m.quaternion.set(...s.orientation);
  });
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
function updateGrasps(c) {
  graspGroup.clear();
  const list = $('grasps');
  if (!c) { list.textContent = '—'; return; }
  c.grasps.forEach((g, i) => graspGroup.add(gripperGlyph(g, i === 0)));
  list.textContent = c.grasps.length
    ? `${c.grasps.length} ranked for segment ${c.segment}; best score ${c.grasps[0].score.toFixed(4)}`
    : `none valid for segment ${c.segment} (sampled ${c.sampled}; rejected IK ${c.rejected[0]}, collision ${c.rejected[1]}, limits ${c.rejected[2]})`;
}
function updateViews(views) {
  viewGroup.clear();
  for (const v of views) {
    const cone = new THREE.Mesh(
      new THREE.ConeGeometry(0.025, 0.05, 4, 1, true).rotateX(-Math.PI / 2).translate(0, 0, 0.025),
      new THREE.MeshBasicMaterial({ color: v.current ? 0xffdd33 : v.visited ? 0x557755 : 0x5588cc, wireframe: true }),
    );
    cone.position.set(...v.position);
    cone.quaternion.set(...v.orientation);
    viewGroup.add(cone);
  }
}

// ---- panel --------------------------------------------------------------------------------
function updatePanel(s) {
  const p = s.procedure;
  $('phase').textContent = p.phase.replace('_', ' ');
  $('detail').textContent = p.detail;
  $('execute').disabled = !(p.phase === 'candidates_ready' && p.candidate_count > 0);
  $('explore').disabled = !aoi || ['exploring', 'executing'].includes(p.phase);
  const [def, min, max] = s.aoi_radius;
  const r = $('radius');
  if (r.min !== String(min)) { r.min = min; r.max = max; r.value = def; $('radiusValue').textContent = def.toFixed(2); }
  if (p.aoi && (!aoi || p.phase === 'exploring')) { aoi = { center: p.aoi.center_m, radius: p.aoi.radius_m }; updateAoiMarker(); }
  const segs = $('segments');
  segs.innerHTML = '';
  for (const g of s.segments) {
    const tr = document.createElement('tr');
    tr.className = 'seg' + (g.id === p.selected_segment ? ' sel' : '');
    const c = labelColor(g.id, null).getHexString();
    tr.innerHTML = `<td><span class="swatch" style="background:#${c}"></span>${g.id}</td><td>${g.voxels} voxels</td><td>${g.centroid.map((v) => v.toFixed(2)).join(', ')}</td>`;
    tr.onclick = () => command({ command: 'select', segment: g.id });
    segs.appendChild(tr);
  }
  const h = $('health');
  h.innerHTML = '';
  for (const x of s.health) {
    const tr = document.createElement('tr');
    tr.innerHTML = `<td>${x.name}</td><td class="${x.state}">${x.state}</td><td>${x.detail}</td>`;
    h.appendChild(tr);
  }
}

function onStatus(s) {
  const prevPhase = status?.procedure?.phase;
  status = s;
  updatePanel(s);
  updateRobot(s.robot);
  updateGrasps(s.candidates);
  updateViews(s.views);
  const key = s.segments.map((g) => `${g.id}:${g.voxels}`).join(',');
  if (key !== lastSegmentsKey || prevPhase !== s.procedure.phase) {
    if (key !== lastSegmentsKey && s.segments.length) refreshMesh().catch(() => {});
    lastSegmentsKey = key;
    colourMesh();
  }
  $('hint').textContent = ['segmented', 'selected', 'candidates_ready', 'done', 'failed'].includes(s.procedure.phase)
    ? 'click a segment to select it · shift-click to place a new area'
    : 'click the scene to place the area of interest, set its radius, then Explore';
}

// ---- depth --------------------------------------------------------------------------------
const depthCanvas = $('depth');
const depthCtx = depthCanvas.getContext('2d');
function onDepth(buf) {
  const dv = new DataView(buf);
  if (dv.getUint32(0, true) !== 0x31545044) return; // "DPT1"
  const w = dv.getUint32(4, true), h = dv.getUint32(8, true), scale = dv.getFloat32(12, true);
  const px = new Uint16Array(buf, 24, w * h);
  if (depthCanvas.width !== w || depthCanvas.height !== h) { depthCanvas.width = w; depthCanvas.height = h; }
  const img = depthCtx.createImageData(w, h);
  for (let i = 0; i < w * h; i++) {
    const d = px[i] * scale;
    const t = d > 0 ? Math.min(1, Math.max(0, (d - 0.2) / 1.3)) : -1;
    const o = 4 * i;
    if (t < 0) { img.data[o] = img.data[o + 1] = img.data[o + 2] = 0; } else {
      img.data[o] = 255 * (1 - t); img.data[o + 1] = 255 * (1 - Math.abs(2 * t - 1)); img.data[o + 2] = 255 * t;
    }
    img.data[o + 3] = 255;
  }
  depthCtx.putImageData(img, 0, 0);
}

// ---- WebSocket ----------------------------------------------------------------------------
function connect() {
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  const ws = new WebSocket(`${proto}://${location.host}/api/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`);
  ws.binaryType = 'arraybuffer';
  ws.onmessage = (e) => (typeof e.data === 'string' ? onStatus(JSON.parse(e.data)) : onDepth(e.data));
  ws.onclose = () => { $('phase').textContent = 'disconnected'; setTimeout(connect, 1000); };
}
connect();

renderer.setAnimationLoop(() => {
  controls.update();
  renderer.render(scene, camera);
});
