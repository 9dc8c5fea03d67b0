// What the browser tests share: the pass/fail report, `isocast serve` on
// loopback (any free port) and headless Debian chromium.
import { spawn } from 'node:child_process';

export const CHROMIUM = '/usr/bin/chromium';
const CHROMIUM_ARGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
                       '--disable-background-networking', '--disable-component-update', '--disable-sync'];

// check(ok, what) prints "ok"/"FAIL" with the seconds since the start;
// die(message) ends the run as one failure; summary() the last line.
export function report(name) {
  const t0 = Date.now();
  const counts = { passed: 0, failed: 0 };
  const check = (ok, what) => {
    const at = `[${((Date.now() - t0) / 1000).toFixed(1).padStart(5)} s] `;
    if (ok) { counts.passed++; console.log('ok   ' + at + what); } else { counts.failed++; console.log('FAIL ' + at + what); }
    return ok;
  };
  const die = (message) => {
    console.error(name + ': ' + message);
    console.log('0 passed, 1 failed');
    process.exit(1);
  };
  return { check, die, counts, seconds: () => (Date.now() - t0) / 1000 };
}

// `isocast serve --port 0 ARGS...` (with `env` added to the environment):
// resolves with {proc, url} from its first line.
export function startServer(exe, args, env = {}) {
  const proc = spawn(exe, ['serve', '--port', '0', ...args], { stdio: ['ignore', 'pipe', 'pipe'],
                                                               env: Object.assign({}, process.env, env) });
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

// playwright-core's chromium (die() naming the fix when it is missing).
export async function playwrightChromium(die) {
  try {
    return (await import('playwright-core')).chromium;
  } catch (e) {
    return die('playwright-core is not installed: run scripts/setup.sh (npm ci in tests/browser): ' + e.message);
  }
}

// Headless chromium with a private profile folder.
export function launch(chromium, userDir, viewport) {
  return chromium.launchPersistentContext(userDir, { executablePath: CHROMIUM, headless: true, args: CHROMIUM_ARGS, viewport });
}
