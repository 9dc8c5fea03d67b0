// The viewer's PACS browser against a live Orthanc (Debian's orthanc and
// orthanc-dicomweb, as tests/server/orthanc_test.cpp starts them): Orthanc on
// loopback with its storage in a private temporary folder, the Philips CT
// (dcm_qa_ct, 54 gantry-tilted slices) uploaded through its REST API, then
// `isocast serve --orthanc URL` and headless Chromium. The study browser's
// PACS search lists the study, its series list names series 201, "open"
// loads it by WADO-RS, and the viewer's 3D image and an axial MPR equal, byte
// for byte, the same scene and plane of the same series opened from a data
// folder (a temporary copy; the real data is only read).
//   node orthanc_test.mjs ISOCAST_EXE ARTEFACT_DIR [REAL_DATA_DIR]
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { CHROMIUM, launch, playwrightChromium, report, startServer } from './harness.mjs';

const ORTHANC = '/usr/sbin/Orthanc';
const DICOMWEB = '/usr/share/orthanc/plugins/libOrthancDicomWeb.so';
const S = 128;  // the viewer's render size (#size=S): small, for the ASan build
const [exe, artefacts, realArg] = process.argv.slice(2);
const real = process.env.ISOCAST_REAL_DATA || realArg || '';
const { check, die, counts, seconds } = report('orthanc browser test');

if (!exe || !artefacts) die('usage: node orthanc_test.mjs ISOCAST_EXE ARTEFACT_DIR [REAL_DATA_DIR]');
for (const f of [CHROMIUM, ORTHANC, DICOMWEB, exe])
  if (!fs.existsSync(f)) die(`${f} not found (scripts/setup.sh installs chromium, orthanc and orthanc-dicomweb; build isocast)`);
const series = path.join(real, 'dcm_qa_ct/In/Philips/S21610/S2010');
if (!real || !fs.existsSync(path.join(series, 'I10'))) {
  // As viewer_test.mjs skips its real-data part: ctest reports it skipped (SKIP_RETURN_CODE 77).
  console.log(`skip: the Philips CT of dcm_qa_ct is not under ${real || '(no REAL_DATA_DIR)'}`);
  process.exit(77);
}
const chromium = await playwrightChromium(die);
fs.rmSync(artefacts, { recursive: true, force: true });
fs.mkdirSync(artefacts, { recursive: true });
const files = fs.readdirSync(series).filter((f) => /^I\d+$/.test(f)).sort();

const freePort = () => new Promise((resolve, reject) => {
  const s = net.createServer();
  s.on('error', reject);
  s.listen(0, '127.0.0.1', () => { const { port } = s.address(); s.close(() => resolve(port)); });
});
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// Orthanc in a private folder (mode 0777 inside a 0700 mkdtemp parent is not
// enough when it runs as nobody, so the folder itself is opened to it, as the
// C++ test does). Each attempt has its own Name, and counts only when
// /system answers with it (not another Orthanc on a port taken meanwhile).
const orthancDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-browser-orthanc-'));
fs.chmodSync(orthancDir, 0o777);
let orthanc = null, orthancUrl = '';
async function startOrthanc() {
  for (let attempt = 0; attempt < 5; ++attempt) {
    const port = await freePort(), name = `isocast-browser-${process.pid}-${attempt}`;
    const dir = path.join(orthancDir, name);
    fs.mkdirSync(dir, { mode: 0o777 });
    fs.chmodSync(dir, 0o777);
    const conf = path.join(dir, 'orthanc.json');
    fs.writeFileSync(conf, JSON.stringify({
      Name: name, StorageDirectory: path.join(dir, 'storage'), IndexDirectory: path.join(dir, 'index'),
      HttpPort: port, DicomServerEnabled: false, RemoteAccessAllowed: false, AuthenticationEnabled: false,
      HttpServerEnabled: true, Plugins: [DICOMWEB], DicomWeb: { Enable: true, Root: '/dicom-web/' } }));
    const log = fs.openSync(path.join(dir, 'orthanc.log'), 'w');
    const root = process.getuid && process.getuid() === 0;
    const proc = root ? spawn('/usr/sbin/runuser', ['-u', 'nobody', '--', ORTHANC, conf], { stdio: ['ignore', log, log], detached: true })
                      : spawn(ORTHANC, [conf], { stdio: ['ignore', log, log], detached: true });
    let exited = false;
    proc.on('exit', () => { exited = true; });
    for (let i = 0; i < 300 && !exited; ++i) {
      try {
        const r = await fetch(`http://127.0.0.1:${port}/system`);
        if (r.ok && (await r.json()).Name === name) { orthanc = proc; orthancUrl = `http://127.0.0.1:${port}`; return; }
      } catch (_) { /* not listening yet */ }
      await sleep(100);
    }
    if (!exited) process.kill(-proc.pid, 'SIGTERM');
  }
  throw new Error('Orthanc did not start: ' + fs.readdirSync(orthancDir).map((d) => {
    try { return fs.readFileSync(path.join(orthancDir, d, 'orthanc.log'), 'utf8').slice(-500); } catch (_) { return ''; }
  }).join('\n'));
}

// Without the phantoms: the viewer then opens its study browser by itself.
function startIsocast(dataDir) {
  const config = path.join(orthancDir, 'isocast.json');
  fs.writeFileSync(config, JSON.stringify({ phantoms: false }));
  // Its own TMPDIR: the WADO-RS download's private folder is made there (and
  // must be gone after the load), not beside other tests' (orthanc_test.cpp
  // counts the isocast-orthanc-* entries of the shared one).
  return startServer(exe, ['--data', dataDir, '--orthanc', orthancUrl, '--config', config], { TMPDIR: serveTmp });
}

const dataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-browser-pacs-data-'));
const serveTmp = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-browser-pacs-tmp-'));
const userDir = fs.mkdtempSync(path.join(os.tmpdir(), 'isocast-chromium-'));
let server = null, context = null;
try {
  await startOrthanc();
  check(true, `Orthanc answers at ${orthancUrl} (${seconds().toFixed(1)} s)`);
  let uploaded = 0;
  for (const f of files) {
    const r = await fetch(orthancUrl + '/instances', { method: 'POST', body: fs.readFileSync(path.join(series, f)),
                                                       headers: { 'Content-Type': 'application/dicom' } });
    if (r.ok) ++uploaded;
  }
  check(uploaded === files.length && files.length === 54, `the Philips series is uploaded through Orthanc's REST API (${uploaded} of ${files.length})`);
  fs.mkdirSync(path.join(dataDir, 'philips'));
  for (const f of files) fs.copyFileSync(path.join(series, f), path.join(dataDir, 'philips', f));
  server = await startIsocast(dataDir);

  context = await launch(chromium, userDir, { width: 1000, height: 760 });
  const page = context.pages()[0] || await context.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  const settle = (pred, what) => page.waitForFunction((p) => {
    const s = window.isocastViewer;
    return s && s.idle && s.idle() && new Function('s', 'return ' + p)(s) && document.getElementById('image').complete;
  }, pred, { timeout: 60000, polling: 100 }).catch(() => { throw new Error('timed out waiting for ' + what); });

  // No volume in the data folder is loaded and no phantom is served: the
  // browser opens by itself. Search the PACS (no keys: every study).
  await page.goto(server.url + '#size=' + S);
  await page.waitForFunction(() => !document.getElementById('browser').hidden, null, { timeout: 30000 });
  await page.locator('#pacs-search').click();
  await page.waitForFunction(() => document.querySelectorAll('#pacs-studies tr.study').length > 0, null, { timeout: 20000 })
    .catch(() => { throw new Error('no study listed: ' + errors.join('; ')); });
  const studyRows = await page.locator('#pacs-studies tr.study').allTextContents();
  check(studyRows.length === 1 && /CT/.test(studyRows[0]) && /1 series/.test(studyRows[0]),
        `the study browser lists Orthanc's study (${JSON.stringify(studyRows)})`);
  await page.locator('#pacs-studies tr.study .series').click();
  await page.waitForFunction(() => document.querySelectorAll('#pacs-studies tr.pacs-series').length > 0, null, { timeout: 20000 });
  const seriesRows = await page.locator('#pacs-studies tr.pacs-series').allTextContents();
  check(seriesRows.length === 1 && /201.*STEREOTAXIS.*CT.*54 images/.test(seriesRows[0]), `its series: ${JSON.stringify(seriesRows)}`);
  const post = page.waitForRequest((r) => r.method() === 'POST' && r.url().endsWith('/v1/volumes'), { timeout: 20000 });
  await page.locator('#pacs-studies tr.pacs-series .open').click();
  const body = (await post).postDataJSON();
  await settle(`s.info && s.info.description === 'STEREOTAXIS' && s.stillRenders >= 1`, 'the series from Orthanc in 3D');
  const pacs = await page.evaluate(() => ({ id: window.isocastViewer.volume, info: window.isocastViewer.info,
                                            renderId: window.isocastViewer.renderId, sent: window.isocastViewer.sent }));
  check(body.dicomweb && /^[\d.]+$/.test(body.dicomweb.study) && body.dicomweb.series === pacs.info.series_uid && pacs.info.dims.join('x') === '512x512x54',
        `"open" loads the series by WADO-RS (${JSON.stringify(body)}, ${pacs.info.dims.join('x')})`);
  fs.writeFileSync(path.join(artefacts, '01-orthanc-3d.png'), await page.locator('#image').screenshot());
  const left = fs.readdirSync(serveTmp);
  check(left.length === 0, `the service's download folder is gone after the load (${JSON.stringify(left)} left in its TMPDIR)`);

  // The same series from the data folder, the same scene and the same MPR plane.
  const api = (p, init) => fetch(server.url + 'v1' + p, init);
  const postJson = (p, json) => api(p, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(json) });
  const disk = await (await postJson('/volumes', { path: 'philips' })).json();
  for (let i = 0; i < 600; ++i) {
    const st = await (await api('/volumes/' + disk.id)).json();
    if (st.status !== 'loading' && st.status !== 'unloaded') { disk.info = st; break; }
    await sleep(100);
  }
  check(disk.info && disk.info.status === 'ready' && disk.id !== pacs.id && JSON.stringify(disk.info.affine) === JSON.stringify(pacs.info.affine) &&
        JSON.stringify(disk.info.histogram) === JSON.stringify(pacs.info.histogram),
        `the folder's copy loads with the same affine and histogram (${disk.id} beside ${pacs.id})`);
  const shown = Buffer.from(await (await api(`/renders/${pacs.renderId}/image.png`)).arrayBuffer());
  const sceneBody = Object.assign({}, pacs.sent.body, { volume: disk.id, client: 'orthanc-test' });
  const fromDisk = Buffer.from(await (await postJson(`/volumes/${disk.id}/renders`, sceneBody)).arrayBuffer());
  check(shown.length > 1000 && shown.equals(fromDisk), `the viewer's 3D render equals the folder's byte for byte (${shown.length} bytes)`);
  await page.locator('#modes button[data-mode="mpr"]').click();
  await settle(`s.mode === 'mpr' && s.projections >= 1`, 'the MPR of the series from Orthanc');
  await page.locator('#wl-preset').selectOption('bone');  // more than the plastic's outline is bright
  await settle(`s.sent.body.window.width === 2500 && s.projections >= 2`, 'the bone window');
  const mpr = await page.evaluate(() => window.isocastViewer.sent.body);
  const mprPacs = Buffer.from(await (await postJson(`/volumes/${pacs.id}/projections`, mpr)).arrayBuffer());
  const mprDisk = Buffer.from(await (await postJson(`/volumes/${disk.id}/projections`, Object.assign({}, mpr, { volume: disk.id }))).arrayBuffer());
  // The image the viewer shows, decoded, against the folder's PNG decoded: the same grey pixels.
  const grey = await page.evaluate(async (png64) => {
    const decode = async (img) => {
      const c = document.createElement('canvas');
      c.width = img.naturalWidth || img.width; c.height = img.naturalHeight || img.height;
      c.getContext('2d').drawImage(img, 0, 0);
      return c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    };
    const shownImg = document.getElementById('image');
    await shownImg.decode();
    const a = await decode(shownImg);
    const b = await decode(await createImageBitmap(await (await fetch('data:image/png;base64,' + png64)).blob()));
    let differing = 0, bright = 0;
    for (let i = 0; i < a.length; i += 4) { if (a[i] !== b[i]) ++differing; if (b[i] > 0) ++bright; }
    return { differing, bright, n: a.length / 4, same: a.length === b.length };
  }, mprDisk.toString('base64'));
  check(mprPacs.equals(mprDisk) && grey.same && grey.differing === 0 && grey.bright > 0.05 * grey.n,
        `its axial MPR equals the folder's byte for byte (${mprPacs.length} bytes; shown image: ${grey.differing} of ${grey.n} pixels differ, ${grey.bright} bright)`);
  fs.writeFileSync(path.join(artefacts, '02-orthanc-mpr.png'), await page.locator('#image').screenshot());
  check(errors.length === 0, 'no page error ' + JSON.stringify(errors));
} catch (e) {
  check(false, 'orthanc browser session: ' + e.message);
} finally {
  if (context) await context.close().catch(() => {});
  if (server) server.proc.kill('SIGTERM');
  if (orthanc) { try { process.kill(-orthanc.pid, 'SIGTERM'); } catch (_) { /* gone */ } }
  await sleep(300);
  fs.rmSync(userDir, { recursive: true, force: true });
  fs.rmSync(dataDir, { recursive: true, force: true });
  fs.rmSync(orthancDir, { recursive: true, force: true });
  fs.rmSync(serveTmp, { recursive: true, force: true });
}
console.log(`${counts.passed} passed, ${counts.failed} failed (${seconds().toFixed(1)} s)`);
process.exit(counts.failed === 0 && counts.passed > 0 ? 0 : 1);
