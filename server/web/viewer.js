// isocast viewer: plain JavaScript (ES modules, no build step) over the
// JSON API under /v1.
//
// What goes where:
// - geometry (camera, iso-values, tissues added or removed, endoscope
//   moves): POST /v1/renders with the whole scene; "interactive" quality
//   (half size, fast PNG) while dragging, "still" on release;
// - look (colour, opacity, visibility, cut plane, light): POST
//   /v1/renders/{id}/composite on the last still render, which re-shades
//   its kept depth layers (rays only where the kept layers run out);
// - MPR / MIP / MinIP / CVP: POST /v1/projections.
// Every image request aborts the one still in flight (latest wins) and
// renders carry this viewer's client id, so the server drops our stale
// pending ones too. Requests of a volume name it in their path
// (/v1/volumes/{id}/...), so a balancer in front of several nodes sends them
// all to the node that holds it; when that node is gone, the next one
// answers a kept render's id with 404 "render_unknown" (and the volume with
// 409 while it loads there): the viewer renders the same scene again,
// without an error.
import { ApiError, Channel, api, apiJson, check, isAbort } from './api.js';
import { PLANES, add, boxRange, cameraBasis, endoscopeCamera, lightDirection, normalize,
         orbitCamera, orientation, scale, volumeFrame } from './camera.js';

// The rendered size (square): 512, or #size=N in the URL (64..2048).
const SIZE = Math.round(Math.max(64, Math.min(2048, Number(new URLSearchParams(location.hash.slice(1)).get('size')) || 512)));
const LAYERS = 2;        // depth layers kept per tissue: a cut or a see-through tissue reuses them
const MAX_TISSUES = 8;   // the service's default max_tissues
const clientId = 'viewer-' + Math.random().toString(36).slice(2, 10);

// The viewer's state; also what the browser test reads.
const state = window.isocastViewer = {
  volume: null, info: null, frame: null, mode: '3d',
  tissues: [],
  view: { yaw: 0, pitch: 0, zoom: 1, perspective: false },
  endo: { on: false, position: [0, 0, 0], yaw: 0, pitch: 0, fov: 120 },
  cut: { on: false, offset: 0, face: 'mpr' },
  light: { head: true, az: 0, el: 0 },
  mpr: { plane: 'axial', slice: 0 },
  window: { center: 0, width: 1 }, threshold: 0,
  renderId: null, renderedCamera: null, renderedLook: null, lookDirty: false,
  // counters and the last answer, for the status line and the tests
  stillRenders: 0, interactiveRenders: 0, interactiveAsked: 0, composites: 0, projections: 0,
  errors: [], busy: 0, timers: 0, seq: 0, shown: 0, last: null,
  rerenders: 0,  // renders made again after a render_unknown or a volume loading again
};

const $ = (id) => document.getElementById(id);
const imageChannel = new Channel();
let inflight = null;  // 'render' | 'composite' | 'projection' | null

// ---------------------------------------------------------------------------
// Messages

function status(text) { $('status').textContent = text; }

function fail(err) {
  const text = err instanceof ApiError ? err.describe() : String(err && err.message ? err.message : err);
  state.errors.push(text);
  $('error').textContent = 'error: ' + text;
  $('error').hidden = false;
  status('error');
}

function clearError() { $('error').hidden = true; $('error').textContent = ''; }

// The path of the chosen volume's requests.
function volumePath() { return '/volumes/' + encodeURIComponent(state.volume); }

// A kept render this server does not hold (another node answers, or it was
// evicted): 404 "render_unknown". The volume loading on the node that now
// answers: 409 naming "volume".
const renderUnknown = (err) => err instanceof ApiError && err.status === 404 && err.code === 'render_unknown';
const volumeLoading = (err) => err instanceof ApiError && err.status === 409 && err.field === 'volume';

// Renders the current scene again once the volume is ready (it may be
// loading on the node that answers now), without showing an error.
let recovering = false;
async function renderAgain() {
  state.renderId = null;
  if (recovering) return;
  recovering = true;
  state.rerenders++;
  state.busy++;
  try {
    if (!await waitReady(state.volume)) return;
  } catch (err) {
    fail(err);
    return;
  } finally {
    recovering = false;
    state.busy--;
  }
  refresh('still');
}

// ---------------------------------------------------------------------------
// Volumes: list, choose, wait for the load with a progress bar.

async function loadVolumes() {
  const list = await apiJson('/volumes');
  const select = $('volume');
  select.innerHTML = '';
  for (const v of list) {
    const o = document.createElement('option');
    o.value = v.id;
    o.textContent = v.name + (v.source && v.source !== 'phantom' ? ` (${v.source})` : '');
    select.appendChild(o);
  }
  const preferred = list.find((v) => v.id === 'head') || list[0];
  if (preferred) {
    select.value = preferred.id;
    await chooseVolume(preferred.id);
  }
}

// Polls volume `id` until it is ready (progress bar meanwhile): its info,
// or null when another volume was chosen meanwhile. Throws when it failed.
async function waitReady(id) {
  const path = volumePath();
  let info = await apiJson(path);
  while (info.status === 'loading' || info.status === 'unloaded') {
    showProgress(info.progress, info.stage);
    await new Promise((r) => setTimeout(r, 200));
    if (state.volume !== id) return null;  // another volume was chosen meanwhile
    info = await apiJson(path);
  }
  $('progress').hidden = true;
  if (state.volume !== id) return null;
  if (info.status !== 'ready') throw new Error(`volume "${id}" failed to load: ${info.error || info.status}`);
  return info;
}

function showProgress(fraction, stage) {
  const pct = Math.round(100 * Math.max(0, Math.min(1, fraction || 0)));
  $('progress').hidden = false;
  $('progress-bar').style.width = pct + '%';
  $('progress-text').textContent = `${stage || 'loading'} ${pct}%`;
}

async function chooseVolume(id) {
  state.volume = id;
  state.info = null;
  state.renderId = null;
  const info = await waitReady(id);
  if (!info) return;
  state.info = info;
  state.frame = volumeFrame(info);
  resetForVolume(info);
  clearError();
  status(`${info.name || id}: ${info.dims.join('×')}, ${info.modality || ''}`);
  refresh('still');
}

function resetForVolume(info) {
  const h = info.histogram;
  state.tissues = [{ iso: info.default_iso, color: '#e8dcc8', opacity: 1, visible: true }];
  state.window = info.window ? { center: info.window.center, width: info.window.width }
                             : { center: (h.min + h.max) / 2, width: Math.max(h.max - h.min, 1e-6) };
  state.threshold = info.default_iso;
  state.endo.position = state.frame.centre.slice();
  resetView();
  renderTissues();
  syncControls();
}

function resetView() {
  Object.assign(state.view, { yaw: 0, pitch: 0, zoom: 1 });
  if (state.frame) Object.assign(state.endo, { position: state.frame.centre.slice(), yaw: 0, pitch: 0 });
}

// ---------------------------------------------------------------------------
// Scenes: geometry (a render) and look (a re-composite).

function camera() {
  return state.endo.on ? endoscopeCamera(state.frame, state.endo) : orbitCamera(state.frame, state.view);
}

function hexToRgb(hex) {
  const n = parseInt(hex.slice(1), 16);
  return [(n >> 16 & 255) / 255, (n >> 8 & 255) / 255, (n & 255) / 255];
}

// The cut plane slides along the view axis; it removes what lies between
// it and the eye (its normal points towards the viewer).
function cutRange(cam) {
  return boxRange(state.frame, cameraBasis(cam).forward);
}

function cutPlanes(cam) {
  if (!state.cut.on) return [];
  const { forward } = cameraBasis(cam);
  const [lo, hi] = cutRange(cam);
  const mm = lo + (state.cut.offset + 1) / 2 * (hi - lo);
  return [{ point: add(state.frame.centre, scale(forward, mm)), normal: scale(forward, -1), face: state.cut.face }];
}

function lightJson(cam) {
  if (state.endo.on) return { type: 'point_at_eye' };
  if (state.light.head) return { type: 'head' };
  return { type: 'directional', direction: lightDirection(cam, state.light.az, state.light.el) };
}

// The changes JSON of a re-composite (render/scene_json.h apply_changes).
function look(cam) {
  return {
    tissues: state.tissues.map((t) => ({ color: hexToRgb(t.color), opacity: t.opacity, visible: t.visible })),
    cut_planes: cutPlanes(cam),
    light: lightJson(cam),
  };
}

function scene(quality, cam) {
  const l = look(cam);
  return {
    volume: state.volume, quality, client: clientId, width: SIZE, height: SIZE, camera: cam,
    tissues: state.tissues.map((t, i) => Object.assign({ iso: t.iso, name: 'tissue ' + (i + 1) }, l.tissues[i])),
    layers: LAYERS, light: l.light, cut_planes: l.cut_planes,
  };
}

// ---------------------------------------------------------------------------
// Image requests (latest wins on one channel).

function show(blob, seq) {
  if (seq < state.shown) return;  // an older answer arriving late
  state.shown = seq;
  const img = $('image');
  const old = img.src;
  img.src = URL.createObjectURL(blob);
  if (old.startsWith('blob:')) URL.revokeObjectURL(old);
}

// One image request: start (aborting the older one), fetch, show. True
// when it was answered (not aborted, superseded or refused).
async function imageRequest(kind, path, body, onAnswer) {
  const signal = imageChannel.start();
  const seq = ++state.seq;
  inflight = kind;
  state.busy++;
  let answered = false, again = false;
  try {
    // Interactive frames as JPEG (a fraction of the PNG's encode time and bytes), still ones lossless.
    const accept = body.quality === 'interactive' ? 'image/jpeg, image/png;q=0.5' : 'image/png';
    const r = await check(await api(path, { method: 'POST', json: body, signal, accept }));
    if (r.status === 204) return false;  // superseded by our own newer render
    const blob = await r.blob();
    answered = true;
    onAnswer(r);
    show(blob, seq);
    clearError();
    refreshMetrics();
  } catch (err) {
    if (renderUnknown(err) || volumeLoading(err)) again = true;
    else if (!isAbort(err)) fail(err);
  } finally {
    if (imageChannel.controller === null || imageChannel.controller.signal === signal) inflight = null;
    imageChannel.done(signal);
    state.busy--;
  }
  if (again) renderAgain();
  return answered;
}

function refresh(quality) {
  if (!state.info) return;
  if (state.mode === '3d') requestRender(quality);
  else requestProjection(quality);
}

async function requestRender(quality) {
  const cam = camera();
  const body = scene(quality, cam);
  const lookKey = JSON.stringify(look(cam));
  if (quality === 'still') state.lookDirty = false;  // this render carries the current look
  else state.interactiveAsked++;
  const answered = await imageRequest('render', volumePath() + '/renders', body, (r) => {
    const id = r.headers.get('X-Render-Id');
    if (quality === 'still') {
      state.stillRenders++;
      state.renderId = id;
      state.renderedCamera = cam;
      state.renderedLook = lookKey;
    } else {
      state.interactiveRenders++;
    }
    state.last = { kind: 'render', quality, renderId: id, cache: r.headers.get('X-Cache'),
                   ms: Number(r.headers.get('X-Render-Ms')) };
    status(`${quality} render ` + (state.last.cache === 'hit' ? '(cached)' : `${state.last.ms.toFixed(0)} ms`));
  });
  // The look changed while this still render was in flight: re-composite it.
  if (quality === 'still' && state.lookDirty && inflight === null) {
    state.lookDirty = false;
    if (answered && JSON.stringify(look(state.renderedCamera)) !== state.renderedLook) recomposite('still');
  }
}

// A look change: re-composite the last still render. While a render is in
// flight it carries the new look already (or, for a still render, is
// re-composited when it arrives if the look changed meanwhile).
function lookChanged(quality = 'still') {
  if (!state.info || state.mode !== '3d') return;
  if (inflight === 'render') { state.lookDirty = true; return; }
  if (!state.renderId) return;
  recomposite(quality);
}

async function recomposite(quality) {
  const cam = state.renderedCamera;  // light and cut plane relative to the stored view
  const changes = Object.assign(look(cam), { quality });
  const lookKey = JSON.stringify(look(cam));
  const id = state.renderId;
  await imageRequest('composite', `${volumePath()}/renders/${id}/composite`, changes, (r) => {
    state.composites++;
    if (quality === 'still') state.renderedLook = lookKey;
    state.last = { kind: 'composite', quality, renderId: id,
                   raysCast: Number(r.headers.get('X-Rays-Cast')),
                   ms: Number(r.headers.get('X-Composite-Ms')) };
    status(`re-composited in ${state.last.ms.toFixed(1)} ms, ${state.last.raysCast} rays re-cast`);
  });
}

// The projection JSON (render/projection_json.h) for the current mode.
function projectionBody(quality) {
  const body = { volume: state.volume, quality, mode: state.mode, width: SIZE, height: SIZE,
                 window: { center: state.window.center, width: state.window.width } };
  if (state.mode === 'mpr') {
    const n = PLANES[state.mpr.plane].normal;
    const [lo, hi] = boxRange(state.frame, n);
    const mm = lo + (state.mpr.slice + 1) / 2 * (hi - lo);
    // Pixels fit the box's larger in-plane side (5 % margin).
    const inPlane = [[1, 0, 0], [0, 1, 0], [0, 0, 1]].filter((a) => Math.abs(a[0] * n[0] + a[1] * n[1] + a[2] * n[2]) < 0.5);
    const side = Math.max(...inPlane.map((a) => { const r = boxRange(state.frame, a); return r[1] - r[0]; }));
    body.plane = { orientation: state.mpr.plane, point: add(state.frame.centre, scale(n, mm)),
                   pixel_mm: Math.max(1.05 * side / SIZE, 1e-3) };
    $('slice-text').textContent = ` ${mm.toFixed(1)} mm`;
  } else {
    body.camera = camera();
    if (state.mode === 'cvp') body.threshold = state.threshold;
  }
  return body;
}

async function requestProjection(quality) {
  const mode = state.mode;
  await imageRequest('projection', volumePath() + '/projections', projectionBody(quality), (r) => {
    state.projections++;
    state.last = { kind: 'projection', mode, quality, ms: Number(r.headers.get('X-Projection-Ms')) };
    status(`${mode.toUpperCase()} ` + (r.headers.get('X-Cache') === 'hit' ? '(cached)'
                                        : `${state.last.ms.toFixed(0)} ms`));
  });
}

// A still render shortly after the last interactive change (wheel, keys, iso slider).
let stillTimer = null;
function stillSoon() {
  if (stillTimer === null) state.timers++;
  clearTimeout(stillTimer);
  stillTimer = setTimeout(() => { stillTimer = null; state.timers--; refresh('still'); }, 300);
}

function interactive() {
  refresh('interactive');
  stillSoon();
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
// Tissue panel: iso slider over the histogram, colour, opacity, visibility.

function drawHistogram(canvas, iso) {
  const h = state.info.histogram, ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const logs = h.bins.map((b) => Math.log1p(b));
  const top = Math.max(...logs, 1);
  ctx.fillStyle = '#6a9';
  const w = canvas.width / logs.length;
  logs.forEach((l, i) => {
    const bh = (canvas.height - 12) * l / top;
    ctx.fillRect(i * w, canvas.height - 12 - bh, Math.max(w - 0.5, 0.5), bh);
  });
  // The iso-value's place on the histogram.
  const x = (iso - h.min) / Math.max(h.max - h.min, 1e-12) * canvas.width;
  ctx.fillStyle = '#fd6';
  ctx.fillRect(Math.round(x) - 1, 0, 2, canvas.height - 12);
}

function renderTissues() {
  const box = $('tissues');
  box.innerHTML = '';
  const h = state.info.histogram;
  state.tissues.forEach((t, i) => box.appendChild(tissueControls(t, i, h)));
  $('add-tissue').disabled = state.tissues.length >= MAX_TISSUES;
}

function tissueControls(t, i, h) {
  const el = $('tissue-template').content.firstElementChild.cloneNode(true);
  const hist = el.querySelector('.hist'), iso = el.querySelector('.iso'), value = el.querySelector('.iso-value');
  iso.min = h.min; iso.max = h.max; iso.value = t.iso;
  value.value = Number(t.iso).toFixed(1);
  drawHistogram(hist, t.iso);
  const setIso = (v) => { t.iso = v; value.value = v.toFixed(1); iso.value = v; drawHistogram(hist, v); };
  // Iso changes the geometry: a new render (interactive while sliding).
  iso.addEventListener('input', () => { setIso(Number(iso.value)); interactive(); });
  iso.addEventListener('change', () => { setIso(Number(iso.value)); refresh('still'); });
  value.addEventListener('change', () => {
    const v = Number(value.value);
    if (!Number.isFinite(v)) { fail(new Error(`tissues[${i}].iso: not a number`)); return; }
    setIso(v);
    refresh('still');
  });
  // Colour, opacity, visibility: re-composite only.
  const color = el.querySelector('.color');
  color.value = t.color;
  color.addEventListener('input', () => { t.color = color.value; lookChanged('still'); });
  const opacity = el.querySelector('.opacity');
  opacity.value = t.opacity;
  opacity.addEventListener('input', () => { t.opacity = Number(opacity.value); lookChanged('interactive'); });
  opacity.addEventListener('change', () => { t.opacity = Number(opacity.value); lookChanged('still'); });
  const visible = el.querySelector('.visible');
  visible.checked = t.visible;
  visible.addEventListener('change', () => { t.visible = visible.checked; lookChanged('still'); });
  const remove = el.querySelector('.remove');
  remove.disabled = state.tissues.length === 1;  // a scene needs a tissue
  remove.addEventListener('click', () => {
    state.tissues.splice(i, 1);
    renderTissues();
    refresh('still');
  });
  return el;
}

function addTissue() {
  if (!state.info || state.tissues.length >= MAX_TISSUES) return;
  const h = state.info.histogram;
  // CT: bone (400 HU) or see-through skin (-500 HU), whichever is not shown
  // yet; otherwise the middle of the range.
  const free = (iso) => h.min < iso && h.max > iso && state.tissues.every((t) => Math.abs(t.iso - iso) > 100);
  const tissue = free(400) ? { iso: 400, color: '#f0ead8', opacity: 1 }
    : free(-500) ? { iso: -500, color: '#c08060', opacity: 0.4 }
    : { iso: (h.min + h.max) / 2, color: '#c05050', opacity: 1 };
  state.tissues.push(Object.assign(tissue, { visible: true }));
  renderTissues();
  refresh('still');
}

// ---------------------------------------------------------------------------
// The other panels.

function syncControls() {
  const h = state.info ? state.info.histogram : { min: 0, max: 1 };
  $('threshold').min = h.min; $('threshold').max = h.max; $('threshold').value = state.threshold;
  $('threshold-text').textContent = ' ' + Number(state.threshold).toFixed(1);
  $('win-center').value = state.window.center;
  $('win-width').value = state.window.width;
  $('fov-text').textContent = state.endo.fov + '°';
  $('light-az').disabled = $('light-el').disabled = state.light.head || state.endo.on;
  $('head-light').disabled = state.endo.on;
  $('perspective').disabled = state.endo.on;
  $('light-text').textContent = state.endo.on ? 'point light at the eye (endoscopy)'
    : state.light.head ? 'light from the eye' : `light from azimuth ${state.light.az}°, elevation ${state.light.el}°`;
  $('camera-hint').textContent = state.endo.on
    ? 'W/S or ↑/↓ fly, A/D or ←/→ sideways, Q/E turn, drag to look around, wheel to fly.'
    : 'Drag the image to rotate, wheel to zoom. Double-click a surface to put the endoscope just behind it.';
  if (state.frame && state.mode === '3d') {
    const [lo, hi] = cutRange(camera());
    $('cut-text').textContent = ` ${(lo + (state.cut.offset + 1) / 2 * (hi - lo)).toFixed(1)} mm`;
  }
  for (const p of document.querySelectorAll('.panel[data-modes]'))
    p.hidden = !p.dataset.modes.split(' ').includes(state.mode);
  for (const b of document.querySelectorAll('#modes button'))
    b.classList.toggle('active', b.dataset.mode === state.mode);
}

function setMode(mode) {
  state.mode = mode;
  $('readout').textContent = mode === '3d' ? 'depth: –' : 'depth: only in the 3D view';
  syncControls();
  refresh('still');
}

function setupPanels() {
  $('add-tissue').addEventListener('click', addTissue);
  for (const b of document.querySelectorAll('#modes button'))
    b.addEventListener('click', () => setMode(b.dataset.mode));
  // Cut plane: a look change (re-composite).
  $('cut-on').addEventListener('change', (e) => { state.cut.on = e.target.checked; lookChanged('still'); });
  $('cut-face').addEventListener('change', (e) => { state.cut.face = e.target.value; lookChanged('still'); });
  $('cut-offset').addEventListener('input', (e) => {
    state.cut.offset = Number(e.target.value); syncControls(); lookChanged('interactive');
  });
  $('cut-offset').addEventListener('change', (e) => {
    state.cut.offset = Number(e.target.value); syncControls(); lookChanged('still');
  });
  // Light: a look change.
  $('head-light').addEventListener('change', (e) => { state.light.head = e.target.checked; syncControls(); lookChanged('still'); });
  for (const id of ['light-az', 'light-el']) {
    const key = id === 'light-az' ? 'az' : 'el';
    $(id).addEventListener('input', (e) => { state.light[key] = Number(e.target.value); syncControls(); lookChanged('interactive'); });
    $(id).addEventListener('change', (e) => { state.light[key] = Number(e.target.value); syncControls(); lookChanged('still'); });
  }
  // Camera: geometry (a render).
  $('perspective').addEventListener('change', (e) => { state.view.perspective = e.target.checked; refresh('still'); });
  $('reset-view').addEventListener('click', () => { resetView(); refresh('still'); });
  $('endoscopy').addEventListener('change', (e) => setEndoscopy(e.target.checked));
  $('fov').addEventListener('input', (e) => { state.endo.fov = Number(e.target.value); syncControls(); if (state.endo.on) interactive(); });
  // Projections.
  $('plane').addEventListener('change', (e) => { state.mpr.plane = e.target.value; refresh('still'); });
  $('slice').addEventListener('input', (e) => { state.mpr.slice = Number(e.target.value); interactive(); });
  $('slice').addEventListener('change', (e) => { state.mpr.slice = Number(e.target.value); refresh('still'); });
  const windowInput = () => {
    const c = Number($('win-center').value), w = Number($('win-width').value);
    if (!Number.isFinite(c) || !(w > 0)) { fail(new Error('window: centre must be a number and width > 0')); return; }
    state.window = { center: c, width: w };
    refresh('still');
  };
  $('win-center').addEventListener('change', windowInput);
  $('win-width').addEventListener('change', windowInput);
  $('threshold').addEventListener('input', (e) => { state.threshold = Number(e.target.value); syncControls(); interactive(); });
}

// Endoscopy: the camera goes inside the volume (at the orbit's centre,
// looking the same way), perspective with a wide field, light at the eye.
function setEndoscopy(on) {
  state.endo.on = on;
  if (on) Object.assign(state.endo, { position: state.frame.centre.slice(), yaw: state.view.yaw, pitch: state.view.pitch });
  syncControls();
  refresh('still');
}

// Double-click on a surface: the endoscope goes just behind it (3 % of the
// box diagonal along the pixel's ray), looking along that ray — e.g. into
// the lumen whose wall was hit.
async function placeEndoscope(e) {
  if (state.mode !== '3d' || state.endo.on || !state.renderId) return;
  const rect = $('image').getBoundingClientRect();
  const x = Math.floor((e.clientX - rect.left) / rect.width * SIZE);
  const y = Math.floor((e.clientY - rect.top) / rect.height * SIZE);
  if (x < 0 || y < 0 || x >= SIZE || y >= SIZE) return;
  try {
    const d = await apiJson(`${volumePath()}/renders/${state.renderId}/depth?x=${x}&y=${y}`);
    if (d.point === null) { status('no surface there to place the endoscope'); return; }
    const cam = state.renderedCamera;
    const dir = cam.projection === 'perspective' ? normalize(add(d.point, scale(cam.position, -1)))
                                                 : cameraBasis(cam).forward;
    const step = Math.max(0.03 * state.frame.extent, 2 * state.frame.spacing);
    Object.assign(state.endo, { on: true, position: add(d.point, scale(dir, step)),
                                yaw: Math.atan2(dir[0], dir[1]), pitch: Math.asin(Math.max(-1, Math.min(1, dir[2]))) });
    $('endoscopy').checked = true;
    syncControls();
    refresh('still');
  } catch (err) {
    if (renderUnknown(err)) renderAgain(); else fail(err);
  }
}

const FLY_KEYS = {
  w: [1, 0, 0], arrowup: [1, 0, 0], s: [-1, 0, 0], arrowdown: [-1, 0, 0],
  a: [0, -1, 0], arrowleft: [0, -1, 0], d: [0, 1, 0], arrowright: [0, 1, 0],
  q: [0, 0, -1], e: [0, 0, 1],
};

function fly(forwardSteps, sideSteps, turnSteps) {
  const step = state.frame.extent / 100;
  const o = orientation(state.endo.yaw, state.endo.pitch);
  state.endo.position = add(state.endo.position, add(scale(o.forward, forwardSteps * step), scale(o.right, sideSteps * step)));
  state.endo.yaw += turnSteps * 5 * Math.PI / 180;
}

function setupKeys() {
  window.addEventListener('keydown', (e) => {
    if (!state.endo.on || !state.info || e.ctrlKey || e.metaKey || e.altKey) return;
    const a = document.activeElement;  // typing into a field or moving a slider is not flying
    if (a && (a.tagName === 'SELECT' || a.tagName === 'TEXTAREA' || (a.tagName === 'INPUT' && a.type !== 'checkbox'))) return;
    const move = FLY_KEYS[e.key.toLowerCase()];
    if (!move) return;
    e.preventDefault();
    fly(...move);
    interactive();
  });
}

// ---------------------------------------------------------------------------
// The image: drag to rotate (shift: move the light), wheel to zoom, hover
// for the depth under the cursor.

function setupImage() {
  const img = $('image');
  let drag = null;
  img.addEventListener('pointerdown', (e) => {
    if (!state.info) return;
    img.focus();
    const lightDrag = e.shiftKey && state.mode === '3d' && !state.endo.on;
    const angles = state.endo.on ? state.endo : state.view;
    drag = { x: e.clientX, y: e.clientY, light: lightDrag, yaw: angles.yaw, pitch: angles.pitch,
             az: state.light.az, el: state.light.el };
    if (lightDrag) { state.light.head = false; $('head-light').checked = false; }
    img.setPointerCapture(e.pointerId);
    img.classList.add('dragging');
  });
  img.addEventListener('pointermove', (e) => {
    if (!drag) { readDepth(e); return; }
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (dx === 0 && dy === 0) return;
    drag.moved = true;
    if (drag.light) {
      state.light.az = Math.round(Math.max(-85, Math.min(85, drag.az + dx * 0.5)));
      state.light.el = Math.round(Math.max(-85, Math.min(85, drag.el - dy * 0.5)));
      $('light-az').value = state.light.az; $('light-el').value = state.light.el;
      syncControls();
      lookChanged('interactive');
      return;
    }
    if (state.mode === 'mpr') return;
    if (state.endo.on) {
      state.endo.yaw = drag.yaw + dx * 0.005;
      state.endo.pitch = Math.max(-1.45, Math.min(1.45, drag.pitch - dy * 0.005));
    } else {
      state.view.yaw = drag.yaw + dx * 0.01;
      state.view.pitch = Math.max(-1.45, Math.min(1.45, drag.pitch + dy * 0.01));
    }
    refresh('interactive');
  });
  const release = () => {
    if (!drag) return;
    const { light: wasLight, moved } = drag;
    drag = null;
    img.classList.remove('dragging');
    if (!moved) return;  // a click, not a drag
    if (wasLight) lookChanged('still');
    else if (state.mode !== 'mpr') refresh('still');
  };
  img.addEventListener('pointerup', release);
  img.addEventListener('pointercancel', release);
  img.addEventListener('dblclick', placeEndoscope);
  img.addEventListener('wheel', (e) => {
    e.preventDefault();
    if (!state.info) return;
    if (state.mode === 'mpr') {
      state.mpr.slice = Math.max(-1, Math.min(1, state.mpr.slice - Math.sign(e.deltaY) * 0.01));
      $('slice').value = state.mpr.slice;
    } else if (state.endo.on) {
      fly(-Math.sign(e.deltaY), 0, 0);
    } else {
      state.view.zoom = Math.max(0.2, Math.min(20, state.view.zoom * Math.exp(-e.deltaY * 0.001)));
    }
    interactive();
  }, { passive: false });
}

// Depth under the cursor, from the last still render (one request at a
// time; the latest cursor position is asked next).
let depthBusy = false, depthNext = null;
function readDepth(e) {
  if (state.mode !== '3d' || !state.renderId) return;
  const rect = $('image').getBoundingClientRect();
  const x = Math.floor((e.clientX - rect.left) / rect.width * SIZE);
  const y = Math.floor((e.clientY - rect.top) / rect.height * SIZE);
  if (x < 0 || y < 0 || x >= SIZE || y >= SIZE) return;
  depthNext = { x, y, id: state.renderId };
  pumpDepth();
}

async function pumpDepth() {
  if (depthBusy || !depthNext) return;
  const { x, y, id } = depthNext;
  depthNext = null;
  depthBusy = true;
  try {
    const d = await apiJson(`${volumePath()}/renders/${id}/depth?x=${x}&y=${y}`);
    $('readout').textContent = d.depth_mm === null ? `depth at (${x}, ${y}): no surface`
      : `depth at (${x}, ${y}): ${d.depth_mm.toFixed(2)} mm, tissue ${d.tissue + 1}, ` +
        `LPS (${d.point.map((v) => v.toFixed(1)).join(', ')})`;
  } catch (err) {
    if (renderUnknown(err)) renderAgain(); else fail(err);
  } finally {
    depthBusy = false;
  }
  pumpDepth();
}

// ---------------------------------------------------------------------------

function setup() {
  $('volume').addEventListener('change', (e) => chooseVolume(e.target.value).catch(fail));
  setupPanels();
  setupImage();
  setupKeys();
  syncControls();
  // For the browser test and the console.
  state.chooseVolume = (id) => chooseVolume(id).catch(fail);
  state.idle = () => state.busy === 0 && state.timers === 0 && !state.lookDirty;
  loadVolumes().catch(fail);
}

setup();
