#!/usr/bin/env node
// Browser test of the operator UI against a running pipeline on the simulated clutter scene
// (config/scenes/clutter.toml): playwright-core drives Debian's chromium (software WebGL) and
// performs the operator's two interactions with the real mouse and keyboard:
//
//   1. click the ground in the 3D view under the area of interest, adjust the marker (centre
//      and radius of the target, TARGETS below) and press Explore; wait for `segmented`;
//   2. click the target in the 3D map (the tape roll by default, RG_BROWSER_TARGET=pipe for
//      the pipe; its segment told by its bounding box), check it is highlighted with its
//      ranked grasps, press Execute and wait for `done` (and, when the status reports one, a
//      successful grasp outcome).
//
// Clicks go through the UI's own event handlers; `window.rgTest` (src/main.js) only tells the
// test where on screen a world point or a visible part of a segment is.
//
//   node tests/grasp.spec.mjs          # from processes/operator/ui, the pipeline running
//
// Environment: RG_UI_URL (default http://127.0.0.1:8088/), RG_BROWSER_TEST_OUT (screenshots,
// status and browser log; default <repo>/target/browser-test), CHROMIUM (default
// /usr/bin/chromium), RG_EXPLORE_TIMEOUT_S (300), RG_CANDIDATES_TIMEOUT_S (120),
// RG_EXECUTE_TIMEOUT_S (300), RG_BROWSER_TARGET (tape_roll | pipe; default tape_roll), RG_HEADED=1 to
// watch it.
// Exit code 0: the grasp was executed (and succeeded where the status says); 1: otherwise.
import { chromium } from 'playwright-core';
import { mkdirSync, writeFileSync, appendFileSync, rmSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import path from 'node:path';

const REPO = fileURLToPath(new URL('../../../../', import.meta.url));
const URL_ = process.env.RG_UI_URL || 'http://127.0.0.1:8088/';
const OUT = path.resolve(process.env.RG_BROWSER_TEST_OUT || path.join(REPO, 'target/browser-test'));
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
const secs = (name, def) => 1000 * Number(process.env[name] || def);
const EXPLORE_MS = secs('RG_EXPLORE_TIMEOUT_S', 300);
const CANDIDATES_MS = secs('RG_CANDIDATES_TIMEOUT_S', 120);
const EXECUTE_MS = secs('RG_EXECUTE_TIMEOUT_S', 300);

// The clutter scene's targets (RG_BROWSER_TARGET, default tape_roll): the area of interest, where
// the object lies and how its map segment is told from the others (by its bounding box).
const TARGETS = {
  // The tape roll (a torus: ring 126 mm across, its tube 36 mm thick, on the ground at
  // [0.76, 0.24] m): the segment of about its size nearest to its centre. Its tube is pinched
  // with one finger in the ring's hole.
  tape_roll: {
    aoi: [0.76, 0.24, 0.03],
    radius: 0.12,
    near: [0.76, 0.24, 0.018],
    what: '80-180 mm across in x and y, under 70 mm high, centroid within 0.06 m of [0.76, 0.24, 0.018]',
    fits: (r) => r.ext[0] >= 0.08 && r.ext[0] <= 0.18 && r.ext[1] >= 0.08 && r.ext[1] <= 0.18 && r.ext[2] <= 0.07 && r.dist <= 0.06,
  },
  // The pipe (0.5 m long, 0.09 m thick, lying 10 degrees off y; the ground cut by the area
  // is as wide as long): elongated along y. It fills the 100 mm gripper: hard.
  pipe: {
    aoi: [0.6, 0.0, 0.05],
    radius: 0.2,
    near: [0.6, 0.0, 0.09],
    what: 'elongated along y, centroid within 0.1 m of [0.6, 0, 0.09]',
    fits: (r) => r.ext[1] >= 0.3 && r.ext[1] >= 1.5 * r.ext[0] && r.dist <= 0.1,
  },
};
const TARGET_NAME = process.env.RG_BROWSER_TARGET || 'tape_roll';
const TARGET = TARGETS[TARGET_NAME];
if (!TARGET) {
  console.error(`RG_BROWSER_TARGET=${TARGET_NAME}: expected one of ${Object.keys(TARGETS).join(', ')}`);
  process.exit(2);
}
const AOI_CENTER = TARGET.aoi;
const AOI_RADIUS = TARGET.radius;

mkdirSync(OUT, { recursive: true });
// What an earlier run left (a stale failure.png beside a new done.png would mislead).
for (const f of ['segmented.png', 'candidates.png', 'done.png', 'failure.png', 'status.json']) rmSync(path.join(OUT, f), { force: true });
const browserLog = path.join(OUT, 'browser.log');
writeFileSync(browserLog, '');
const t0 = Date.now();
const log = (...a) => console.log(`[${((Date.now() - t0) / 1000).toFixed(1).padStart(6)} s]`, ...a);
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
class TestFailure extends Error {}
const fail = (msg) => { throw new TestFailure(msg); };

let browser;
let page;

async function status() {
  return page.evaluate(() => window.rgTest?.status() ?? null);
}
async function info() {
  return page.evaluate(() => window.rgTest.info());
}

// Polls `check` (returns a truthy value when done, may throw a TestFailure) until `ms`.
// Prints every change of the procedure's phase and detail, and of a process's health state,
// on the way.
let lastShown = '';
const healthShown = new Map();
async function waitFor(what, ms, check) {
  const until = Date.now() + ms;
  for (;;) {
    const s = await status();
    if (s) {
      const shown = `${s.procedure.phase}: ${s.procedure.detail}`;
      if (shown !== lastShown) { log(`  procedure ${shown}`); lastShown = shown; }
      for (const h of s.health) {
        const was = healthShown.get(h.name);
        if (was !== undefined && was !== h.state) log(`  process ${h.name}: ${was} -> ${h.state} ${h.detail}`);
        healthShown.set(h.name, h.state);
      }
    }
    const v = await check(s);
    if (v) return v;
    if (Date.now() > until) fail(`timed out after ${ms / 1000} s waiting for ${what}${s ? ` (phase ${s.procedure.phase}: ${s.procedure.detail})` : ''}`);
    await sleep(250);
  }
}
function failedPhase(s, during) {
  if (s?.procedure?.phase === 'failed') fail(`the procedure failed during ${during}: ${s.procedure.detail}`);
}
const near = (a, b, tol) => a.every((v, i) => Math.abs(v - b[i]) <= tol);

function pickTarget(segments) {
  const rows = segments.map((g) => {
    const ext = g.bbox_max.map((v, i) => v - g.bbox_min[i]);
    const dist = Math.hypot(...g.centroid.map((v, i) => v - TARGET.near[i]));
    return { id: g.id, voxels: g.voxels, ext, dist, centroid: g.centroid };
  });
  for (const r of rows) {
    log(`  segment ${String(r.id).padStart(3)}: ${String(r.voxels).padStart(6)} voxels, centroid ${r.centroid.map((v) => v.toFixed(3)).join(', ')}, size ${r.ext.map((v) => v.toFixed(3)).join(' x ')}, ${r.dist.toFixed(3)} m from ${TARGET.near}`);
  }
  // Of the segments that fit, the nearest, then the longest.
  const fitting = rows.filter(TARGET.fits);
  fitting.sort((a, b) => a.dist - b.dist || Math.max(...b.ext) - Math.max(...a.ext));
  return fitting[0] ?? null;
}

async function screenshot(name) {
  const file = path.join(OUT, name);
  await page.screenshot({ path: file });
  log(`screenshot ${file}`);
  return file;
}

async function main() {
  log(`UI ${URL_}, chromium ${CHROMIUM}, output ${OUT}`);
  browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: process.env.RG_HEADED !== '1',
    // Software WebGL (SwiftShader through ANGLE): no GPU on CI machines. The page itself is
    // composited in software: compositing it with SwiftShader costs most of a core (60 % of
    // one here against 7 %), which the pipeline's real-time processes need.
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
      '--disable-gpu-compositing', '--disable-dev-shm-usage'],
  });
  page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  const pageErrors = [];
  page.on('console', (m) => appendFileSync(browserLog, `console.${m.type()}: ${m.text()}\n`));
  page.on('pageerror', (e) => { pageErrors.push(e.message); appendFileSync(browserLog, `pageerror: ${e.stack || e.message}\n`); });
  page.on('requestfailed', (r) => appendFileSync(browserLog, `requestfailed: ${r.url()} ${r.failure()?.errorText}\n`));
  page.on('response', (r) => { if (r.status() >= 400) appendFileSync(browserLog, `HTTP ${r.status()}: ${r.request().method()} ${r.url()}\n`); });

  await page.goto(URL_, { waitUntil: 'load' });
  await page.waitForFunction(() => window.rgTest && window.rgTest.info().statusFrames > 0, null, { timeout: 20000 })
    .catch(() => fail('the UI did not load or got no status over its WebSocket (is the UI built, the operator running?)'));
  const sw = (await info()).softwareRenderer;
  log(`UI loaded${sw ? `, software WebGL (${sw}): no antialiasing, at most 5 frames/s` : ''}`);

  // A pipeline that is not fresh: back to idle with the UI's Reset.
  let s = await status();
  if (s.procedure.phase !== 'idle') {
    log(`the procedure is ${s.procedure.phase}, not idle: Reset`);
    if (['exploring', 'executing'].includes(s.procedure.phase)) await page.click('#abort');
    await waitFor('the procedure to stop moving', 30000, (x) => !['exploring', 'executing'].includes(x.procedure.phase));
    await page.click('#reset');
    await waitFor('idle after Reset', 30000, (x) => x.procedure.phase === 'idle');
  }
  // Every process of the pipeline is listed with its health; wait for all to run. A drive
  // stop latched while the pipeline started (the arm driver's heartbeat watch on a
  // loaded machine) is what an operator clears with Reset: so does the test, twice at most.
  let resets = 0, lastReset = 0, stableSince = null;
  const STABLE_MS = 5000;
  await waitFor('every process to be running (for 5 s)', 90000, async (s) => {
    const rows = await page.$$eval('#health tr', (trs) => trs.map((tr) => [tr.dataset.name, tr.children[1]?.textContent, tr.children[2]?.textContent]));
    if (!s || rows.length !== s.health.length || rows.length === 0) return false;
    const faulted = rows.filter(([, st]) => st === 'faulted');
    if (faulted.length && s.procedure.phase === 'idle' && Date.now() - lastReset > 5000) {
      if (resets >= 2) fail(`still faulted after ${resets} resets: ${faulted.map((r) => `${r[0]}: ${r[2]}`).join('; ')}`);
      resets++;
      lastReset = Date.now();
      log(`  WARNING: ${faulted.map((r) => `${r[0]} faulted (${r[2]})`).join('; ')}: Reset`);
      await page.click('#reset');
    }
    // Running for a while, not just now: the drives' heartbeat watch trips in the first
    // seconds when the machine is busy starting the processes.
    if (!rows.every(([, st]) => st === 'running')) { stableSince = null; return false; }
    stableSince ??= Date.now();
    return Date.now() - stableSince >= STABLE_MS;
  });
  s = await status();
  log(`all ${s.health.length} processes running: ${s.health.map((h) => h.name).join(', ')}`);
  if (s.procedure.phase !== 'idle') fail(`the procedure is ${s.procedure.phase}, not idle, after the resets`);

  if (!(await info()).robotLinks) fail('the robot is not drawn');

  // ---- interaction 1: place the area of interest, adjust it, explore ----------------------
  log('interaction 1: place the area of interest');
  const ground = await page.evaluate((p) => window.rgTest.project(p), [AOI_CENTER[0], AOI_CENTER[1], 0]);
  if (!ground || !(await page.evaluate((p) => window.rgTest.clickable(p), ground))) fail(`the ground under the area is not visible in the 3D view (${JSON.stringify(ground)})`);
  await page.mouse.click(ground.x, ground.y);
  const placed = await page.evaluate(() => window.rgTest.aoi());
  if (!placed) fail('a click on the scene placed no area of interest');
  log(`  click at (${ground.x.toFixed(1)}, ${ground.y.toFixed(1)}) px placed the marker at ${placed.center.map((v) => v.toFixed(3)).join(', ')} m`);
  // Where the click was: on the ground, or on the map where one is shown already (the camera
  // may have seen the scene before the area was set); either way under the mouse.
  const back = await page.evaluate((p) => window.rgTest.project(p), placed.center);
  if (!back || Math.hypot(back.x - ground.x, back.y - ground.y) > 2) fail(`the marker ${placed.center} is not under the click (it projects to ${JSON.stringify(back)})`);
  // Adjust: the height above the ground and the radius, in the panel's fields.
  await page.fill('#aoiX', String(AOI_CENTER[0]));
  await page.fill('#aoiY', String(AOI_CENTER[1]));
  await page.fill('#aoiZ', String(AOI_CENTER[2]));
  await page.fill('#radiusValue', String(AOI_RADIUS));
  const adjusted = await page.evaluate(() => window.rgTest.aoi());
  if (!near(adjusted.center, AOI_CENTER, 1e-9) || Math.abs(adjusted.radius - AOI_RADIUS) > 1e-9) fail(`the adjusted marker is ${JSON.stringify(adjusted)}`);
  if (Number(await page.inputValue('#radius')) !== AOI_RADIUS) fail('the radius slider did not follow the radius field');
  log(`  adjusted to ${adjusted.center.join(', ')} m, radius ${adjusted.radius} m`);
  if (await page.isDisabled('#explore')) fail('Explore is disabled with an area placed');
  await page.click('#explore');
  await waitFor('the area to be accepted', 10000, async (x) => {
    const no = await page.$eval('#message', (e) => (e.className === 'refused' ? e.textContent : ''));
    if (no) fail(`Explore was refused: ${no}`);
    failedPhase(x, 'exploration');
    const a = x.procedure.aoi;
    if (a && !(near(a.center_m, AOI_CENTER, 1e-9) && Math.abs(a.radius_m - AOI_RADIUS) < 1e-9)) fail(`the accepted area is ${JSON.stringify(a)}`);
    return a && x.procedure.last_command_id > s.procedure.last_command_id;
  });
  const tExplore = Date.now();
  let maxViews = 0;
  s = await waitFor('exploration to end (segmented)', EXPLORE_MS, async (x) => {
    failedPhase(x, 'exploration');
    maxViews = Math.max(maxViews, (await info()).viewPoses);
    return x.procedure.phase === 'segmented' || SELECTED.includes(x.procedure.phase) ? x : null;
  });
  log(`explored in ${((Date.now() - tExplore) / 1000).toFixed(1)} s: ${s.procedure.views_done}/${s.procedure.views_total} views, ${s.segments.length} segments`);
  let i = await info();
  if (i.depthFrames === 0) fail('the UI showed no depth image');
  if (maxViews === 0) fail('the UI showed no view poses during exploration');
  log(`  UI: ${i.depthFrames} depth images, ${maxViews} view poses, ${i.robotLinks} robot links, ${i.framesRendered} frames rendered`);
  await screenshot('segmented.png');

  // ---- interaction 2: click the target, check the grasps, execute --------------------------
  log(`interaction 2: select the ${TARGET_NAME}`);
  const target = pickTarget(s.segments);
  if (!target) fail(`no segment looks like the ${TARGET_NAME} (${TARGET.what})`);
  log(`  the ${TARGET_NAME} is segment ${target.id}`);
  let selected = false;
  for (let attempt = 1; attempt <= 3 && !selected; attempt++) {
    const at = await waitFor(`segment ${target.id} in the displayed map`, 30000, async () =>
      page.evaluate((id) => window.rgTest.screenPositionOf(id), target.id));
    const before = (await status()).procedure.last_command_id;
    log(`  click at (${at.x.toFixed(1)}, ${at.y.toFixed(1)}) px on ${at.world.map((v) => v.toFixed(3)).join(', ')} m`);
    await page.mouse.click(at.x, at.y);
    const x = await waitFor('the selection', 10000, (y) => y.procedure.last_command_id > before && y.procedure.selected_segment != null && y);
    selected = x.procedure.selected_segment === target.id;
    if (!selected) log(`  selected segment ${x.procedure.selected_segment} instead (the map changed under the click?); again`);
  }
  if (!selected) fail(`clicking segment ${target.id} did not select it`);
  s = await waitFor('ranked grasps', CANDIDATES_MS, (x) => {
    failedPhase(x, 'grasp detection');
    if (x.procedure.selected_segment !== target.id) fail(`the selection changed to ${x.procedure.selected_segment}`);
    return x.procedure.phase === 'candidates_ready' ? x : null;
  });
  if (!(s.procedure.candidate_count > 0)) fail(`no valid grasp for the ${TARGET_NAME}: ${s.procedure.detail}`);
  // Highlighted: the mesh coloured for the selection, its row marked, the grasps drawn.
  await waitFor('the highlight and the grasp glyphs', 5000, async () => {
    const j = await info();
    const row = await page.$eval('#segments tr.sel', (tr) => tr.dataset.id).catch(() => null);
    return j.meshColouredFor === target.id && row === String(target.id) && j.graspGlyphs === s.candidates.grasps.length;
  });
  const rows = await page.$$eval('#graspTable tr', (t) => t.length);
  log(`  ${s.procedure.candidate_count} ranked grasps (best score ${s.candidates.grasps[0].score.toFixed(4)}), ${rows - 1} listed, highlighted`);
  const abortBox = await page.locator('#abort').boundingBox();
  if (!abortBox || !(await page.isEnabled('#abort')) || abortBox.y < 0 || abortBox.y + abortBox.height > 900) fail('ABORT is not on screen');
  await screenshot('candidates.png');
  if (await page.isDisabled('#execute')) fail('Execute is disabled with ranked grasps');
  const beforeExec = s.procedure.last_command_id;
  await page.click('#execute');
  await waitFor('execution to start', 10000, async (x) => {
    const no = await page.$eval('#message', (e) => (e.className === 'refused' ? e.textContent : ''));
    if (no) fail(`Execute was refused: ${no}`);
    return x.procedure.last_command_id > beforeExec;
  });
  const tExec = Date.now();
  s = await waitFor('the grasp to be executed (done)', EXECUTE_MS, (x) => {
    failedPhase(x, 'execution');
    return x.procedure.phase === 'done' ? x : null;
  });
  log(`executed in ${((Date.now() - tExec) / 1000).toFixed(1)} s: ${s.procedure.detail}`);

  // Ground truth of the simulation, when the status reports it: a field of `procedure` or of
  // the status whose name says success, verdict or outcome, holding a boolean or an object
  // with a boolean `success` (null or missing while not judged yet).
  const outcomeOf = (x) => {
    for (const obj of [x?.procedure, x]) {
      for (const [k, v] of Object.entries(obj ?? {})) {
        if (!/success|verdict|outcome/i.test(k)) continue;
        const ok = typeof v === 'boolean' ? v : v && typeof v === 'object' && typeof v.success === 'boolean' ? v.success : null;
        return { k, v, ok };
      }
    }
    return null;
  };
  let outcome = outcomeOf(s);
  if (outcome) {
    s = await waitFor(`${outcome.k} to be reported`, 20000, (x) => (outcomeOf(x)?.ok != null ? x : null)).catch(() => s);
    outcome = outcomeOf(s);
    log(`  ${outcome.k} = ${JSON.stringify(outcome.v)}`);
    if (outcome.ok !== true) fail(`the grasp did not succeed: ${outcome.k} = ${JSON.stringify(outcome.v)} (${s.procedure.detail})`);
  } else {
    log('  (the status has no grasp-success field; phase done is the result)');
  }
  await sleep(500);
  await screenshot('done.png');
  if (pageErrors.length) fail(`the page raised errors: ${pageErrors.join(' | ')}`);
  writeFileSync(path.join(OUT, 'status.json'), JSON.stringify(await status(), null, 1));
}
const SELECTED = ['selected', 'candidates_ready', 'executing', 'done'];

let code = 0;
try {
  await main();
  log(`PASS (${((Date.now() - t0) / 1000).toFixed(1)} s)`);
} catch (e) {
  code = 1;
  console.error(`FAIL: ${e instanceof TestFailure ? e.message : e.stack || e}`);
  if (page) {
    await screenshot('failure.png').catch((x) => console.error(`no screenshot: ${x}`));
    const s = await status().catch(() => null);
    if (s) {
      writeFileSync(path.join(OUT, 'status.json'), JSON.stringify(s, null, 1));
      console.error(`final procedure state: ${JSON.stringify(s.procedure)}`);
      for (const h of s.health.filter((x) => x.state !== 'running')) console.error(`  ${h.name}: ${h.state} ${h.detail}`);
    }
  }
  console.error(`browser log: ${browserLog}`);
} finally {
  await browser?.close().catch(() => {});
}
process.exit(code);
