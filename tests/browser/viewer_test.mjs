// Real-browser test of the isocast viewer: `isocast serve` on loopback (any
// free port), headless Debian chromium driven by playwright-core.
//   node viewer_test.mjs ISOCAST_EXE ARTEFACT_DIR
// Loads the page, lets it pick the head phantom, rotates, changes the
// iso-value, recolours, moves the light and a cut plane, flies the
// endoscope, switches to MIP and MPR. Every image is decoded in the page
// (canvas) and compared pixel by pixel: a rotation changes the image, a
// colour or light change keeps the covered pixels and the depth (only the
// shading changes), re-composites cast no ray (/v1/metrics and
// X-Rays-Cast). The depth read-out shows mm; the page logs no error and no
// request fails. Screenshots go to ARTEFACT_DIR.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const CHROMIUM = '/usr/bin/chromium';
// The viewer renders S x S (#size=S): small enough for the ASan build.
const S = 256;
const [exe, artefacts] = process.argv.slice(2);
let passed = 0, failed = 0;
const t0 = Date.now();

function check(ok, what) {
  const at = `[${((Date.now() - t0) / 1000).toFixed(1).padStart(5)} s] `;
  if (ok) { passed++; console.log('ok   ' + at + what); } else { failed++; console.log('FAIL ' + at + what); }
}

function die(message) {
  console.error('browser test: ' + message);
  console.log('0 passed, 1 failed');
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

// ---------------------------------------------------------------------------
// Decoded images (RGBA from the page's canvas) and their comparisons.

function pixelsDiffering(a, b) {
  if (a.w !== b.w || a.h !== b.h) return a.w * a.h;
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4)
    if (a.data[i] !== b.data[i] || a.data[i + 1] !== b.data[i + 1] || a.data[i + 2] !== b.data[i + 2] ||
        a.data[i + 3] !== b.data[i + 3]) ++n;
  return n;
}

// Pixels where the image covers something (alpha > 0: a surface or a cut face).
function covered(a) {
  let n = 0;
  for (let i = 3; i < a.data.length; i += 4) if (a.data[i] > 0) ++n;
  return n;
}

// Pixels brighter than black (projections are grey PNGs, 0 where nothing is).
function bright(a) {
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) if (a.data[i] + a.data[i + 1] + a.data[i + 2] > 0) ++n;
  return n;
}

// Pixels covered in one image and not in the other.
function coverageDiffering(a, b) {
  let n = 0;
  for (let i = 3; i < a.data.length; i += 4) if ((a.data[i] > 0) !== (b.data[i] > 0)) ++n;
  return n;
}

// Mean of each channel over the covered pixels.
function meanColour(a) {
  const sum = [0, 0, 0];
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    if (a.data[i + 3] === 0) continue;
    for (let c = 0; c < 3; ++c) sum[c] += a.data[i + c];
    ++n;
  }
  return sum.map((s) => s / Math.max(n, 1));
}

// ---------------------------------------------------------------------------

const server = await startServer().catch((e) => die(e.message));
// Asking for a phantom starts its load: both load while chromium starts.
for (const id of ['head', 'colon']) await fetch(server.url + 'v1/volumes/' + id).catch(() => {});
const userDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-chromium-'));
let context;
try {
  context = await chromium.launchPersistentContext(userDir, {
    executablePath: CHROMIUM,
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
           '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 1000, height: 760 },
  });
  const page = context.pages()[0] || await context.newPage();
  const consoleErrors = [], failedRequests = [];
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  // Aborted fetches are the viewer's latest-wins at work; anything else is a failure.
  page.on('requestfailed', (r) => {
    const why = r.failure() ? r.failure().errorText : '';
    if (why !== 'net::ERR_ABORTED') failedRequests.push(`${r.method()} ${r.url()}: ${why}`);
  });
  page.on('response', (r) => { if (r.status() >= 400) failedRequests.push(`${r.request().method()} ${r.url()}: ${r.status()}`); });

  const viewer = () => page.evaluate(() => {
    const s = window.isocastViewer;
    return { still: s.stillRenders, interactive: s.interactiveRenders, composites: s.composites,
             interactiveAsked: s.interactiveAsked, projections: s.projections, errors: s.errors.slice(), volume: s.volume,
             renderId: s.renderId, last: s.last, mode: s.mode };
  });
  // Waits until the viewer is idle (no request, no pending still) and `pred` holds.
  // A new error in the viewer ends the wait at once, naming it.
  const settle = async (pred, what) => {
    const errorsBefore = (await viewer()).errors.length;
    const idle = ([p, n]) => {
      const s = window.isocastViewer;
      if (s && s.errors.length > n) return true;
      return s && s.idle && s.idle() && new Function('s', 'return ' + p)(s) &&
             document.getElementById('image').complete;
    };
    for (let round = 0; round < 2; ++round) {  // twice: a debounced still may follow
      await page.waitForFunction(idle, [pred, errorsBefore], { timeout: 60000, polling: 100 })
        .catch(() => { throw new Error('timed out waiting for ' + what); });
      const errors = (await viewer()).errors;
      if (errors.length > errorsBefore) throw new Error(`${what}: the viewer reported ${errors.slice(errorsBefore).join('; ')}`);
      if (round === 0) await page.waitForTimeout(100);
    }
  };
  // The shown image, decoded by the browser, and a screenshot of it.
  let shots = 0;
  const image = async (name) => {
    const file = `${String(++shots).padStart(2, '0')}-${name}.png`;
    fs.writeFileSync(path.join(artefacts, file), await page.locator('#image').screenshot());
    const { w, h, b64 } = await page.evaluate(async () => {
      const img = document.getElementById('image');
      await img.decode();
      const c = document.createElement('canvas');
      c.width = img.naturalWidth; c.height = img.naturalHeight;
      const ctx = c.getContext('2d');
      ctx.drawImage(img, 0, 0);
      const d = ctx.getImageData(0, 0, c.width, c.height).data;
      let s = '';
      for (let i = 0; i < d.length; i += 0x8000) s += String.fromCharCode.apply(null, d.subarray(i, i + 0x8000));
      return { w: c.width, h: c.height, b64: btoa(s) };
    });
    return { w, h, data: Buffer.from(b64, 'base64') };
  };
  const setInput = (selector, value, event) => page.evaluate(([sel, val, ev]) => {
    const el = document.querySelector(sel);
    if (el.type === 'checkbox') el.checked = val; else el.value = String(val);
    el.dispatchEvent(new Event(ev, { bubbles: true }));
  }, [selector, value, event]);
  // Hovers over (x, y) (page coordinates) and waits for that pixel's read-out.
  const readDepthAt = async (x, y) => {
    const b = await page.locator('#image').boundingBox();
    const px = Math.floor((x - b.x) / b.width * S), py = Math.floor((y - b.y) / b.height * S);
    await page.evaluate(() => { document.getElementById('readout').textContent = 'depth: –'; });
    await page.mouse.move(x - 3, y - 3);
    await page.mouse.move(x, y);
    await page.waitForFunction((at) => document.getElementById('readout').textContent.includes(at) &&
                                       /mm|no surface/.test(document.getElementById('readout').textContent),
                               `(${px}, ${py})`, { timeout: 20000 }).catch(() => {});
    return page.locator('#readout').textContent();
  };

  // 1. The page picks the head phantom and shows a still render. Its first
  // two status answers say "loading" (intercepted), so the progress bar shows.
  let fakeLoading = 2;
  await page.route('**/v1/volumes/head', (route) => {
    if (fakeLoading-- <= 0) return route.continue();
    return route.fulfill({ status: 200, contentType: 'application/json',
                           body: JSON.stringify({ id: 'head', name: 'head', source: 'phantom', status: 'loading',
                                                  progress: 0.4, stage: 'reading' }) });
  });
  await page.goto(server.url + '#size=' + S);
  const bar = await page.waitForFunction(() => !document.getElementById('progress').hidden &&
                                               document.getElementById('progress-text').textContent,
                                         null, { timeout: 30000 }).then((h) => h.jsonValue()).catch(() => '');
  const barWidth = await page.evaluate(() => document.getElementById('progress-bar').style.width);
  check(bar === 'reading 40%' && barWidth === '40%', `a loading volume shows a progress bar (${bar}, ${barWidth})`);
  await settle('s.stillRenders >= 1', 'the first still render');
  let v = await viewer();
  check(v.volume === 'head', 'the viewer picks the head phantom');
  const options = await page.locator('#volume option').allTextContents();
  check(['sphere', 'cone', 'head'].every((n) => options.some((o) => o.startsWith(n))), 'the phantoms are listed');
  const first = await image('initial');
  check(await page.locator('#progress').isHidden(), 'the progress bar goes once the volume is ready');
  check(first.w === S && first.h === S, `the still image decodes to ${S}x${S} (${first.w}x${first.h})`);
  check(covered(first) > 0.1 * S * S, `the still image shows a surface (${covered(first)} pixels)`);
  const histBins = await page.evaluate(() => window.isocastViewer.info.histogram.bins.length);
  check(histBins > 0, 'the iso slider has a histogram behind it');

  // 2. Rotate: drag across the image (interactive frames), release (still).
  const box = await page.locator('#image').boundingBox();
  const cx = box.x + box.width / 2, cy = box.y + box.height / 2;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 8; ++i) {
    await page.mouse.move(cx + 12 * i, cy + 3 * i);
    await page.waitForTimeout(50);
  }
  // Hold still until an interactive frame (half size) arrives, then release.
  await page.waitForFunction(() => window.isocastViewer.interactiveRenders >= 1 &&
                                   document.getElementById('image').complete, null, { timeout: 60000 })
    .catch(() => {});
  const half = await page.evaluate(() => document.getElementById('image').naturalWidth);
  check(half === S / 2, `an interactive frame arrives at half size while dragging (${half} pixels wide)`);
  await page.mouse.up();
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the still render after rotating');
  v = await viewer();
  check(v.interactiveAsked >= 8, `dragging asked for interactive renders (${v.interactiveAsked})`);
  const rotated = await image('rotated');
  check(pixelsDiffering(rotated, first) > 1000, `the rotated image differs (${pixelsDiffering(rotated, first)} pixels)`);

  // 3. Iso-value: from bone (400 HU) to skin (-500 HU): a new render.
  await setInput('.tissue .iso', -500, 'change');
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the still render after the iso change');
  const skin = await image('iso-skin');
  check(coverageDiffering(skin, rotated) > 1000, `the skin covers other pixels than the bone (${coverageDiffering(skin, rotated)})`);
  const depthSkin = await readDepthAt(cx, cy);
  check(/\d+\.\d\d mm/.test(depthSkin), `the depth read-out shows mm (${depthSkin})`);

  // 4. Colour: a re-composite; the same pixels covered, the same depth, redder.
  v = await viewer();
  const renderId = v.renderId;
  const m0 = await metrics(server.url);
  await setInput('.tissue .color', '#ff3020', 'input');
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite after the colour change');
  v = await viewer();
  const red = await image('colour');
  check(pixelsDiffering(red, skin) > 1000, `a new colour changes the image (${pixelsDiffering(red, skin)} pixels)`);
  check(coverageDiffering(red, skin) === 0, 'a new colour covers exactly the same pixels');
  const [r0, g0] = meanColour(skin), [r1, g1] = meanColour(red);
  check(r1 / g1 > 1.5 * (r0 / g0), `the mean colour turns red (r/g ${(r0 / g0).toFixed(2)} -> ${(r1 / g1).toFixed(2)})`);
  check(v.renderId === renderId && v.last.kind === 'composite' && v.last.raysCast === 0,
        `the colour change re-composited render ${renderId} with X-Rays-Cast ${v.last.raysCast}`);
  const depthRed = await readDepthAt(cx, cy);
  check(depthRed === depthSkin, `the depth under the cursor is unchanged (${depthRed})`);

  // 5. Light: azimuth and elevation sliders, a re-composite.
  await page.locator('#head-light').uncheck();
  await setInput('#light-az', 60, 'change');
  await setInput('#light-el', 40, 'change');
  await settle(`s.composites >= ${v.composites + 1} && s.last.kind === 'composite'`, 'the re-composite after moving the light');
  const light = await page.evaluate(() => window.isocastViewer.light);
  check(!light.head && light.az === 60 && light.el === 40, 'the light sliders set a directional light');
  v = await viewer();
  const lit = await image('light');
  check(pixelsDiffering(lit, red) > 1000, `moving the light changes the shading (${pixelsDiffering(lit, red)} pixels)`);
  check(coverageDiffering(lit, red) === 0, 'moving the light covers exactly the same pixels');
  check(v.last.raysCast === 0, `the light change cast no ray (X-Rays-Cast ${v.last.raysCast})`);
  const m1 = await metrics(server.url);
  check(m1.rays_cast_total === m0.rays_cast_total,
        `colour and light re-composites cast no ray (rays_cast_total ${m0.rays_cast_total} -> ${m1.rays_cast_total})`);
  check(m1.renders_total === m0.renders_total, 'no render during colour and light changes');
  check(m1.composites_total >= m0.composites_total + 2,
        `composites counted (${m0.composites_total} -> ${m1.composites_total})`);

  // 6. Tissues: add one (bone under the skin: a render), make the skin see-
  // through (a re-composite of the kept layers, no ray), remove it (a render).
  v = await viewer();
  await page.locator('#add-tissue').click();
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the render with a second tissue');
  v = await viewer();
  const two = await image('two-tissues');
  const meta2 = await page.evaluate(() => fetch(`/v1/renders/${window.isocastViewer.renderId}`).then((r) => r.json()));
  check(meta2.scene && meta2.scene.tissues.length === 2 && meta2.scene.tissues[1].iso === 400,
        'adding a tissue renders bone (400) as a second tissue');
  const mt0 = await metrics(server.url);
  await setInput('.tissue .opacity', 0.3, 'change');
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite with a see-through skin');
  v = await viewer();
  const seeThrough = await image('see-through');
  const mt1 = await metrics(server.url);
  check(pixelsDiffering(seeThrough, two) > 1000 && v.last.raysCast === 0 && mt1.rays_cast_total === mt0.rays_cast_total,
        `a see-through skin shows the bone without casting a ray (${pixelsDiffering(seeThrough, two)} pixels, X-Rays-Cast ${v.last.raysCast})`);
  await setInput('.tissue .opacity', 1, 'change');
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite with an opaque skin');
  v = await viewer();
  await page.locator('.tissue .remove').nth(1).click();
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the render without the second tissue');
  v = await viewer();
  check((await page.locator('.tissue').count()) === 1, 'removing a tissue leaves one');
  const m1b = await metrics(server.url);

  // 7. Cut plane: enable, slide deeper along the view axis, flat face. Re-
  // composites; rays only where the kept layers run out, as X-Rays-Cast says.
  let raysReported = 0;
  const cutRenderId = v.renderId;
  const uncut = await image('before-cut');
  await page.locator('#cut-on').check();
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite after enabling the cut');
  v = await viewer();
  raysReported += v.last.raysCast;
  const cut = await image('cut-mpr');
  check(pixelsDiffering(cut, uncut) > 1000, `the cut plane changes the image (${pixelsDiffering(cut, uncut)} pixels)`);
  await setInput('#cut-offset', 0.3, 'change');
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite after moving the cut');
  v = await viewer();
  raysReported += v.last.raysCast;
  const deeper = await image('cut-deeper');
  check(pixelsDiffering(deeper, cut) > 100, `moving the cut plane changes the image (${pixelsDiffering(deeper, cut)} pixels)`);
  await page.locator('#cut-face').selectOption('flat');
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite with a flat cut face');
  v = await viewer();
  raysReported += v.last.raysCast;
  const flat = await image('cut-flat');
  check(pixelsDiffering(flat, deeper) > 100, `a flat cut face differs from the grey-value face (${pixelsDiffering(flat, deeper)} pixels)`);
  const m2 = await metrics(server.url);
  check(m2.renders_total === m1b.renders_total && v.renderId === cutRenderId, 'the cut plane moved without a new render');
  check(m2.rays_cast_total - m1b.rays_cast_total === raysReported,
        `rays_cast_total grew by the re-cast rays reported in X-Rays-Cast (${m2.rays_cast_total - m1b.rays_cast_total} = ${raysReported})`);
  check(raysReported < 3 * S * S, `the cuts re-cast fewer rays than three fresh renders (${raysReported})`);
  await page.locator('#cut-on').uncheck();
  await settle(`s.composites >= ${v.composites + 1}`, 'the re-composite without the cut');

  // 8. MIP and MPR through /v1/projections.
  v = await viewer();
  await page.locator('#modes button[data-mode="mip"]').click();
  await settle(`s.projections >= ${v.projections + 1}`, 'the MIP');
  const mip = await image('mip');
  check(mip.w === S && mip.h === S && bright(mip) > 0.1 * S * S, 'a MIP image arrives');
  check(pixelsDiffering(mip, lit) > 1000, 'the MIP differs from the iso-surface view');
  v = await viewer();
  await page.locator('#modes button[data-mode="mpr"]').click();
  await settle(`s.projections >= ${v.projections + 1}`, 'the axial MPR');
  const axial = await image('mpr-axial');
  check(axial.w === S && bright(axial) > 0.1 * S * S && pixelsDiffering(axial, mip) > 1000, 'an axial MPR arrives and differs from the MIP');
  v = await viewer();
  await setInput('#slice', 0.5, 'change');
  await settle(`s.projections >= ${v.projections + 1}`, 'the MPR of another slice');
  const slice = await image('mpr-slice');
  check(pixelsDiffering(slice, axial) > 100, `another slice gives another image (${pixelsDiffering(slice, axial)} pixels)`);
  v = await viewer();
  await page.locator('#plane').selectOption('coronal');
  await settle(`s.projections >= ${v.projections + 1}`, 'the coronal MPR');
  const coronal = await image('mpr-coronal');
  check(pixelsDiffering(coronal, slice) > 1000, 'the coronal plane differs from the axial one');
  v = await viewer();
  await page.locator('#modes button[data-mode="cvp"]').click();
  await settle(`s.projections >= ${v.projections + 1}`, 'the CVP');
  const cvp = await image('cvp');
  check(cvp.w === S && bright(cvp) > 0 && pixelsDiffering(cvp, coronal) > 1000, 'a CVP image arrives');
  await page.locator('#modes button[data-mode="3d"]').click();
  await settle('s.mode === "3d" && s.last.kind === "render"', 'back to the 3D view');

  // 8. Endoscopy in the colon phantom: double-click the lumen's wall seen
  // from the front; the endoscope goes inside (perspective, fov 120, light
  // at the eye), where every ray hits the closed tube's wall; fly with W,
  // widen to 170 degrees.
  check(options.some((o) => o.startsWith('colon')), 'the colon phantom is listed');
  v = await viewer();
  await page.locator('#volume').selectOption('colon');
  await settle(`s.info && s.info.id === 'colon' && s.stillRenders >= ${v.still + 1}`, 'the colon phantom');
  const outside = await image('colon');
  check(covered(outside) > 0, 'the colon phantom shows its lumen');
  // Leg A (world x = -40, z from -60 up) on the image: right = +L, up = +S.
  const colon = await page.evaluate(() => {
    const s = window.isocastViewer, c = s.renderedCamera;
    return { height: c.height_mm, centre: c.look_at };
  });
  const legU = 0.5 + (-40 - colon.centre[0]) / colon.height;  // fraction of the image width
  const legV = 0.5 - (-20 - colon.centre[2]) / colon.height;
  const ibox = await page.locator('#image').boundingBox();
  v = await viewer();
  await page.mouse.dblclick(ibox.x + legU * ibox.width, ibox.y + legV * ibox.height);
  await settle(`s.endo.on && s.stillRenders >= ${v.still + 1} && s.last.kind === 'render'`, 'the endoscopic render');
  v = await viewer();
  const endo = await image('endoscopy');
  const meta = await page.evaluate(() => fetch(`/v1/renders/${window.isocastViewer.renderId}`).then((r) => r.json()));
  const cam = meta.scene ? meta.scene.camera : {};
  const p = cam.position || [NaN, NaN, NaN];
  check(cam.projection === 'perspective' && cam.fov_deg === 120, `the endoscope is a perspective camera (fov ${cam.fov_deg})`);
  check(Math.hypot(p[0] + 40, p[1]) < 16.5 && p[2] > -60 && p[2] < 20,
        `the endoscope is inside leg A of the lumen (${p.map((x) => x.toFixed(1)).join(', ')})`);
  check(meta.scene && meta.scene.light && meta.scene.light.type === 'point_at_eye', 'the endoscope carries a point light at the eye');
  check(covered(endo) === S * S, `inside the closed tube every ray hits the wall (${covered(endo)} of ${S * S})`);
  await page.locator('#image').focus();
  for (let i = 0; i < 3; ++i) await page.keyboard.press('w');
  await page.keyboard.press('e');
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the render after flying');
  v = await viewer();
  const flown = await image('endoscopy-flown');
  check(pixelsDiffering(flown, endo) > 1000, `flying forward and turning changes the view (${pixelsDiffering(flown, endo)} pixels)`);
  await setInput('#fov', 170, 'input');
  await settle(`s.stillRenders >= ${v.still + 1}`, 'the 170 degree render');
  const wide = await image('endoscopy-170');
  const meta170 = await page.evaluate(() => fetch(`/v1/renders/${window.isocastViewer.renderId}`).then((r) => r.json()));
  check(meta170.scene && meta170.scene.camera.fov_deg === 170, 'the field of view slider reaches 170 degrees');
  check(covered(wide) === S * S && pixelsDiffering(wide, flown) > 1000, 'the 170 degree view is covered and wider');

  v = await viewer();
  check(v.errors.length === 0, 'the viewer reported no error ' + JSON.stringify(v.errors));
  check(consoleErrors.length === 0, 'no console errors ' + JSON.stringify(consoleErrors));
  check(failedRequests.length === 0, 'no failed requests ' + JSON.stringify(failedRequests));
  await page.screenshot({ path: path.join(artefacts, 'page.png') });

  // 9a. The kept render is unknown to the server that answers (another node
  // behind a balancer after a failover, or evicted): a re-composite answers
  // 404 "render_unknown" and the viewer renders the same scene again, with
  // the new look, showing no error.
  v = await viewer();
  const lost = 'fedcba9876543210';
  await page.evaluate((id) => { window.isocastViewer.renderId = id; }, lost);
  await setInput('.tissue .color', '#20d040', 'input');
  await settle(`s.stillRenders >= ${v.still + 1} && s.renderId !== '${lost}'`, 'the render after render_unknown');
  const after = await viewer();
  const unknownAnswers = failedRequests.filter((f) => f.includes(`/renders/${lost}/composite`) && f.endsWith(': 404'));
  check(unknownAnswers.length === 1 && failedRequests.length === 1,
        `the re-composite of an unknown render answered 404 once (${JSON.stringify(failedRequests)})`);
  failedRequests.length = 0;
  check(after.errors.length === 0 && await page.locator('#error').isHidden(),
        'render_unknown shows no error ' + JSON.stringify(after.errors));
  const again = await page.evaluate(() => fetch(`/v1/renders/${window.isocastViewer.renderId}`).then((r) => r.json()));
  const rerenders = await page.evaluate(() => window.isocastViewer.rerenders);
  check(rerenders === 1 && after.last.kind === 'render' && again.scene &&
        JSON.stringify(again.scene.camera) === JSON.stringify(meta170.scene.camera) &&
        again.scene.tissues[0].color.map((c) => Math.round(c * 255)).join() === '32,208,64',
        `the same scene rendered again with the new colour (render ${after.renderId}, ${rerenders} re-render)`);

  // 9. A refused request shows the server's message in the page.
  await page.evaluate(() => window.isocastViewer.chooseVolume('no-such-volume'));
  const error = await page.locator('#error').textContent();
  check(/no-such-volume/.test(error) && /404/.test(error), `a refused request shows its error (${error})`);
} catch (e) {
  check(false, 'browser session: ' + e.message);
} finally {
  if (context) await context.close().catch(() => {});
  server.proc.kill('SIGTERM');
  fs.rmSync(userDir, { recursive: true, force: true });
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 && passed > 0 ? 0 : 1);
