// The viewer through the balancer while the node serving its volume dies
// (issue 17): scripts/cluster.sh starts 3 nodes and HAProxy on loopback;
// headless Debian chromium (playwright-core from tests/browser's npm
// packages) opens the viewer at the balancer, which shows the head
// phantom; the node that rendered it is killed (SIGKILL); once HAProxy has
// marked it down, a colour change goes to another node, which does not
// know the render (404 "render_unknown") and loads the volume on first
// use: the viewer renders the same scene again there and shows it, with
// no error in the page or the viewer.
//   node failover_browser.mjs ISOCAST_EXE
// Every wait is bounded; times are printed, never asserted.
import { spawnSync } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const CLUSTER = path.join(HERE, '..', '..', 'scripts', 'cluster.sh');
const PLAYWRIGHT = path.join(HERE, '..', 'browser', 'node_modules', 'playwright-core', 'index.mjs');
const CHROMIUM = '/usr/bin/chromium';
const t0 = Date.now();
let failed = 0;

function check(ok, what) {
  console.log(`${ok ? 'ok  ' : 'FAIL'} [${((Date.now() - t0) / 1000).toFixed(1).padStart(5)} s] ${what}`);
  if (!ok) failed++;
  return ok;
}

const exe = process.argv[2];
if (!exe || !fs.existsSync(exe)) { console.error('usage: node failover_browser.mjs ISOCAST_EXE'); process.exit(2); }
for (const [what, p] of [['chromium', CHROMIUM], ['playwright-core (npm ci in tests/browser)', PLAYWRIGHT]])
  if (!fs.existsSync(p)) { console.error(`failover_browser: ${what} missing (scripts/setup.sh): ${p}`); process.exit(1); }
const { chromium } = await import(pathToFileURL(PLAYWRIGHT).href);

// A port P with P..P+3 free on loopback (below the ephemeral range).
async function freeBase() {
  const free = (p) => new Promise((res) => {
    const s = net.createServer().once('error', () => res(false)).listen(p, '127.0.0.1', () => s.close(() => res(true)));
  });
  for (let i = 0; i < 50; ++i) {
    const p = 20000 + 8 * Math.floor(Math.random() * 1500);
    let ok = true;
    for (let q = p; q < p + 4 && ok; ++q) ok = await free(q);
    if (ok) return p;
  }
  throw new Error('no 4 free ports');
}

const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'cluster-browser-'));
const env = { ...process.env, ISOCAST: path.resolve(exe), TMPDIR: tmp };
delete env.XDG_RUNTIME_DIR;
const cluster = (...args) => spawnSync('bash', [CLUSTER, ...args], { env, encoding: 'utf8', timeout: 120000 });
const status = () => {
  const r = cluster('status', '--port', String(P));
  return r.status === 0 ? JSON.parse(r.stdout) : { nodes: [] };
};
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

const P = await freeBase();
const started = cluster('start', '--nodes', '3', '--port', String(P));
if (!check(started.status === 0, `cluster.sh start --nodes 3 --port ${P} ${started.stderr.trim()}`)) {
  cluster('stop', '--port', String(P));
  process.exit(1);
}
const userDir = fs.mkdtempSync(path.join(tmp, 'chromium-'));
let context;
try {
  context = await chromium.launchPersistentContext(userDir, {
    executablePath: CHROMIUM, headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
           '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 900, height: 700 },
  });
  const page = context.pages()[0] || await context.newPage();
  const pageErrors = [], answers = [];
  page.on('console', (m) => { if (m.type() === 'error' && !/status of 40[49]/.test(m.text())) pageErrors.push(m.text()); });
  page.on('pageerror', (e) => pageErrors.push(String(e)));
  // Each answer of the volume's routes: its status, code-bearing 404s included.
  page.on('response', (r) => {
    if (r.url().includes('/v1/volumes/head/'))
      answers.push({ url: r.url(), method: r.request().method(), status: r.status(), node: r.headers()['x-isocast-node'] });
  });
  const viewer = () => page.evaluate(() => {
    const s = window.isocastViewer;
    return { still: s.stillRenders, rerenders: s.rerenders, errors: s.errors.slice(), volume: s.volume,
             renderId: s.renderId, idle: s.idle(), composites: s.composites };
  });
  const settle = (pred, what) => page.waitForFunction((p) => {
    const s = window.isocastViewer;
    return s && s.idle && s.idle() && new Function('s', 'return ' + p)(s) && document.getElementById('image').complete;
  }, pred, { timeout: 60000, polling: 100 }).catch(() => { throw new Error('timed out waiting for ' + what); });

  await page.goto(`http://127.0.0.1:${P}/#size=128`);
  await settle('s.stillRenders >= 1 && s.renderId', 'the first still render through the balancer');
  let v = await viewer();
  const renders = answers.filter((a) => a.method === 'POST' && /\/renders$/.test(a.url) && a.status === 200);
  const owner = renders.length ? renders[renders.length - 1].node : undefined;
  check(v.volume === 'head' && owner && v.errors.length === 0, `the viewer shows the head phantom, rendered by ${owner}`);
  const nodes = status().nodes;
  const dead = nodes.find((n) => n.name === owner);
  if (!check(dead !== undefined, `${owner} is one of ${nodes.map((n) => n.name)}`)) throw new Error('no owner');
  const renderBefore = v.renderId, stillBefore = v.still;

  // Kill it; wait (bounded) until HAProxy marks it down.
  const tKill = Date.now();
  process.kill(dead.pid, 'SIGKILL');
  let down = false;
  for (let i = 0; i < 100 && !down; ++i) {
    down = (status().nodes.find((n) => n.name === owner) || {}).state?.startsWith('DOWN');
    if (!down) await sleep(100);
  }
  check(down, `HAProxy marks ${owner} down (${((Date.now() - tKill) / 1000).toFixed(2)} s after SIGKILL)`);

  // A colour change: a re-composite of the kept render, now on another node.
  const seen = answers.length;
  await page.evaluate(() => {
    const el = document.querySelector('.tissue .color');
    el.value = '#30a0ff';
    el.dispatchEvent(new Event('input', { bubbles: true }));
  });
  await settle(`s.rerenders >= 1 && s.stillRenders > ${stillBefore} && s.renderId`, 'the re-render on another node');
  v = await viewer();
  const after = answers.slice(seen);
  const unknown = after.find((a) => a.status === 404 && /\/composite$/.test(a.url));
  const rerendered = after.filter((a) => a.method === 'POST' && /\/renders$/.test(a.url) && a.status === 200);
  check(unknown !== undefined && unknown.node !== owner,
        `the composite of the kept render: 404 from ${unknown && unknown.node} (not the dead ${owner})`);
  check(rerendered.length > 0 && rerendered.every((a) => a.node && a.node !== owner),
        `the same scene rendered again on ${[...new Set(rerendered.map((a) => a.node))]}`);
  check(v.errors.length === 0 && pageErrors.length === 0,
        `no error in the viewer or the page (${v.errors.concat(pageErrors).join('; ') || 'none'})`);
  check(v.renderId && v.renderId !== renderBefore, `a new render is shown (${renderBefore} -> ${v.renderId}: the new colour)`);
  // The render shown is the scene with the new colour, held by a live node.
  const meta = await fetch(`http://127.0.0.1:${P}/v1/volumes/head/renders/${v.renderId}`);
  const held = meta.status === 200 ? await meta.json() : {};
  const colour = held.scene && held.scene.tissues && held.scene.tissues[0].color;
  const want = [0x30 / 255, 0xa0 / 255, 1];
  const shownSize = await page.evaluate(() => document.getElementById('image').naturalWidth);
  check(meta.headers.get('x-isocast-node') !== owner && Array.isArray(colour) &&
        colour.every((c, i) => Math.abs(c - want[i]) < 1e-6) && shownSize > 0,
        `the shown render has the new colour ${JSON.stringify(colour)}, held by ${meta.headers.get('x-isocast-node')}`);
} catch (e) {
  check(false, e.message);
} finally {
  if (context) await context.close().catch(() => {});
  const r = cluster('stop', '--port', String(P));
  check(r.status === 0, 'cluster.sh stop');
  fs.rmSync(tmp, { recursive: true, force: true });
}
console.log(failed ? `FAILED: ${failed} failure(s)` : 'passed');
process.exit(failed ? 1 : 0);
