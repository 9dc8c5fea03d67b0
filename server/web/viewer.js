// isocast viewer: plain JavaScript over the JSON API under /v1.
// Rotating and zooming ask for "interactive" renders (half resolution, fast
// PNG) with this viewer's client id, so the server drops stale pending
// frames; releasing asks for a "still" render. Colour, visibility and light
// changes re-composite the last still render (no ray is cast).
'use strict';

const SIZE = 512;
const clientId = 'viewer-' + Math.random().toString(36).slice(2, 10);
const token = new URLSearchParams(location.hash.slice(1)).get('token');

// Visible to tests: counters of what arrived.
const state = window.isocastViewer = {
  volume: null, info: null, tissues: [], light: null,
  yaw: 0, pitch: 0, zoom: 1, perspective: false,
  renderId: null, stillRenders: 0, interactiveRenders: 0, composites: 0, errors: [],
  busy: 0, seq: 0, shown: 0,
};

const $ = (id) => document.getElementById(id);

function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (token) headers.Authorization = 'Bearer ' + token;
  if (options.body !== undefined) headers['Content-Type'] = 'application/json';
  return fetch('/v1' + path, Object.assign({}, options, { headers }));
}

async function apiJson(path, options) {
  const r = await api(path, options);
  const body = await r.json();
  if (!r.ok) throw new Error(body.error || r.statusText);
  return body;
}

function status(text) { $('status').textContent = text; }

function fail(err) {
  state.errors.push(String(err));
  status('error: ' + err);
}

// ---------------------------------------------------------------------------
// Volumes

async function loadVolumes() {
  const list = await apiJson('/volumes');
  const select = $('volume');
  select.innerHTML = '';
  for (const v of list) {
    const o = document.createElement('option');
    o.value = v.id;
    o.textContent = v.name;
    select.appendChild(o);
  }
  const preferred = list.find((v) => v.id === 'head') || list[0];
  if (preferred) {
    select.value = preferred.id;
    await chooseVolume(preferred.id);
  }
}

function showProgress(fraction, stage) {
  $('progress').hidden = false;
  $('progress-bar').style.width = Math.round(100 * fraction) + '%';
  $('progress-text').textContent = (stage || 'loading') + ' ' + Math.round(100 * fraction) + '%';
}

async function chooseVolume(id) {
  state.volume = id;
  state.renderId = null;
  let info = await apiJson('/volumes/' + encodeURIComponent(id));
  while (info.status === 'loading' || info.status === 'unloaded') {
    showProgress(info.progress || 0, info.stage);
    await new Promise((r) => setTimeout(r, 200));
    if (state.volume !== id) return;
    info = await apiJson('/volumes/' + encodeURIComponent(id));
  }
  $('progress').hidden = true;
  if (info.status !== 'ready') { fail('volume failed to load: ' + info.error); return; }
  state.info = info;
  state.tissues = [{ iso: info.default_iso, color: '#e8dcc8', visible: true }];
  resetView();
  renderTissues();
  requestRender('still');
}

// ---------------------------------------------------------------------------
// Camera: an orbit around the volume's centre (LPS mm).

function volumeFrame() {
  const a = state.info.affine, d = state.info.dims;
  const h = [(d[0] - 1) / 2, (d[1] - 1) / 2, (d[2] - 1) / 2];
  const centre = [0, 1, 2].map((r) => a[r][0] * h[0] + a[r][1] * h[1] + a[r][2] * h[2] + a[r][3]);
  let ext2 = 0;
  for (let c = 0; c < 3; ++c)
    for (let r = 0; r < 3; ++r) ext2 += (a[r][c] * (d[c] - 1)) ** 2;
  return { centre, extent: Math.max(Math.sqrt(ext2), 1e-3) };
}

function resetView() {
  state.yaw = 0; state.pitch = 0; state.zoom = 1;
}

function camera() {
  const { centre, extent } = volumeFrame();
  // yaw 0, pitch 0: the anterior view (looking along +P, superior up).
  const cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  const fwd = [cp * Math.sin(state.yaw), cp * Math.cos(state.yaw), sp];
  const up = [-sp * Math.sin(state.yaw), -sp * Math.cos(state.yaw), cp];
  const dist = 1.5 * extent;
  const position = centre.map((c, i) => c - fwd[i] * dist);
  if (state.perspective) {
    const fov = 2 * Math.atan(0.55 * extent / dist / state.zoom) * 180 / Math.PI;
    return { projection: 'perspective', position, look_at: centre, up, fov_deg: fov };
  }
  return { projection: 'orthographic', position, look_at: centre, up, height_mm: 1.05 * extent / state.zoom };
}

function hexToRgb(hex) {
  const n = parseInt(hex.slice(1), 16);
  return [(n >> 16 & 255) / 255, (n >> 8 & 255) / 255, (n & 255) / 255];
}

function scene(quality) {
  return {
    volume: state.volume, quality, client: clientId, width: SIZE, height: SIZE,
    camera: camera(),
    tissues: state.tissues.map((t, i) => ({ iso: t.iso, name: 'tissue ' + (i + 1), color: hexToRgb(t.color) })),
  };
}

function compositeBody(quality) {
  return {
    quality,
    tissues: state.tissues.map((t) => ({ color: hexToRgb(t.color), visible: t.visible })),
    light: state.light,
  };
}

// ---------------------------------------------------------------------------
// Rendering

function needsComposite() {
  return state.light !== null || state.tissues.some((t) => !t.visible);
}

function show(blob, seq) {
  if (seq < state.shown) return;  // an older answer arriving late
  state.shown = seq;
  const img = $('image');
  const old = img.src;
  img.src = URL.createObjectURL(blob);
  if (old.startsWith('blob:')) URL.revokeObjectURL(old);
}

async function requestRender(quality) {
  if (!state.info) return;
  const seq = ++state.seq;
  state.busy++;
  try {
    const r = await api('/renders', { method: 'POST', body: JSON.stringify(scene(quality)) });
    if (r.status === 204) return;  // superseded by our own newer request
    if (!r.ok) { fail((await r.json()).error); return; }
    const id = r.headers.get('X-Render-Id');
    const ms = r.headers.get('X-Render-Ms');
    const cache = r.headers.get('X-Cache');
    let blob = await r.blob();
    if (needsComposite()) {
      const c = await api('/renders/' + id + '/composite',
                          { method: 'POST', body: JSON.stringify(compositeBody(quality)) });
      if (!c.ok) { fail((await c.json()).error); return; }
      blob = await c.blob();
      state.composites++;
    }
    if (quality === 'still') { state.renderId = id; state.stillRenders++; } else { state.interactiveRenders++; }
    show(blob, seq);
    status(quality + ' ' + (cache === 'hit' ? 'cached' : Number(ms).toFixed(0) + ' ms'));
    refreshMetrics();
  } catch (err) {
    fail(err);
  } finally {
    state.busy--;
  }
}

async function recomposite() {
  if (!state.renderId) return;
  const seq = ++state.seq;
  state.busy++;
  try {
    const r = await api('/renders/' + state.renderId + '/composite',
                        { method: 'POST', body: JSON.stringify(compositeBody('still')) });
    if (!r.ok) { fail((await r.json()).error); return; }
    state.composites++;
    show(await r.blob(), seq);
    status('re-composited (no rays)');
    refreshMetrics();
  } catch (err) {
    fail(err);
  } finally {
    state.busy--;
  }
}

async function refreshMetrics() {
  try {
    const m = await apiJson('/metrics');
    $('metrics').textContent =
      `renders ${m.renders_total}, composites ${m.composites_total}\n` +
      `rays cast ${m.rays_cast_total}\n` +
      `render cache ${m.render_cache.hits} hits / ${m.render_cache.misses} misses, ` +
      `${(m.render_cache.bytes / 1048576).toFixed(1)} MB`;
  } catch (err) {
    fail(err);
  }
}

// ---------------------------------------------------------------------------
// Tissue panel: iso slider over the histogram, colour, visibility.

function drawHistogram(canvas) {
  const h = state.info.histogram, ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const logs = h.bins.map((b) => Math.log1p(b));
  const top = Math.max(...logs, 1);
  ctx.fillStyle = '#6a9';
  const w = canvas.width / logs.length;
  logs.forEach((l, i) => {
    const bh = canvas.height * l / top;
    ctx.fillRect(i * w, canvas.height - bh, Math.max(w - 0.5, 0.5), bh);
  });
}

let stillTimer = null;
function stillSoon() {
  clearTimeout(stillTimer);
  stillTimer = setTimeout(() => requestRender('still'), 250);
}

function renderTissues() {
  const box = $('tissues');
  box.innerHTML = '';
  const h = state.info.histogram;
  state.tissues.forEach((t, i) => {
    const el = $('tissue-template').content.firstElementChild.cloneNode(true);
    drawHistogram(el.querySelector('.hist'));
    const iso = el.querySelector('.iso');
    iso.min = h.min; iso.max = h.max; iso.value = t.iso;
    const label = el.querySelector('.iso-value');
    label.textContent = 'iso ' + Number(t.iso).toFixed(1);
    iso.addEventListener('input', () => {
      t.iso = Number(iso.value);
      label.textContent = 'iso ' + t.iso.toFixed(1);
      requestRender('interactive');
      stillSoon();
    });
    iso.addEventListener('change', () => {
      t.iso = Number(iso.value);
      label.textContent = 'iso ' + t.iso.toFixed(1);
      requestRender('still');
    });
    const color = el.querySelector('.color');
    color.value = t.color;
    color.addEventListener('input', () => { t.color = color.value; recomposite(); });
    const visible = el.querySelector('.visible');
    visible.checked = t.visible;
    visible.addEventListener('change', () => { t.visible = visible.checked; recomposite(); });
    el.querySelector('.remove').addEventListener('click', () => {
      if (state.tissues.length === 1) return;
      state.tissues.splice(i, 1);
      renderTissues();
      requestRender('still');
    });
    box.appendChild(el);
  });
}

// ---------------------------------------------------------------------------
// Interaction: drag to rotate, wheel to zoom, light pad, depth read-out.

function setupImage() {
  const img = $('image');
  let drag = null;
  img.addEventListener('pointerdown', (e) => {
    drag = { x: e.clientX, y: e.clientY, yaw: state.yaw, pitch: state.pitch };
    img.setPointerCapture(e.pointerId);
    img.classList.add('dragging');
  });
  img.addEventListener('pointermove', (e) => {
    if (!drag) { readDepth(e); return; }
    state.yaw = drag.yaw + (e.clientX - drag.x) * 0.01;
    state.pitch = Math.max(-1.45, Math.min(1.45, drag.pitch + (e.clientY - drag.y) * 0.01));
    requestRender('interactive');
  });
  const release = () => {
    if (!drag) return;
    drag = null;
    img.classList.remove('dragging');
    requestRender('still');
  };
  img.addEventListener('pointerup', release);
  img.addEventListener('pointercancel', release);
  img.addEventListener('wheel', (e) => {
    e.preventDefault();
    state.zoom = Math.max(0.2, Math.min(20, state.zoom * Math.exp(-e.deltaY * 0.001)));
    requestRender('interactive');
    stillSoon();
  }, { passive: false });
}

let depthPending = false;
async function readDepth(e) {
  if (!state.renderId || depthPending) return;
  const img = $('image'), rect = img.getBoundingClientRect();
  const x = Math.floor((e.clientX - rect.left) / rect.width * SIZE);
  const y = Math.floor((e.clientY - rect.top) / rect.height * SIZE);
  if (x < 0 || y < 0 || x >= SIZE || y >= SIZE) return;
  depthPending = true;
  try {
    const d = await apiJson(`/renders/${state.renderId}/depth?x=${x}&y=${y}`);
    $('readout').textContent = d.depth_mm === null ? `depth at (${x}, ${y}): no surface`
      : `depth at (${x}, ${y}): ${d.depth_mm.toFixed(2)} mm, LPS (${d.point.map((v) => v.toFixed(1)).join(', ')})`;
  } catch (err) {
    fail(err);
  } finally {
    depthPending = false;
  }
}

function drawLightPad() {
  const pad = $('light-pad'), ctx = pad.getContext('2d'), r = pad.width / 2;
  ctx.clearRect(0, 0, pad.width, pad.height);
  ctx.strokeStyle = '#666';
  ctx.beginPath(); ctx.arc(r, r, r - 1, 0, 2 * Math.PI); ctx.stroke();
  const l = state.light || [0, 0, 1];
  ctx.fillStyle = '#fd6';
  ctx.beginPath(); ctx.arc(r + l[0] * (r - 6), r - l[1] * (r - 6), 5, 0, 2 * Math.PI); ctx.fill();
  $('light-text').textContent = state.light ? 'light ' + state.light.map((v) => v.toFixed(2)).join(', ') : 'head light';
}

function setupLightPad() {
  const pad = $('light-pad');
  let down = false;
  const place = (e) => {
    const rect = pad.getBoundingClientRect();
    let x = ((e.clientX - rect.left) / rect.width) * 2 - 1, y = 1 - ((e.clientY - rect.top) / rect.height) * 2;
    const len = Math.hypot(x, y);
    if (len > 0.999) { x /= len / 0.999; y /= len / 0.999; }
    state.light = [x, y, Math.sqrt(Math.max(0, 1 - x * x - y * y))];
    drawLightPad();
    recomposite();
  };
  pad.addEventListener('pointerdown', (e) => { down = true; pad.setPointerCapture(e.pointerId); place(e); });
  pad.addEventListener('pointermove', (e) => { if (down) place(e); });
  pad.addEventListener('pointerup', () => { down = false; });
  pad.addEventListener('dblclick', () => { state.light = null; drawLightPad(); recomposite(); });
}

function setup() {
  $('volume').addEventListener('change', (e) => chooseVolume(e.target.value).catch(fail));
  $('add-tissue').addEventListener('click', () => {
    if (!state.info) return;
    const h = state.info.histogram;
    state.tissues.push({ iso: (h.min + h.max) / 2, color: '#c05050', visible: true });
    renderTissues();
    requestRender('still');
  });
  $('perspective').addEventListener('change', (e) => { state.perspective = e.target.checked; requestRender('still'); });
  $('reset-view').addEventListener('click', () => { resetView(); requestRender('still'); });
  setupImage();
  setupLightPad();
  drawLightPad();
  loadVolumes().catch(fail);
}

setup();
