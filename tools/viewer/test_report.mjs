#!/usr/bin/env node
// Opens a stage's report/index.html from disk in headless Chromium (Debian's
// /usr/bin/chromium through playwright-core, WebGL on SwiftShader) and checks:
// the 3D view gets ready with no request leaving file://, the canvas is drawn
// (not the blank background), Play moves the timeline and the time label,
// Pause stops it, the scrub bar and the events table seek, and a keypoint's
// position at a frame is the one of staged/keypoints.csv.
//   node test_report.mjs STAGE_DIR/report/index.html [--shot=PNG]
// Prints one line "VIEWER RESULT {json}"; exit 1 on the first failed check.
import { chromium } from 'playwright-core';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { pathToFileURL } from 'node:url';

const args = process.argv.slice(2);
const pagePath = path.resolve(args.find((a) => !a.startsWith('--')));
const shot = (args.find((a) => a.startsWith('--shot=')) || '').slice(7);
const BACKGROUND = [0x20, 0x24, 0x2b];
const t0 = Date.now();

function fail(msg) {
  console.log('VIEWER CHECK FAILED: ' + msg);
  process.exitCode = 1;
  throw new Error(msg);
}

// The CSV, read here: frame -> name -> [x, y, z], and frame -> time.
const csv = readFileSync(path.join(path.dirname(pagePath), '..', 'staged', 'keypoints.csv'), 'utf8').trim().split('\n');
const head = csv[0].split(',');
const col = (n) => head.indexOf(n);
const kp = new Map();
const times = new Map();
for (const line of csv.slice(1)) {
  const c = line.split(',');
  const f = +c[col('frame')];
  if (!kp.has(f)) kp.set(f, {});
  kp.get(f)[c[col('name')]] = [+c[col('x')], +c[col('y')], +c[col('z')]];
  times.set(f, +c[col('time_s')]);
}
const frames = [...kp.keys()].sort((a, b) => a - b);

const udd = mkdtempSync(path.join(os.tmpdir(), 'gaitrig-chromium-'));
let ctx;
const result = {};
try {
  ctx = await chromium.launchPersistentContext(udd, {
    executablePath: process.env.GAITRIG_CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
      '--disable-background-networking', '--disable-component-update', '--no-first-run'],
    viewport: { width: 1000, height: 800 },
  });
  const page = ctx.pages()[0] || (await ctx.newPage());
  const logs = [];
  const remote = [];
  page.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  page.on('request', (r) => { if (!/^(file|data|blob):/.test(r.url())) remote.push(r.url()); });
  await page.goto(pathToFileURL(pagePath).href, { waitUntil: 'commit', timeout: 120000 });
  await page.waitForFunction(() => document.body.dataset.state !== 'loading', null, { timeout: 120000, polling: 200 });
  const state = await page.evaluate(() => document.body.dataset.state);
  result.status = (await page.textContent('#status')).trim();
  if (state !== 'ready') fail(`the 3D view is not ready: ${result.status}\n${logs.join('\n')}`);
  await page.waitForFunction(() => window.gaitrigViewer.renderedFrames() > 0, null, { timeout: 60000, polling: 200 });
  result.webgl = await page.evaluate(() => {
    const g = document.querySelector('#view canvas').getContext('webgl2');
    return g ? g.getParameter(g.VERSION) : 'webgl1';
  });

  // Drawn: pixels that are not the background.
  const px = await page.evaluate((bg) => {
    const src = document.querySelector('#view canvas');
    const c = document.createElement('canvas');
    c.width = src.width; c.height = src.height;
    const g = c.getContext('2d');
    g.drawImage(src, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (Math.abs(d[i] - bg[0]) + Math.abs(d[i + 1] - bg[1]) + Math.abs(d[i + 2] - bg[2]) > 12) n++;
    }
    return { n, total: d.length / 4 };
  }, BACKGROUND);
  result.drawn_fraction = px.n / px.total;
  if (result.drawn_fraction < 0.05) fail(`the canvas is blank: ${px.n} of ${px.total} pixels drawn`);
  if (shot) await page.locator('#trial3d').screenshot({ path: shot });

  // Play moves the timeline, Pause stops it. (DOM clicks: on a loaded
  // machine SwiftShader draws a frame a second, too slow for synthetic input.)
  const click = (sel) => page.evaluate((s) => document.querySelector(s).click(), sel);
  const label0 = await page.textContent('#time');
  const tA = await page.evaluate(() => window.gaitrigViewer.getTime());
  await click('#play');
  await page.waitForFunction((a) => window.gaitrigViewer.getTime() > a + 0.1, tA, { timeout: 60000, polling: 100 });
  // Read together: the timeline goes on between two calls.
  const [tB, label1, slider] = await page.evaluate(() =>
    [window.gaitrigViewer.getTime(), document.getElementById('time').textContent, +document.getElementById('scrub').value]);
  result.play = { from_s: tA, to_s: tB, slider_s: slider, label_before: label0, label_after: label1 };
  if (!(tB > tA + 0.1)) fail(`Play did not move the timeline: ${tA} -> ${tB}`);
  if (label1 === label0) fail('the time label did not change');
  if (Math.abs(slider - tB) > 0.2) fail(`the scrub bar (${slider}) does not follow the time (${tB})`);
  await click('#play');
  const tC = await page.evaluate(() => window.gaitrigViewer.getTime());
  await page.waitForTimeout(300);
  const tD = await page.evaluate(() => window.gaitrigViewer.getTime());
  if (tD !== tC) fail(`Pause did not stop the timeline: ${tC} -> ${tD}`);

  // The scrub bar seeks.
  const duration = await page.evaluate(() => window.gaitrigViewer.duration);
  const target = Math.round(duration * 0.4 * 60) / 60;
  await page.evaluate((v) => { const s = document.getElementById('scrub'); s.value = v; s.dispatchEvent(new Event('input')); }, String(target));
  const tS = await page.evaluate(() => window.gaitrigViewer.getTime());
  result.scrub = { to_s: target, got_s: tS };
  if (Math.abs(tS - target) > 0.02) fail(`the scrub bar set ${tS}, not ${target}`);

  // Clicking an event seeks to it.
  const rows = await page.$$('tr[data-t]');
  result.event_rows = rows.length;
  if (rows.length > 0) {
    const row = rows[Math.floor(rows.length / 2)];
    const want = +(await row.getAttribute('data-t'));
    await row.evaluate((r) => r.click());
    const got = await page.evaluate(() => window.gaitrigViewer.getTime());
    if (Math.abs(got - want) > 1e-3) fail(`clicking an event went to ${got}, not ${want}`);
  }
  result.ticks = await page.$$eval('#ticks .tick', (t) => t.length);
  if (result.ticks !== result.event_rows) fail(`${result.ticks} event marks on the timeline, ${result.event_rows} events`);

  // A keypoint where keypoints.csv has it.
  const f = frames[Math.floor(frames.length / 2)];
  const t = times.get(f) - times.get(frames[0]);
  const name = Object.keys(kp.get(f)).includes('l_ankle') ? 'l_ankle' : Object.keys(kp.get(f))[0];
  const p = await page.evaluate(([t, n]) => { window.gaitrigViewer.setTime(t); return window.gaitrigViewer.keypointFloor(n); }, [t, name]);
  const err = Math.max(...p.map((v, i) => Math.abs(v - kp.get(f)[name][i])));
  result.keypoint = { frame: f, name, viewer: p, csv: kp.get(f)[name], max_error_m: err };
  if (err > 1e-4) fail(`${name} at frame ${f} is ${err} m from keypoints.csv`);

  if (remote.length) fail('requests that left the disk: ' + remote.join(' '));
  const errors = logs.filter((l) => /^(error|pageerror)/.test(l));
  if (errors.length) fail('console errors:\n' + errors.join('\n'));
  result.seconds = (Date.now() - t0) / 1000;
  console.log('VIEWER RESULT ' + JSON.stringify(result));
} catch (e) {
  if (!process.exitCode) { console.log('VIEWER CHECK FAILED: ' + e.message); process.exitCode = 1; }
} finally {
  if (ctx) await ctx.close();
  rmSync(udd, { recursive: true, force: true });
}
