// Real-browser test of the isocast viewer: `isocast serve` on loopback (any
// free port), headless Debian chromium driven by playwright-core.
//   node viewer_test.mjs ISOCAST_EXE ARTEFACT_DIR
// Loads the page, lets it pick the head phantom, rotates, changes the
// iso-value, moves the light and recolours; asserts that images arrive and
// differ, that re-composites cast no ray (/v1/metrics), that the depth
// read-out works and that the page logs no error. Screenshots go to
// ARTEFACT_DIR.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const CHROMIUM = '/usr/bin/chromium';
const [exe, artefacts] = process.argv.slice(2);
let passed = 0, failed = 0;

function check(ok, what) {
  if (ok) { passed++; console.log('ok   ' + what); } else { failed++; console.log('FAIL ' + what); }
}

function die(message) {
  console.error('browser test: ' + message);
  console.log(`0 passed, 1 failed`);
  process.exit(1);
}

if (!exe || !artefacts) die('usage: node viewer_test.mjs ISOCAST_EXE ARTEFACT_DIR');
if (!fs.existsSync(CHROMIUM)) die(`${CHROMIUM} not found: install Debian's chromium (scripts/setup.sh)`);
if (!fs.existsSync(exe)) die(`${exe} not found: build the isocast target first`);
let chromium;
try {
  ({ chromium } = await import('playwright-core'));
} catch (e) {
  die('playwright-core is not installed: run scripts/setup.sh (npm ci in tests/browser): ' + e.message);
}
fs.mkdirSync(artefacts, { recursive: true });

// Starts the server and resolves with the viewer's URL from its first line.
function startServer() {
  const proc = spawn(exe, ['serve', '--port', '0'], { stdio: ['ignore', 'pipe', 'pipe'] });
  return new Promise((resolve, reject) => {
    let out = '';
    const timer = setTimeout(() => reject(new Error('the server printed no URL in 60 s: ' + out)), 60000);
    proc.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/(http:\/\/127\.0\.0\.1:\d+\/)/);
      if (m) { clearTimeout(timer); resolve({ proc, url: m[1] }); }
    });
    proc.stderr.on('data', (d) => { out += d; });
    proc.on('exit', (code) => { clearTimeout(timer); reject(new Error(`the server exited (${code}): ${out}`)); });
  });
}

async function metrics(url) {
  const r = await fetch(url + 'v1/metrics');
  return r.json();
}

const server = await startServer().catch((e) => die(e.message));
const userDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-chromium-'));
let context;
try {
  context = await chromium.launchPersistentContext(userDir, {
    executablePath: CHROMIUM,
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
           '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 1000, height: 700 },
  });
  const page = context.pages()[0] || await context.newPage();
  const consoleErrors = [];
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));

  const viewer = () => page.evaluate(() => {
    const s = window.isocastViewer;
    return { still: s.stillRenders, interactive: s.interactiveRenders, composites: s.composites,
             busy: s.busy, errors: s.errors.slice(), volume: s.volume, renderId: s.renderId };
  });
  // Waits until the viewer is idle and `pred` holds (bounded).
  const settle = async (pred, what) => {
    await page.waitForFunction((p) => {
      const s = window.isocastViewer;
      return s && s.busy === 0 && new Function('s', 'return ' + p)(s);
    }, pred, { timeout: 180000, polling: 100 }).catch(() => { throw new Error('timed out waiting for ' + what); });
    await page.waitForTimeout(300);  // the debounced still render, if any
    await page.waitForFunction(() => window.isocastViewer.busy === 0, null, { timeout: 180000 });
    await page.waitForFunction(() => document.getElementById('image').complete, null, { timeout: 10000 });
  };
  const shot = async (name) => {
    const buf = await page.locator('#image').screenshot();
    fs.writeFileSync(path.join(artefacts, name + '.png'), buf);
    return buf;
  };

  await page.goto(server.url);
  await settle('s.stillRenders >= 1', 'the first still render');
  let v = await viewer();
  check(v.volume === 'head', 'the viewer picks the head phantom');
  const options = await page.locator('#volume option').allTextContents();
  check(options.includes('sphere') && options.includes('cone'), 'every phantom is listed');
  const first = await shot('1-initial');
  const natural = await page.evaluate(() => [document.getElementById('image').naturalWidth,
                                              document.getElementById('image').naturalHeight]);
  check(natural[0] === 512 && natural[1] === 512, 'the still image is 512x512');

  // Rotate: drag across the image (interactive frames), release (still).
  const box = await page.locator('#image').boundingBox();
  const cx = box.x + box.width / 2, cy = box.y + box.height / 2;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 8; ++i) {
    await page.mouse.move(cx + 12 * i, cy + 3 * i);
    await page.waitForTimeout(60);
  }
  await page.mouse.up();
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the still render after rotating');
  v = await viewer();
  check(v.interactive >= 1, `dragging asked for interactive renders (${v.interactive})`);
  const rotated = await shot('2-rotated');
  check(!rotated.equals(first), 'the rotated image differs from the first');

  // Iso-value: from bone (400 HU) to skin (-500 HU).
  await page.evaluate(() => {
    const iso = document.querySelector('.tissue .iso');
    iso.value = '-500';
    iso.dispatchEvent(new Event('change'));
  });
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the still render after the iso change');
  v = await viewer();
  const skin = await shot('3-iso-skin');
  check(!skin.equals(rotated), 'the skin iso-surface differs from the bone one');

  // Light: re-composite only, no ray.
  const before = await metrics(server.url);
  const pad = await page.locator('#light-pad').boundingBox();
  await page.mouse.click(pad.x + pad.width * 0.85, pad.y + pad.height * 0.2);
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite after moving the light');
  const lit = await shot('4-light');
  check(!lit.equals(skin), 'moving the light changes the image');
  v = await viewer();
  // Colour: re-composite only.
  await page.evaluate(() => {
    const c = document.querySelector('.tissue .color');
    c.value = '#ff3020';
    c.dispatchEvent(new Event('input'));
  });
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite after the colour change');
  const red = await shot('5-colour');
  check(!red.equals(lit), 'a new colour changes the image');
  const after = await metrics(server.url);
  check(after.rays_cast_total === before.rays_cast_total,
        `re-composites cast no ray (rays_cast_total ${before.rays_cast_total} -> ${after.rays_cast_total})`);
  check(after.composites_total >= before.composites_total + 2,
        `composites counted (${before.composites_total} -> ${after.composites_total})`);
  check(after.renders_total === before.renders_total, 'no render during re-compositing');

  // Depth under the cursor.
  await page.mouse.move(cx, cy);
  await page.mouse.move(cx + 1, cy + 1);
  await page.waitForFunction(() => /mm|no surface/.test(document.getElementById('readout').textContent),
                             null, { timeout: 20000 }).catch(() => {});
  const readout = await page.locator('#readout').textContent();
  check(/\d+\.\d\d mm/.test(readout), `the depth read-out shows mm (${readout})`);

  v = await viewer();
  check(v.errors.length === 0, 'the viewer reported no error ' + JSON.stringify(v.errors));
  check(consoleErrors.length === 0, 'no console errors ' + JSON.stringify(consoleErrors));
  await page.screenshot({ path: path.join(artefacts, '6-page.png') });
} catch (e) {
  check(false, 'browser session: ' + e.message);
} finally {
  if (context) await context.close().catch(() => {});
  server.proc.kill('SIGTERM');
  fs.rmSync(userDir, { recursive: true, force: true });
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 && passed > 0 ? 0 : 1);
