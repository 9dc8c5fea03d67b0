// Real-browser test of the isocast viewer: `isocast serve` on loopback (any
// free port), headless Debian chromium driven by playwright-core.
//   node viewer_test.mjs ISOCAST_EXE ARTEFACT_DIR [REAL_DATA_DIR]
// Loads the page, lets it pick the head phantom, rotates, changes the
// iso-value, recolours, moves the light and a cut plane, flies the
// endoscope, switches to MIP and MPR. Every image is decoded in the page
// (canvas) and compared pixel by pixel: a rotation changes the image, a
// colour or light change keeps the covered pixels and the depth (only the
// shading changes), re-composites cast no ray (/v1/metrics and
// X-Rays-Cast). The depth read-out shows mm; the page logs no error and no
// request fails. Screenshots go to ARTEFACT_DIR.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { CHROMIUM, launch, playwrightChromium, report, startServer as serve } from './harness.mjs';

// The viewer renders S x S (#size=S): small enough for the ASan build.
const S = 256;
const [exe, artefacts, realArg] = process.argv.slice(2);
// The real scans (../shared/data/real; $ISOCAST_REAL_DATA wins, as for the C++ tests).
const real = process.env.ISOCAST_REAL_DATA || realArg || '';
const { check, die, counts } = report('browser test');

if (!exe || !artefacts) die('usage: node viewer_test.mjs ISOCAST_EXE ARTEFACT_DIR');
if (!fs.existsSync(CHROMIUM)) die(`${CHROMIUM} not found: install Debian's chromium (scripts/setup.sh)`);
if (!fs.existsSync(exe)) die(`${exe} not found: build the isocast target first`);
const chromium = await playwrightChromium(die);
fs.rmSync(artefacts, { recursive: true, force: true });  // this run's screenshots only
fs.mkdirSync(artefacts, { recursive: true });

// The service's data folder, in a temporary folder, copied from the real
// scans (the service refuses symlinks leading out of its data folder; the
// real data is never written): study/ holds the Philips CT (SeriesNumber
// 201, 54 gantry-tilted slices) and the GE CT (2, irregular spacing: a
// problem), sag/ the Siemens sagittal MR (one Enhanced file), cthead/ the
// CT head's raw slices with an NRRD header listing them (axial, 1 x 1 x 2 mm).
const dataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-viewer-data-'));
const haveReal = real !== '' && fs.existsSync(path.join(real, 'dcm_qa_ct/In/Philips/S21610/S2010/I10'));
if (haveReal) {
  const copyDir = (from, to, keep) => {
    fs.mkdirSync(to, { recursive: true });
    for (const f of fs.readdirSync(from)) if (keep(f)) fs.copyFileSync(path.join(from, f), path.join(to, f));
  };
  copyDir(path.join(real, 'dcm_qa_ct/In/Philips/S21610/S2010'), path.join(dataDir, 'study/philips'), (f) => /^I\d+$/.test(f));
  copyDir(path.join(real, 'dcm_qa_ct/In/GE'), path.join(dataDir, 'study/ge'), (f) => f.endsWith('.dcm'));
  copyDir(path.join(real, 'dcm_qa_sag/In/XA30/enhanced/5_Product_EPI_Sag_Ascending'), path.join(dataDir, 'sag'), (f) => f === '0063.dcm');
  copyDir(path.join(real, 'cthead-unc/CThead'), path.join(dataDir, 'cthead'), (f) => /^CThead\.\d+$/.test(f));
  const list = Array.from({ length: 113 }, (_, i) => `CThead.${i + 1}`).join('\n');
  // Slice 1 is the vertex, row 0 anterior (SOURCE.md): k runs inferior, j posterior.
  fs.writeFileSync(path.join(dataDir, 'cthead/cthead.nhdr'),
                   'NRRD0004\ntype: uint16\ndimension: 3\nsizes: 256 256 113\nendian: big\nencoding: raw\n' +
                   'space: left-posterior-superior\nspace directions: (1,0,0) (0,1,0) (0,0,-2)\nspace origin: (0,0,0)\n' +
                   'data file: LIST\n' + list + '\n');
} else {
  console.log('skip: no real data (' + (real || 'no REAL_DATA_DIR') + '): the study browser, window, orientation, MPR and measurement checks');
}

// Starts the server and resolves with the viewer's URL from its first line.
const startServer = () => serve(exe, ['--data', dataDir]);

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
  context = await launch(chromium, userDir, { width: 1000, height: 760 });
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
             [...document.querySelectorAll('#image, .cell-image')].every((i) => i.complete);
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
    return decoded(null);
  };
  // RGBA of the shown image (png64 null) or of a PNG given in base64, decoded by the browser.
  const decoded = async (png64) => {
    const { w, h, b64 } = await page.evaluate(async (src) => {
      let img = document.getElementById('image');
      if (src) img = await createImageBitmap(await (await fetch('data:image/png;base64,' + src)).blob());
      else await img.decode();
      const c = document.createElement('canvas');
      c.width = img.naturalWidth || img.width; c.height = img.naturalHeight || img.height;
      const ctx = c.getContext('2d');
      ctx.drawImage(img, 0, 0);
      const d = ctx.getImageData(0, 0, c.width, c.height).data;
      let s = '';
      for (let i = 0; i < d.length; i += 0x8000) s += String.fromCharCode.apply(null, d.subarray(i, i + 0x8000));
      return { w: c.width, h: c.height, b64: btoa(s) };
    }, png64);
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
  // Hold still until an interactive frame (half size) arrives and is
  // decoded, then release. (complete alone is also true for an image not yet
  // decoded into its element, naturalWidth 0: seen once under load.)
  await page.waitForFunction(() => window.isocastViewer.interactiveRenders >= 1 &&
                                   document.getElementById('image').complete &&
                                   document.getElementById('image').naturalWidth > 0, null, { timeout: 60000 })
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
  await setInput('#slice', 80, 'change');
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
  failedRequests.length = 0;

  // ---------------------------------------------------------------------------
  // Real studies (issue 16), on the copies in the data folder.
  const sent = () => page.evaluate(() => JSON.parse(JSON.stringify(window.isocastViewer.sent)));
  const near = (a, b, eps) => a.length === b.length && a.every((x, i) => Math.abs(x - b[i]) <= eps);
  const sub = (a, b) => a.map((x, i) => x - b[i]);
  const dot3 = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross3 = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const labels = () => page.evaluate(() => Object.fromEntries(['top', 'bottom', 'left', 'right'].map(
    (s) => [s, document.getElementById('label-' + s).textContent])));
  const lastRequestOf = (pred) => page.waitForRequest(pred, { timeout: 20000 });
  // An element's screenshot decoded in the page (RGBA).
  const shotPixels = (buf) => decoded(buf.toString('base64'));

  // Page coordinates of image pixel (u, v) (continuous, 0..S).
  const pageAt = async (u, v) => {
    const b = await page.locator('#image').boundingBox();
    return [b.x + u / S * b.width, b.y + v / S * b.height];
  };
  // The image position of LPS point x in the plane of a sent MPR body.
  const imageOf = (body, x) => {
    const p = body.plane, right = cross3(p.normal, p.up);
    const d = sub(x, p.point);
    return [body.width / 2 + dot3(d, right) / p.pixel_mm, body.height / 2 - dot3(d, p.up) / p.pixel_mm];
  };
  const drag = async (from, to, { button = 'left', steps = 6 } = {}) => {
    await page.mouse.move(...from);
    await page.mouse.down({ button });
    for (let i = 1; i <= steps; ++i) {
      await page.mouse.move(from[0] + (to[0] - from[0]) * i / steps, from[1] + (to[1] - from[1]) * i / steps);
      await page.waitForTimeout(30);
    }
    await page.mouse.up({ button });
  };

  if (haveReal) {
    // 10. Open a study: the data folder's folders, then study/'s two series
    // with their number, description, modality, dims, files and problems.
    await page.locator('#open-study').click();
    await page.waitForFunction(() => window.isocastViewer.browser.listings >= 1, null, { timeout: 20000 });
    const folders = await page.locator('#browser-folders .folder').allTextContents();
    check(['cthead', 'sag', 'study'].every((f) => folders.some((t) => t.endsWith(' ' + f))),
          `the browser lists the data folder's folders (${folders.join(', ')})`);
    await page.locator('#browser-folders .folder', { hasText: 'study' }).click();
    await page.waitForFunction(() => window.isocastViewer.browser.path === 'study' &&
                                     document.querySelectorAll('#browser-series tr').length > 0, null, { timeout: 20000 });
    const rows = await page.evaluate(() => [...document.querySelectorAll('#browser-series tr')].map(
      (tr) => ({ problem: tr.classList.contains('problem'), cells: [...tr.cells].map((c) => c.textContent) })));
    check(rows.length === 2 && rows[0].cells[0] === '2' && rows[0].problem && /non-uniform slice spacing/.test(rows[0].cells[5]) &&
          rows[0].cells[3] === '512×512×28',
          `series 2 (GE) is listed with its problem (${JSON.stringify(rows[0] && rows[0].cells.slice(0, 5))})`);
    check(rows.length === 2 && JSON.stringify(rows[1].cells.slice(0, 5)) === JSON.stringify(['201', 'STEREOTAXIS', 'CT', '512×512×54', '54']) &&
          !rows[1].problem && /gantry tilt/.test(rows[1].cells[5]),
          `series 201 (Philips) is listed: number, description, modality, dims, files, warning (${JSON.stringify(rows[1] && rows[1].cells)})`);
    // The problem series: its load is refused, the service's message shown.
    let v10 = await viewer();
    await page.locator('#browser-series tr').nth(0).locator('.open').click();
    await page.waitForFunction((n) => window.isocastViewer.errors.length > n, v10.errors.length, { timeout: 20000 });
    const refused = await page.locator('#error').textContent();
    check(/non-uniform slice spacing/.test(refused) && /allow_nonuniform/.test(refused),
          `opening the problem series shows the service's reason (${refused.slice(0, 90)}…)`);
    // Series 201 opens with the load's progress; the POST names the series.
    const listing = await page.evaluate(() => fetch('/v1/series?path=study').then((r) => r.json()));
    const philipsUid = listing.series.find((x) => x.number === 201).uid;
    await page.locator('#open-study').click();
    await page.waitForFunction(() => document.querySelectorAll('#browser-series tr').length === 2, null, { timeout: 20000 });
    v10 = await viewer();
    const progressSeen = page.waitForFunction(() => !document.getElementById('progress').hidden, null,
                                              { timeout: 15000, polling: 20 }).then(() => true).catch(() => false);
    const post = lastRequestOf((r) => r.method() === 'POST' && r.url().endsWith('/v1/volumes'));
    await page.locator('#browser-series tr').nth(1).locator('.open').click();
    const postBody = (await post).postDataJSON();
    check(postBody.path === 'study' && postBody.series === philipsUid, `the open asks for series 201 by UID (${JSON.stringify(postBody)})`);
    check(await progressSeen, 'the load shows its progress');
    await settle(`s.info && s.info.description === 'STEREOTAXIS' && s.stillRenders >= ${v10.still + 1}`, 'the Philips CT in 3D');
    check(await page.locator('#error').isHidden(), 'the error goes once a volume opens');
    const philips = await page.evaluate(() => window.isocastViewer.volume);
    await image('philips-3d');
    const recentLabels = await page.evaluate(() => { document.getElementById('open-study').click(); return [...document.querySelectorAll('#recent .recent')].map((b) => b.textContent); });
    check(recentLabels[0] === '201 STEREOTAXIS (CT)', `the recent volumes list it first (${JSON.stringify(recentLabels)})`);
    // A refused listing: the service's message and the field it names.
    await setInput('#browser-path', '../outside', 'change');
    await page.waitForFunction(() => /outside/.test(document.getElementById('error').textContent), null, { timeout: 10000 });
    const pathError = await page.locator('#error').textContent();
    check(/path: leads outside the data folder/.test(pathError) && /field: path/.test(pathError) && /403/.test(pathError),
          `a refused folder shows the message and its field (${pathError})`);
    failedRequests.splice(0, failedRequests.length, ...failedRequests.filter((f) => !/series\?path=\.\.%2Foutside: 403/.test(f)));
    // The PACS part: the service's QIDO-RS answers (faked here: the test
    // runs no DICOMweb source), the query keys sent, a study's series, and
    // the WADO-RS load asked for, refused by this service (no --dicomweb)
    // with its message and field.
    const qido = [];
    const qidoUrl = (u) => u.pathname.startsWith('/v1/studies');
    await page.route(qidoUrl, (route) => {
      const u = new URL(route.request().url());
      qido.push(u.pathname + u.search);
      if (u.pathname === '/v1/studies')
        return route.fulfill({ status: 200, contentType: 'application/json', body: JSON.stringify({ studies: [
          { study: '1.2.840.99.1', patient_id: 'P42', patient_name: 'DOE^JANE', date: '20150206', description: 'HEAD',
            accession: 'A1', modalities: ['CT'], series: 2 }] }) });
      return route.fulfill({ status: 200, contentType: 'application/json', body: JSON.stringify({ study: '1.2.840.99.1', series: [
        { uid: '1.2.840.99.1.1', number: 1, modality: 'CT', description: 'SCOUT', instances: 2 },
        { uid: '1.2.840.99.1.2', number: 201, modality: 'CT', description: 'STEREOTAXIS', instances: 54 }] }) });
    });
    await setInput('#pacs-patient', 'P42', 'input');
    await page.locator('#pacs-search').click();
    await page.locator('#pacs-studies tr.study .series').click();
    await page.waitForFunction(() => document.querySelectorAll('#pacs-studies tr.pacs-series').length === 2, null, { timeout: 10000 })
      .catch(() => { throw new Error(`the PACS series never showed (${JSON.stringify(qido)})`); });
    const pacsRows = await page.evaluate(() => [...document.querySelectorAll('#pacs-studies tr')].map((tr) => tr.textContent));
    check(qido[0] === '/v1/studies?PatientID=P42' && qido[1] === '/v1/studies/1.2.840.99.1/series' &&
          /DOE\^JANE.*P42.*20150206.*HEAD.*CT.*2 series/.test(pacsRows[0]) && /201.*STEREOTAXIS.*54 images/.test(pacsRows[2]),
          `the PACS studies and a study's series are listed (${JSON.stringify(qido)})`);
    const wado = lastRequestOf((r) => r.method() === 'POST' && r.url().endsWith('/v1/volumes'));
    v10 = await viewer();
    await page.locator('#pacs-studies tr.pacs-series .open').nth(1).click();
    const wadoBody = (await wado).postDataJSON();
    await page.waitForFunction((n) => window.isocastViewer.errors.length > n, v10.errors.length, { timeout: 10000 });
    const wadoError = await page.locator('#error').textContent();
    check(JSON.stringify(wadoBody) === JSON.stringify({ dicomweb: { study: '1.2.840.99.1', series: '1.2.840.99.1.2' } }) &&
          /field: dicomweb/.test(wadoError) && /403/.test(wadoError),
          `opening a PACS series asks for its WADO-RS load; the refusal names its field (${wadoError})`);
    failedRequests.splice(0, failedRequests.length, ...failedRequests.filter((f) => !/POST .*\/v1\/volumes: 403/.test(f)));
    await page.unroute(qidoUrl);
    await page.locator('#browser-close').click();

    // 11. Window/level in MPR: the series' DICOM default, a preset, a right
    // drag and a Ctrl + left drag (width by x, level by y, range/1024 a pixel).
    let v11 = await viewer();
    await page.locator('#modes button[data-mode="mpr"]').click();
    await settle(`s.projections >= ${v11.projections + 1} && s.mode === 'mpr'`, 'the Philips MPR');
    let b11 = (await sent()).body;
    check(b11.window.center === 40 && b11.window.width === 80 && await page.locator('#wl-preset').inputValue() === 'dicom',
          `MPR starts at the series' DICOM window (${JSON.stringify(b11.window)})`);
    const brain = await image('philips-mpr-dicom-window');
    v11 = await viewer();
    await page.locator('#wl-preset').selectOption('bone');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the bone window');
    b11 = (await sent()).body;
    const bone = await image('philips-mpr-bone');
    check(b11.window.center === 480 && b11.window.width === 2500 && pixelsDiffering(bone, brain) > 1000,
          `the bone preset sends W 2500 L 480 and changes the image (${pixelsDiffering(bone, brain)} pixels)`);
    const hist = await page.evaluate(() => window.isocastViewer.info.histogram);
    const perPixel = (hist.max - hist.min) / 1024;
    const box11 = await page.locator('#image').boundingBox();
    const c11 = [box11.x + box11.width / 2, box11.y + box11.height / 2];
    let asked = 0;
    const countInteractive = (r) => { if (r.url().endsWith('/projections') && /"interactive"/.test(r.postData() || '')) asked++; };
    page.on('request', countInteractive);
    v11 = await viewer();
    await drag(c11, [c11[0] + 60, c11[1] + 30], { button: 'right' });
    await settle(`s.projections >= ${v11.projections + 1} && s.last.quality === 'still'`, 'the window after a right drag');
    page.off('request', countInteractive);
    b11 = (await sent()).body;
    const dragged = await image('philips-mpr-wl-drag');
    check(Math.abs(b11.window.width - (2500 + 60 * perPixel)) < 1e-6 && Math.abs(b11.window.center - (480 + 30 * perPixel)) < 1e-6,
          `a right drag of (60, 30) px sends W ${b11.window.width.toFixed(2)} L ${b11.window.center.toFixed(2)} ` +
          `(want ${(2500 + 60 * perPixel).toFixed(2)}, ${(480 + 30 * perPixel).toFixed(2)})`);
    check(asked >= 2 && pixelsDiffering(dragged, bone) > 1000, `the drag sent interactive frames (${asked}) and changed the image`);
    const wlText = await page.locator('#wl-info').textContent();
    check(wlText === `W ${b11.window.width.toFixed(0)} L ${b11.window.center.toFixed(0)}`, `the current W/L is shown (${wlText})`);
    v11 = await viewer();
    await page.keyboard.down('Control');
    await drag(c11, [c11[0] - 40, c11[1]]);
    await page.keyboard.up('Control');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the window after a Ctrl drag');
    const b11c = (await sent()).body;
    check(Math.abs(b11c.window.width - (b11.window.width - 40 * perPixel)) < 1e-6 && b11c.window.center === b11.window.center,
          `Ctrl + left drag narrows the window (W ${b11c.window.width.toFixed(2)})`);
    // The image alone (labels and scale bar hidden for the comparison).
    const overlays = (on) => page.evaluate((v) => { for (const id of ['labels', 'overlay']) document.getElementById(id).style.visibility = v; },
                                            on ? '' : 'hidden');
    await overlays(false);
    const plain = await shotPixels(await page.locator('#image').screenshot());
    await page.locator('#invert').check();
    const inverted = await shotPixels(await page.locator('#image').screenshot());
    await overlays(true);
    let inv = 0;
    for (let i = 0; i < plain.data.length; i += 4) if (Math.abs(plain.data[i] + inverted.data[i] - 255) <= 2) ++inv;
    check(inv > 0.98 * plain.w * plain.h, `invert shows 255 - grey (${inv} of ${plain.w * plain.h} pixels)`);
    await page.locator('#invert').uncheck();

    // 12. Orientation from the affine: the tilted Philips axial (IOP 1,0,0,
    // 0,0.9483,-0.3173: rows run anterior and a little superior), its
    // sagittal, and the scale bar.
    let l12 = await labels();
    b11 = (await sent()).body;
    check(l12.top === 'AS' && l12.bottom === 'PI' && l12.left === 'R' && l12.right === 'L',
          `the tilted axial is labelled from its affine (${JSON.stringify(l12)})`);
    check(near(b11.plane.up, [0, -0.9483, 0.3173], 2e-3) && near(b11.plane.normal, [0, 0.3173, 0.9483], 2e-3),
          `the axial plane is the acquired (tilted) slice (normal ${b11.plane.normal.map((x) => x.toFixed(4))})`);
    const bar = await page.evaluate(() => window.isocastViewer.scaleBar);
    check(Math.abs(bar.px * b11.plane.pixel_mm - bar.mm) < 1e-9 && bar.mm <= 0.25 * S * b11.plane.pixel_mm &&
          /^[125]0*$/.test(String(bar.mm)), `the scale bar is ${bar.mm} mm over ${bar.px.toFixed(1)} pixels of ${b11.plane.pixel_mm.toFixed(3)} mm`);
    v11 = await viewer();
    await page.locator('#plane').selectOption('sagittal');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the Philips sagittal');
    l12 = await labels();
    let g12 = await page.evaluate(() => window.isocastViewer.mprGeometry().plane);
    check(l12.top === 'S' && l12.bottom === 'I' && l12.left === 'A' && l12.right === 'P' && g12.count === 512,
          `the sagittal is labelled S, I, A, P and has 512 slices (${JSON.stringify(l12)}, ${g12.count})`);
    await image('philips-sagittal');
    v11 = await viewer();
    await page.locator('#plane').selectOption('axial');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the Philips axial again');

    // 13. MPR navigation: one wheel notch is one slice (2.5 mm stacking at
    // 18.5 deg: 2.371 mm along the normal), Page Down/Up, pan, zoom.
    const s0 = (await sent()).body;
    const g0 = await page.evaluate(() => window.isocastViewer.mprGeometry().plane);
    const a0 = await image('philips-axial');
    await page.mouse.move(c11[0], c11[1]);
    v11 = await viewer();
    await page.mouse.wheel(0, 100);
    await settle(`s.projections >= ${v11.projections + 1} && s.last.quality === 'still'`, 'the next slice');
    const s1 = (await sent()).body;
    const moved = dot3(sub(s1.plane.point, s0.plane.point), s0.plane.normal);
    const want = 2.5 * Math.cos(18.5 * Math.PI / 180);
    check(Math.abs(moved - want) < 2e-3 && near(sub(s1.plane.point, s0.plane.point), s0.plane.normal.map((x) => x * moved), 1e-6),
          `one wheel notch moves one slice: ${moved.toFixed(4)} mm along the normal (want ${want.toFixed(4)})`);
    const sliceInfo = await page.locator('#slice-info').textContent();
    check(sliceInfo.includes(`${g0.index + 2}/54`), `the slice number is shown (${sliceInfo})`);
    const a1 = await image('philips-axial-next');
    check(pixelsDiffering(a1, a0) > 100, `the next slice is another image (${pixelsDiffering(a1, a0)} pixels)`);
    v11 = await viewer();
    await page.keyboard.press('PageDown');
    await page.keyboard.press('PageDown');
    await page.keyboard.press('PageUp');
    await settle(`s.projections >= ${v11.projections + 1}`, 'Page Down, Down, Up');
    const gp = await page.evaluate(() => window.isocastViewer.mprGeometry().plane);
    check(gp.index === g0.index + 2, `Page Down twice and Up once: slice ${gp.index + 1} (from ${g0.index + 2})`);
    const s2 = (await sent()).body;
    v11 = await viewer();
    await drag(c11, [c11[0] + 40, c11[1]], { button: 'middle' });
    await settle(`s.projections >= ${v11.projections + 1} && s.last.quality === 'still'`, 'the pan');
    const s3 = (await sent()).body;
    const right0 = cross3(s2.plane.normal, s2.plane.up);
    const perCss = S / box11.width;
    check(Math.abs(dot3(sub(s3.plane.point, s2.plane.point), right0) + 40 * perCss * s2.plane.pixel_mm) < 1e-6,
          `a middle drag of 40 px pans ${dot3(sub(s3.plane.point, s2.plane.point), right0).toFixed(2)} mm`);
    v11 = await viewer();
    await page.keyboard.down('Shift');
    await page.mouse.wheel(0, -100);
    await page.keyboard.up('Shift');
    await settle(`s.projections >= ${v11.projections + 1} && s.last.quality === 'still'`, 'the zoom');
    const s4 = (await sent()).body;
    check(Math.abs(s4.plane.pixel_mm * Math.exp(0.2) - s3.plane.pixel_mm) < 1e-9, `Shift + wheel zooms (pixel ${s3.plane.pixel_mm.toFixed(4)} -> ${s4.plane.pixel_mm.toFixed(4)} mm)`);

    // 14. Measurement: a length between two points 100 mm apart in the
    // plane, within one pixel; the value probe at a pixel as the service holds it.
    const pA = s4.plane.point.map((x, i) => x - 50 * right0[i]), pB = s4.plane.point.map((x, i) => x + 50 * right0[i]);
    await drag(await pageAt(...imageOf(s4, pA)), await pageAt(...imageOf(s4, pB)), { steps: 8 });
    const length = await page.locator('#measure-text').textContent();
    const mm = Number((length.match(/([\d.]+) mm/) || [])[1]);
    check(Math.abs(mm - 100) <= s4.plane.pixel_mm, `a 100 mm length measures ${mm} mm (one pixel: ${s4.plane.pixel_mm.toFixed(3)} mm)`);
    await image('philips-length');
    await page.screenshot({ path: path.join(artefacts, `${String(++shots).padStart(2, '0')}-philips-length-page.png`) });
    const px = [Math.floor(S / 2) + 10, Math.floor(S / 2) - 20];
    await page.evaluate(() => { document.getElementById('readout').textContent = 'value: –'; });
    await page.mouse.move(...await pageAt(px[0] + 0.5, px[1] + 0.5));
    await page.waitForFunction((at) => document.getElementById('readout').textContent.startsWith(`value at (${at})`),
                               px.join(', '), { timeout: 10000 }).catch(() => {});
    const probe = await page.locator('#readout').textContent();
    const right4 = cross3(s4.plane.normal, s4.plane.up);
    const at = s4.plane.point.map((x, i) => x + (px[0] + 0.5 - S / 2) * s4.plane.pixel_mm * right4[i] -
                                         (px[1] + 0.5 - S / 2) * s4.plane.pixel_mm * s4.plane.up[i]);
    const truth = await page.evaluate(([id, p]) => fetch(`/v1/volumes/${id}/value?x=${p[0]}&y=${p[1]}&z=${p[2]}`).then((r) => r.json()), [philips, at]);
    const shownValue = Number((probe.match(/: (-?[\d.]+) HU/) || [])[1]);
    const shownPoint = (probe.match(/LPS \(([^)]+)\)/) || ['', ''])[1].split(', ').map(Number);
    check(truth.value !== null && shownValue === Number(truth.value.toFixed(1)) && near(shownPoint, at, 0.051),
          `the probe shows the HU at the pixel's LPS point (${probe}; service: ${truth.value} at voxel ${truth.index})`);
    check(truth.value >= -1024 && truth.value <= 3071, `the probed CT value is in the HU range (${truth.value})`);

    // Linked crosshair: a click places it; the sagittal then shows the slice
    // through that point (within half its step) with the crosshair on it.
    const cpx = [S / 2 + 30.5, S / 2 - 10.5];
    await page.mouse.click(...await pageAt(...cpx));
    const cross = await page.evaluate(() => window.isocastViewer.cross);
    const cross0 = s4.plane.point.map((x, i) => x + (cpx[0] - S / 2) * s4.plane.pixel_mm * right4[i] - (cpx[1] - S / 2) * s4.plane.pixel_mm * s4.plane.up[i]);
    check(cross && near(cross, cross0, 1e-6), `a click puts the crosshair at its LPS point (${cross && cross.map((x) => x.toFixed(1))})`);
    let v14 = await viewer();
    await page.keyboard.press('s');
    await settle(`s.projections >= ${v14.projections + 1} && s.mpr.plane === 'sagittal'`, 'the sagittal through the crosshair');
    const sag = (await sent()).body;
    const sagStep = await page.evaluate(() => window.isocastViewer.mprGeometry().plane.step);
    const off = dot3(sub(cross, sag.plane.point), sag.plane.normal);
    const crossAt = await page.evaluate(() => window.isocastViewer.crossAt);
    check(Math.abs(off) <= sagStep / 2 + 1e-6 && crossAt && near(crossAt, imageOf(sag, cross), 1e-6),
          `the sagittal slice passes ${off.toFixed(3)} mm from the point (step ${sagStep.toFixed(3)} mm), the crosshair at (${crossAt && crossAt.map((x) => x.toFixed(1))})`);
    const cyan = await page.evaluate((u) => {
      const c = document.getElementById('overlay');
      const k = c.width / window.isocastViewer.mprGeometry().size;
      const d = c.getContext('2d').getImageData(Math.floor(u * k), Math.floor(c.height * 0.3), 1, 1).data;
      return d[0] < 80 && d[1] > 200 && d[2] > 200;
    }, crossAt ? crossAt[0] : 0);
    check(cyan, 'the crosshair is drawn on the overlay');
    await image('philips-sagittal-crosshair');
    v14 = await viewer();
    await page.keyboard.press('a');
    await settle(`s.projections >= ${v14.projections + 1} && s.mpr.plane === 'axial'`, 'back to the axial through the crosshair');

    // 15. Labels of other acquisitions: the sagittal MR (63 slices along x)
    // and the CT head from its NRRD header (axial, 113 slices).
    for (const [folder, item, plane, want3, count] of [
      ['sag', '#browser-series tr .open', 'sagittal', { top: 'S', bottom: 'I', left: 'A', right: 'P' }, 63],
      ['cthead', '#browser-folders .volume-file', 'axial', { top: 'A', bottom: 'P', left: 'R', right: 'L' }, 113]]) {
      await page.locator('#open-study').click();
      await setInput('#browser-path', folder, 'change');
      await page.waitForFunction((f) => window.isocastViewer.browser.path === f && window.isocastViewer.browser.listing, folder, { timeout: 20000 });
      const vv = await viewer();
      await page.locator(item).first().click();
      await settle(`s.volume !== '${vv.volume}' && s.info && s.projections >= ${vv.projections + 1}`, 'the ' + folder + ' MPR');
      v11 = await viewer();
      await page.locator('#plane').selectOption(plane);
      await settle(`s.projections >= ${v11.projections}`, 'the ' + folder + ' ' + plane);
      const l = await labels();
      const g = await page.evaluate(() => window.isocastViewer.mprGeometry().plane);
      check(JSON.stringify(l) === JSON.stringify(want3) && g.count === count,
            `${folder}: the ${plane} view is labelled ${JSON.stringify(l)} with ${g.count} slices`);
      await image(folder + '-' + plane);
    }

    // 16. The URL keeps the view: the CT head's axial MPR at another slice
    // and window, reloaded, asks for the same plane and window.
    v11 = await viewer();
    await page.locator('#image').focus();
    for (let i = 0; i < 3; ++i) await page.keyboard.press('PageUp');
    await page.locator('#wl-preset').selectOption('soft tissue');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the CT head at another slice and window');
    const before = (await sent()).body;
    await page.reload();
    await settle('s.info && s.projections >= 1', 'the reloaded view');
    const after16 = (await sent()).body;
    check(after16.mode === 'mpr' && JSON.stringify(after16.plane) === JSON.stringify(before.plane) &&
          JSON.stringify(after16.window) === JSON.stringify(before.window) && after16.volume === before.volume,
          `a reload restores the MPR view (${after16.volume}, ${JSON.stringify(after16.plane.point)}, W ${after16.window.width})`);

    // 17. Tissue presets in 3D (bone on the Philips CT), the orientation
    // marker from the camera, a reload restoring the camera.
    await page.locator('#volume').selectOption(philips);
    await settle(`s.volume === '${philips}' && s.info && s.info.id === '${philips}'`, 'the Philips CT again');
    v11 = await viewer();
    await page.locator('#tissue-preset').selectOption('bone');
    await settle(`s.mode === '3d' && s.stillRenders >= ${v11.still + 1}`, 'the bone preset');
    const boneMeta = await page.evaluate(() => fetch(`/v1/renders/${window.isocastViewer.renderId}`).then((r) => r.json()));
    const bone3d = await image('philips-bone-3d');
    check(boneMeta.scene.tissues.length === 1 && boneMeta.scene.tissues[0].iso === 300 && covered(bone3d) > 0.05 * S * S,
          `the bone preset renders iso 300 HU (${covered(bone3d)} pixels)`);
    let marker = await page.evaluate(() => window.isocastViewer.marker);
    check(near(marker.L, [1, 0], 1e-9) && near(marker.S, [0, -1], 1e-9) && near(marker.P, [0, 0], 1e-9),
          `the front view's marker: L right, S up, P into the screen (${JSON.stringify(marker)})`);
    const b17 = await page.locator('#image').boundingBox();
    v11 = await viewer();
    await drag([b17.x + b17.width / 2, b17.y + b17.height / 2], [b17.x + b17.width / 2 + 80, b17.y + b17.height / 2 + 20]);
    await settle(`s.stillRenders >= ${v11.still + 1}`, 'the rotated bone');
    const cam = (await sent()).body.camera;
    const fwd = sub(cam.look_at, cam.position), rightC = cross3(fwd, cam.up), upC = cross3(rightC, fwd);
    const unit = (a) => a.map((x) => x / Math.hypot(...a));
    marker = await page.evaluate(() => window.isocastViewer.marker);
    check(near(marker.L, [unit(rightC)[0], -unit(upC)[0]], 1e-9) && near(marker.S, [unit(rightC)[2], -unit(upC)[2]], 1e-9),
          `the marker follows the rendered camera (L ${marker.L.map((x) => x.toFixed(2))})`);
    await page.reload();
    await settle('s.info && s.stillRenders >= 1', 'the reloaded 3D view');
    const cam2 = (await sent()).body.camera;
    check(JSON.stringify(cam2) === JSON.stringify(cam), 'a reload restores the camera');
    await image('philips-bone-reloaded');

    // A MIP slab: its thickness sent as near/far around the centre, another image.
    v11 = await viewer();
    await page.locator('#modes button[data-mode="mip"]').click();
    await settle(`s.projections >= ${v11.projections + 1} && s.mode === 'mip'`, 'the Philips MIP');
    const fullMip = await image('philips-mip');
    v11 = await viewer();
    await setInput('#slab', 0.1, 'change');
    await settle(`s.projections >= ${v11.projections + 1}`, 'the MIP slab');
    const slabBody = (await sent()).body;
    const extent = await page.evaluate(() => window.isocastViewer.frame.extent);
    const slabMip = await image('philips-mip-slab');
    check(slabBody.slab && Math.abs(slabBody.slab.far - slabBody.slab.near - 0.1 * extent) < 1e-6 && pixelsDiffering(slabMip, fullMip) > 1000,
          `a slab of ${(0.1 * extent).toFixed(1)} mm is sent and changes the MIP (${pixelsDiffering(slabMip, fullMip)} pixels)`);
    await setInput('#slab', 0, 'change');
    v11 = await viewer();
    await page.locator('#modes button[data-mode="3d"]').click();
    await settle(`s.mode === '3d' && s.stillRenders >= ${v11.still + 1}`, 'back to 3D');

    // Touch: a two-finger pinch from 80 to 160 px apart doubles the zoom.
    const touch = await page.context().newCDPSession(page);
    await touch.send('Emulation.setTouchEmulationEnabled', { enabled: true, maxTouchPoints: 2 });
    const tb = await page.locator('#image').boundingBox();
    const tc = [tb.x + tb.width / 2, tb.y + tb.height / 2];
    const fingers = (d) => [{ x: tc[0] - d, y: tc[1], id: 1 }, { x: tc[0] + d, y: tc[1], id: 2 }];
    const h0 = (await sent()).body.camera.height_mm;
    v11 = await viewer();
    await touch.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: fingers(40) });
    for (const d of [50, 60, 70, 80]) {
      await touch.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: fingers(d) });
      await page.waitForTimeout(30);
    }
    await touch.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
    await settle(`s.stillRenders >= ${v11.still + 1}`, 'the render after the pinch');
    const h1 = (await sent()).body.camera.height_mm;
    check(Math.abs(h0 / h1 - 2) < 1e-6, `a pinch to twice the spread halves the view's height (${h0.toFixed(1)} -> ${h1.toFixed(1)} mm)`);
    await touch.send('Emulation.setTouchEmulationEnabled', { enabled: false });
    await touch.detach();

    // Oblique MPR from the 3D view's cut plane: the plane sent is the cut's
    // (normal the view direction, within half a slice of the cut's point).
    v11 = await viewer();
    await page.locator('#cut-on').check();
    await settle(`s.composites >= ${v11.composites + 1}`, 'the cut on the Philips CT');
    v11 = await viewer();
    await setInput('#cut-offset', 0.2, 'change');
    await settle(`s.composites >= ${v11.composites + 1}`, 'the cut moved');
    const cutSent = (await sent()).body.cut_planes[0];
    v11 = await viewer();
    await page.locator('#cut-mpr').click();
    await settle(`s.mode === 'mpr' && s.projections >= ${v11.projections + 1}`, 'the MPR of the cut plane');
    const obl = (await sent()).body;
    const spacing = await page.evaluate(() => window.isocastViewer.frame.spacing);
    const oblImage = await image('philips-oblique-of-cut');
    const oblLabels = await labels();
    check(near(obl.plane.normal, cutSent.normal.map((x) => -x), 1e-9) && Math.abs(dot3(sub(obl.plane.point, cutSent.point), obl.plane.normal)) <= spacing / 2 + 1e-9 &&
          Math.abs(dot3(obl.plane.up, obl.plane.normal)) < 1e-9 && bright(oblImage) > 0.01 * S * S && oblLabels.top && oblLabels.left,
          `the cut plane's MPR is sent along the view (normal ${obl.plane.normal.map((x) => x.toFixed(2))}, ` +
          `${dot3(sub(obl.plane.point, cutSent.point), obl.plane.normal).toFixed(3)} mm from the cut, ${bright(oblImage)} pixels bright, labels ${JSON.stringify(oblLabels)})`);
    v11 = await viewer();
    await page.locator('#modes button[data-mode="3d"]').click();
    await settle(`s.mode === '3d' && s.last.kind !== 'projection'`, 'back to 3D after the oblique MPR');
    await page.locator('#cut-on').uncheck();
    await settle('true', 'the cut off');

    // 17b. The 2x2 layout (OHIF's MPR layout): axial, coronal, sagittal and
    // 3D at once, linked by the crosshair; the 3D view cut by the active
    // view's plane at the crosshair (re-composites of one render).
    const t17b = Date.now();
    const grid = () => page.evaluate(() => {
      const s = window.isocastViewer;
      return JSON.parse(JSON.stringify({ g: s.grid, cross: s.cross, slices: s.mpr.slices, sent: s.sent, window: s.window }));
    });
    const VIEWS = ['axial', 'coronal', 'sagittal'];
    const cellBox = (view) => page.locator(`#grid .cell[data-view="${view}"] .cell-image`).boundingBox();
    const cellAt = async (view, u, vv) => { const b = await cellBox(view); return [b.x + u / S * b.width, b.y + vv / S * b.height]; };
    // The overlay of a view: whether a pixel near (u, v) (within `r`) has the plane's colour.
    const colourNear = (view, u, vv, colour, r = 1) => page.evaluate(([view, u, vv, colour, r]) => {
      const c = document.querySelector(`#grid .cell[data-view="${view}"] .cell-overlay`);
      const k = c.width / window.isocastViewer.gridGeometry(view).size;
      const x0 = Math.round(u * k - 0.5), y0 = Math.round(vv * k - 0.5);
      const d = c.getContext('2d').getImageData(x0 - r, y0 - r, 2 * r + 1, 2 * r + 1).data;
      const want = { red: (p) => p[0] > 90 && p[1] < 40 && p[2] < 40, green: (p) => p[1] > 90 && p[0] < 40 && p[2] < 40,
                     yellow: (p) => p[0] > 90 && p[1] > 90 && p[2] < 40 }[colour];
      for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && want([d[i], d[i + 1], d[i + 2]])) return true;
      return false;
    }, [view, u, vv, colour, r]);
    const COLOUR = { axial: 'red', coronal: 'green', sagittal: 'yellow' };
    const info17 = await page.evaluate(() => window.isocastViewer.info);
    const M = info17.affine, colM = (c) => [M[0][c], M[1][c], M[2][c]];
    const worldOf = (ijk) => [0, 1, 2].map((r) => M[r][0] * ijk[0] + M[r][1] * ijk[1] + M[r][2] * ijk[2] + M[r][3]);
    // The index coordinates of LPS point x (the 3x3 part inverted by Cramer's rule).
    const indexOf = (x) => {
      const a = [colM(0), colM(1), colM(2)], d = sub(x, [M[0][3], M[1][3], M[2][3]]);
      const det = dot3(a[0], cross3(a[1], a[2]));
      return [dot3(d, cross3(a[1], a[2])) / det, dot3(a[0], cross3(d, a[2])) / det, dot3(a[0], cross3(a[1], d)) / det];
    };
    v11 = await viewer();
    const m17 = await metrics(server.url);
    await page.locator('#layout-grid').click();
    await settle(`s.grid.on && ['axial', 'coronal', 'sagittal'].every((v) => s.grid.answered[v] >= 1) && s.composites >= ${v11.composites + 1}`, 'the 2x2 layout');
    let G = await grid();
    const centre17 = await page.evaluate(() => window.isocastViewer.frame.centre);
    const cut0 = G.sent.body.cut_planes[0];
    check(G.sent.kind === 'composite' && cut0 && near(cut0.point, centre17, 1e-9) && near(cut0.point, G.cross, 1e-9) && cut0.face === 'mpr' &&
          Math.abs(Math.abs(dot3(cut0.normal, G.g.sent.axial.plane.normal)) - 1) < 1e-9,
          `the 2x2 layout cuts the 3D render at the crosshair (the centre) along the axial plane (${G.sent.kind}, normal ${cut0 && cut0.normal.map((x) => x.toFixed(3))})`);
    const L17 = G.g.labels;
    check(JSON.stringify(L17.axial) === JSON.stringify({ right: 'L', left: 'R', top: 'AS', bottom: 'PI' }) &&
          JSON.stringify(L17.sagittal) === JSON.stringify({ right: 'P', left: 'A', top: 'S', bottom: 'I' }) &&
          L17.coronal.left === 'R' && L17.coronal.right === 'L' && L17.coronal.top[0] === 'S',
          `every view is labelled from the affine (${JSON.stringify(L17)})`);
    const grid0 = await shotPixels(await page.locator('#grid').screenshot());
    fs.writeFileSync(path.join(artefacts, `${String(++shots).padStart(2, '0')}-philips-2x2.png`), await page.locator('#grid').screenshot());
    check(grid0.w >= 2 * S && grid0.h >= 2 * S, `the four views fill a ${grid0.w}x${grid0.h} square`);

    // A click in the axial view: the crosshair at the pixel's LPS point; the
    // coronal and sagittal show the slices through it (index j and i of the
    // affine, rounded), the axial asks nothing.
    const ax0 = G.g.sent.axial, req0 = G.g.requests;
    const cpx2 = [S / 2 + 20.5, S / 2 - 12.5];
    const rightAx = cross3(ax0.plane.normal, ax0.plane.up);
    const want17 = ax0.plane.point.map((x, i) => x + (cpx2[0] - S / 2) * ax0.plane.pixel_mm * rightAx[i] - (cpx2[1] - S / 2) * ax0.plane.pixel_mm * ax0.plane.up[i]);
    v11 = await viewer();
    await page.mouse.click(...await cellAt('axial', ...cpx2));
    await settle(`s.grid.answered.coronal >= ${G.g.answered.coronal + 1} && s.grid.answered.sagittal >= ${G.g.answered.sagittal + 1} && s.composites >= ${v11.composites + 1}`,
                 'the views through the clicked point');
    G = await grid();
    const ijk = indexOf(G.cross);
    const onSlice = (body, axis, index) => {
      const at = [0, 0, 0];
      at[axis] = index;
      const others = [0, 1, 2].filter((a) => a !== axis);
      return Math.abs(dot3(sub(body.plane.point, worldOf(at)), body.plane.normal)) < 1e-6 &&
             others.every((a) => Math.abs(dot3(colM(a), body.plane.normal)) < 1e-9 * Math.hypot(...colM(a)));
    };
    check(near(G.cross, want17, 1e-6), `a click in the axial view puts the crosshair at its LPS point (${G.cross.map((x) => x.toFixed(2))})`);
    check(onSlice(G.g.sent.coronal, 1, Math.round(ijk[1])) && onSlice(G.g.sent.sagittal, 0, Math.round(ijk[0])) &&
          G.slices.coronal === Math.round(ijk[1]) && G.slices.sagittal === Math.round(ijk[0]),
          `the coronal and sagittal show the slices through it (j ${ijk[1].toFixed(2)} -> ${G.slices.coronal}, i ${ijk[0].toFixed(2)} -> ${G.slices.sagittal})`);
    check(G.g.requests.axial === req0.axial && Math.abs(ijk[2] - G.slices.axial) < 1e-6 && G.g.sent.coronal.quality === 'still',
          `the axial view asked for nothing (its slice ${G.slices.axial} holds the point: k ${ijk[2].toFixed(6)})`);
    // Every view draws the other two planes through the crosshair in their colours.
    let drawn = 0, misplaced = 0;
    for (const view of VIEWS) {
      const body = G.g.sent[view], at = imageOf(body, G.cross), right = cross3(body.plane.normal, body.plane.up);
      for (const other of VIEWS.filter((x) => x !== view)) {
        const d = cross3(body.plane.normal, G.g.sent[other].plane.normal);
        const dir = [dot3(d, right), -dot3(d, body.plane.up)], n = Math.hypot(...dir);
        const p = [at[0] + 40 * dir[0] / n, at[1] + 40 * dir[1] / n], off = [-dir[1] / n * 5, dir[0] / n * 5];
        if (await colourNear(view, p[0], p[1], COLOUR[other])) ++drawn;
        if (await colourNear(view, p[0] + off[0], p[1] + off[1], COLOUR[other], 0)) ++misplaced;
      }
    }
    check(drawn === 6 && misplaced === 0, `each view draws the other planes' lines through the crosshair in their colours (${drawn} of 6 found, ${misplaced} 5 px off)`);
    const cutA = G.sent.body.cut_planes[0];
    check(G.sent.kind === 'composite' && near(cutA.point, G.cross, 1e-9), `the 3D cut follows the crosshair (${cutA.point.map((x) => x.toFixed(2))})`);
    await page.screenshot({ path: path.join(artefacts, `${String(++shots).padStart(2, '0')}-philips-2x2-page.png`) });

    // One wheel notch in the coronal view moves its slice and the crosshair
    // along its normal; the axial view's coronal (green) line moves by that
    // distance over the axial's pixel size (zoomed first: 1.25^8).
    await page.locator('#grid .cell[data-view="axial"] .cell-image').focus();
    for (let i = 0; i < 8; ++i) await page.keyboard.press('+');
    await settle(`s.grid.zoom.axial > 5.9`, 'the zoomed axial view');
    G = await grid();
    const axZ = G.g.sent.axial, cor0 = G.g.sent.coronal, cross17 = G.cross, reqZ = G.g.requests;
    check(Math.abs(axZ.plane.pixel_mm * 1.25 ** 8 - ax0.plane.pixel_mm) < 1e-9 && G.g.requests.coronal === req0.coronal + 1,
          `+ zooms the axial view alone (pixel ${ax0.plane.pixel_mm.toFixed(3)} -> ${axZ.plane.pixel_mm.toFixed(3)} mm; coronal asked ${G.g.requests.coronal - req0.coronal} time(s) since the layout opened)`);
    const atAx0 = imageOf(axZ, cross17);
    v11 = await viewer();
    await page.mouse.move(...await cellAt('coronal', S / 2, S / 2 + 30));
    await page.mouse.wheel(0, 100);
    await settle(`s.grid.requests.coronal >= ${G.g.requests.coronal + 2} && s.grid.sent.coronal.quality === 'still' && s.composites >= ${v11.composites + 1} && s.sent.body.quality === 'still'`,
                 'the next coronal slice');
    G = await grid();
    const cor1 = G.g.sent.coronal;
    const movedMm = dot3(sub(cor1.plane.point, cor0.plane.point), cor0.plane.normal);
    const corStep = Math.abs(dot3(colM(1), cor0.plane.normal));
    check(Math.abs(Math.abs(movedMm) - corStep) < 1e-6 && near(sub(G.cross, cross17), cor0.plane.normal.map((x) => x * movedMm), 1e-6),
          `one notch moves the coronal slice and the crosshair ${movedMm.toFixed(4)} mm along its normal (step ${corStep.toFixed(4)} mm)`);
    const shift = -dot3(cor0.plane.normal, axZ.plane.up) * movedMm / axZ.plane.pixel_mm;
    const atAx1 = imageOf(G.g.sent.axial, G.cross);
    const dAx = cross3(axZ.plane.normal, cor0.plane.normal), rAx = cross3(axZ.plane.normal, axZ.plane.up);
    const dirAx = [dot3(dAx, rAx), -dot3(dAx, axZ.plane.up)].map((x, _, a) => x / Math.hypot(...a));
    const sampleAt = (at) => [at[0] + 40 * dirAx[0], at[1] + 40 * dirAx[1]];
    const greenNew = await colourNear('axial', ...sampleAt(atAx1), 'green');
    const greenOld = await colourNear('axial', ...sampleAt(atAx0), 'green', 0);
    check(G.g.requests.axial === reqZ.axial && Math.abs(atAx1[1] - atAx0[1] - shift) < 1e-6 && Math.abs(shift) > 2 &&
          near(G.g.crossAt.axial, atAx1, 1e-6) && greenNew && !greenOld,
          `the axial view's coronal line moves ${(atAx1[1] - atAx0[1]).toFixed(2)} px (want ${shift.toFixed(2)}) without a new axial image ` +
          `(axial asked ${G.g.requests.axial - reqZ.axial}, line ${greenNew ? '' : 'not '}found there, ${greenOld ? 'still' : 'no longer'} at the old place)`);
    const cutB = G.sent.body.cut_planes[0];
    const m17b = await metrics(server.url);
    check(G.sent.kind === 'composite' && near(cutB.point, G.cross, 1e-9) && Math.abs(Math.abs(dot3(cutB.normal, cor0.plane.normal)) - 1) < 1e-9 &&
          near(cutB.window, [G.window.center - G.window.width / 2, G.window.center + G.window.width / 2], 1e-9),
          `the 3D cut is the coronal plane at the crosshair now, its face in the views' window (${JSON.stringify(cutB.window)})`);
    check(m17b.renders_total === m17.renders_total,
          `moving the crosshair re-composited the 3D view without a new render (renders ${m17.renders_total} -> ${m17b.renders_total}, composites ${m17.composites_total} -> ${m17b.composites_total})`);
    await image('philips-2x2-3d-coronal-cut');

    // A left drag in the sagittal view carries the crosshair to where it
    // ends; the axial and coronal follow (slices k and j through it), the
    // sagittal's own plane asks nothing. A right drag there windows every view.
    G = await grid();
    const sag0 = G.g.sent.sagittal, reqD = G.g.requests;
    const from = imageOf(sag0, G.cross), to = [from[0] + 30.5, from[1] + 20.5];
    v11 = await viewer();
    await drag(await cellAt('sagittal', ...from), await cellAt('sagittal', ...to));
    await settle(`s.grid.sent.axial.quality === 'still' && s.grid.sent.coronal.quality === 'still' && s.sent.body.quality === 'still' && s.composites >= ${v11.composites + 1}`,
                 'the views after a crosshair drag');
    G = await grid();
    const rightSag = cross3(sag0.plane.normal, sag0.plane.up);
    const wantD = sag0.plane.point.map((x, i) => x + (to[0] - S / 2) * sag0.plane.pixel_mm * rightSag[i] - (to[1] - S / 2) * sag0.plane.pixel_mm * sag0.plane.up[i]);
    const ijkD = indexOf(G.cross);
    // (1e-3 mm: Chromium carries pointer positions as float, ~1e-5 px here.)
    check(near(G.cross, wantD, 1e-3) && onSlice(G.g.sent.axial, 2, Math.round(ijkD[2])) && onSlice(G.g.sent.coronal, 1, Math.round(ijkD[1])) &&
          G.g.requests.sagittal === reqD.sagittal && G.g.requests.axial > reqD.axial + 1 && near(G.sent.body.cut_planes[0].point, G.cross, 1e-9),
          `a left drag in the sagittal moves the crosshair there (${G.cross.map((x) => x.toFixed(2))}); axial slice ${G.slices.axial}, coronal ${G.slices.coronal} through it, ` +
          `${G.g.requests.axial - reqD.axial} axial frames while dragging, none for the sagittal ` +
          `(${Math.max(...sub(G.cross, wantD).map(Math.abs)).toExponential(1)} mm from the end's LPS point)`);
    const perPx17 = (info17.histogram.max - info17.histogram.min) / 1024, w17 = G.window.width;
    v11 = await viewer();
    await drag(await cellAt('sagittal', S / 2, S / 2), await cellAt('sagittal', S / 2 + 40, S / 2), { button: 'right' });
    await settle(`${VIEWS.map((x) => `s.grid.sent.${x}.quality === 'still'`).join(' && ')} && s.sent.body.quality === 'still' && s.composites >= ${v11.composites + 1}`,
                 'the window dragged in the sagittal');
    G = await grid();
    const w17b = G.window.width, c17 = G.window.center;
    check(Math.abs(w17b - (w17 + 40 * perPx17)) < 1e-6 && VIEWS.every((x) => G.g.sent[x].window.width === w17b) &&
          near(G.sent.body.cut_planes[0].window, [c17 - w17b / 2, c17 + w17b / 2], 1e-9) &&
          VIEWS.every((x) => Math.abs(G.g.scaleBars[x].px * G.g.sent[x].plane.pixel_mm - G.g.scaleBars[x].mm) < 1e-9),
          `a right drag in one view windows all three and the 3D cut face (W ${w17.toFixed(1)} -> ${w17b.toFixed(1)}); each view's scale bar matches its pixel size`);

    // The URL restores the layout, the crosshair and every view.
    const before17 = await grid();
    await page.reload();
    await settle(`s.info && s.grid.on && ['axial', 'coronal', 'sagittal'].every((v) => s.grid.answered[v] >= 1) && s.stillRenders >= 1`, 'the reloaded 2x2 layout');
    G = await grid();
    check(near(G.cross, before17.cross, 1e-9) && VIEWS.every((view) => JSON.stringify(G.g.sent[view]) === JSON.stringify(before17.g.sent[view])) &&
          G.g.active === 'sagittal' && near(G.sent.body.cut_planes[0].point, before17.cross, 1e-9),
          `a reload restores the 2x2 layout, the crosshair and the three planes (${G.cross.map((x) => x.toFixed(2))})`);
    fs.writeFileSync(path.join(artefacts, `${String(++shots).padStart(2, '0')}-philips-2x2-reloaded.png`), await page.locator('#grid').screenshot());
    await page.locator('#layout-grid').click();
    await settle('!s.grid.on && s.mode === "3d"', 'the single view again');
    console.log(`     (the 2x2 layout checks took ${((Date.now() - t17b) / 1000).toFixed(1)} s)`);

    // 18. Help (?), the developer counters behind their toggle.
    check(await page.locator('#help').isHidden() && await page.locator('#metrics-panel').isHidden(),
          'help and developer counters start hidden');
    await page.locator('#image').focus();
    await page.keyboard.press('?');
    const helpText = await page.locator('#help').isVisible() ? await page.locator('#help').textContent() : '';
    check(/Page Up\/Down/.test(helpText) && /right drag/.test(helpText), 'the help lists the shortcuts');
    await page.screenshot({ path: path.join(artefacts, `${String(++shots).padStart(2, '0')}-help.png`) });
    await page.keyboard.press('Escape');
    check(await page.locator('#help').isHidden(), 'Escape closes the help');
    await page.locator('#dev').check();
    await page.waitForFunction(() => /renders \d+/.test(document.getElementById('metrics').textContent), null, { timeout: 10000 }).catch(() => {});
    check(/renders \d+/.test(await page.locator('#metrics').textContent()), 'the dev toggle shows the counters');

    // 19. Without #size the image fills its place at devicePixelRatio 2
    // (in MPR: a 3D render that large would take seconds, under ASan many).
    v11 = await viewer();
    await page.locator('#modes button[data-mode="mpr"]').click();
    await settle(`s.mode === 'mpr' && s.projections >= ${v11.projections + 1}`, 'the MPR before the resize');
    const cdp = await page.context().newCDPSession(page);
    await cdp.send('Emulation.setDeviceMetricsOverride', { width: 1000, height: 760, deviceScaleFactor: 2, mobile: false });
    const fitted = server.url + '#' + new URLSearchParams(new URL(page.url()).hash.slice(1)).toString().replace(/(^|&)size=\d+/, '');
    await page.goto('about:blank');
    await page.goto(fitted);
    await settle('s.info && s.projections >= 1', 'the view at devicePixelRatio 2');
    const css = await page.evaluate(() => document.getElementById('image').getBoundingClientRect().width);
    const w19 = (await sent()).body.width;
    const hiDpi = await image('philips-dpr2');
    check(css > 300 && w19 === Math.round(css * 2) && hiDpi.w === w19,
          `the render is ${w19} pixels for ${css} CSS pixels at devicePixelRatio 2 (image ${hiDpi.w})`);
    await page.screenshot({ path: path.join(artefacts, `${String(++shots).padStart(2, '0')}-viewer-page.png`) });
    await cdp.send('Emulation.clearDeviceMetricsOverride');
    v = await viewer();
    check(v.errors.length === 0, 'the real studies raised no unexpected error ' + JSON.stringify(v.errors));
    check(failedRequests.length === 0, 'no unexpected failed requests ' + JSON.stringify(failedRequests));
  }
} catch (e) {
  check(false, 'browser session: ' + e.message);
} finally {
  if (context) await context.close().catch(() => {});
  server.proc.kill('SIGTERM');
  fs.rmSync(userDir, { recursive: true, force: true });
  fs.rmSync(dataDir, { recursive: true, force: true });
}
console.log(`${counts.passed} passed, ${counts.failed} failed`);
process.exit(counts.failed === 0 && counts.passed > 0 ? 0 : 1);
