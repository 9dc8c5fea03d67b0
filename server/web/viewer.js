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
import { add, boxRange, cameraBasis, dot, endoscopeCamera, lightDirection, normalize,
         orbitCamera, orientation, scale, volumeFrame } from './camera.js';
import { recent, setupBrowser } from './browser.js';
import { niceLength, obliquePlane, pixelToWorld, sideLabels, slicePlane } from './mpr.js';
import { GRID_VIEWS, setupGrid } from './grid.js';
import { drawOverlay } from './overlay.js';
import { readView, writeView } from './view_url.js';

// The rendered size (square): the image's place in the window at
// devicePixelRatio, or fixed by #size=N in the URL (64..2048).
const HASH = new URLSearchParams(location.hash.slice(1));
const FIXED_SIZE = HASH.get('size') ? Math.round(Math.max(64, Math.min(2048, Number(HASH.get('size')) || 512))) : 0;
let SIZE = FIXED_SIZE || 512;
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
  mpr: { plane: 'axial', slices: {}, zoom: 1, pan: [0, 0] },
  invert: false, measurements: [], probe: null, scaleBar: null, marker: null, labels: null,
  cross: null, crossAt: null,  // the linked crosshair: an LPS point, and where it shows in the MPR image
  slab: 0,  // MIP/MinIP/CVP slab thickness as a fraction of the box diagonal (0: the whole volume)
  sent: null,  // the last projection or render body sent (the tests read it)
  window: { center: 0, width: 1 }, threshold: 0,
  renderId: null, renderedCamera: null, renderedLook: null, lookDirty: false,
  // counters and the last answer, for the status line and the tests
  stillRenders: 0, interactiveRenders: 0, interactiveAsked: 0, composites: 0, projections: 0,
  errors: [], busy: 0, timers: 0, seq: 0, shown: 0, last: null,
  rerenders: 0,  // renders made again after a render_unknown or a volume loading again
  // The 2x2 layout (grid.js): per MPR view its zoom, pan, lengths, the last
  // body sent and how many were sent; `active`: the view whose plane cuts
  // the 3D view at the crosshair (when linkCut).
  grid: { on: false, active: 'axial', linkCut: true, zoom: {}, pan: {}, lengths: {}, keys: {}, sent: {},
          requests: {}, answered: {}, crossAt: {}, lines: {}, scaleBars: {}, labels: {}, measuring: null },
};
for (const v of GRID_VIEWS) { state.grid.requests[v] = 0; state.grid.answered[v] = 0; }

function resetGridViews() {
  for (const v of GRID_VIEWS) {
    state.grid.zoom[v] = 1;
    state.grid.pan[v] = [0, 0];
    state.grid.lengths[v] = [];
    state.grid.keys[v] = null;
  }
}
resetGridViews();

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
    const r = recent().find((x) => x.id === v.id);
    o.textContent = r ? r.label : v.name + (v.source && v.source !== 'phantom' ? ` (${v.source})` : '');
    select.appendChild(o);
  }
  const wanted = restore && restore.volume;
  if (wanted && !list.some((v) => v.id === wanted) && restore.source) {
    // Not held here (another node, a restart): load its source again.
    await apiJson('/volumes', { method: 'POST', json: restore.source });
    return loadVolumes();
  }
  const preferred = list.find((v) => v.id === wanted) || list.find((v) => v.id === 'head') || list[0];
  if (preferred) {
    select.value = preferred.id;
    await chooseVolume(preferred.id);
  } else {
    browser.show();
  }
}

// A volume opened in the study browser: listed, chosen.
async function openVolume(id, label, body) {
  const select = $('volume');
  let o = [...select.options].find((x) => x.value === id);
  if (!o) { o = document.createElement('option'); o.value = id; select.appendChild(o); }
  o.textContent = label;
  select.value = id;
  state.source = body;
  await chooseVolume(id);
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
  if (!state.source || state.sourceOf !== id) {
    const r = recent().find((x) => x.id === id);
    state.source = r ? r.body : null;
  }
  state.sourceOf = id;
  resetForVolume(info);
  if (restore && restore.volume === id) { applyView(restore); restore = null; }
  clearError();
  status(`${info.description || info.name || id}: ${info.dims.join('×')}, ${info.modality || ''}`);
  syncControls();
  refresh('still');
}

function resetForVolume(info) {
  const h = info.histogram;
  state.tissues = [{ iso: info.default_iso, color: '#e8dcc8', opacity: 1, visible: true }];
  state.window = info.window ? { center: info.window.center, width: info.window.width }
                             : { center: (h.min + h.max) / 2, width: Math.max(h.max - h.min, 1e-6) };
  state.threshold = info.default_iso;
  state.mpr = { plane: 'axial', slices: {}, zoom: 1, pan: [0, 0] };
  for (const v of ['axial', 'coronal', 'sagittal']) state.mpr.slices[v] = Math.floor(slicePlane(info, v, 0).count / 2);
  state.measurements = [];
  state.cross = null;
  resetGridViews();
  state.endo.on = false;  // a new volume opens in the orbit view
  $('endoscopy').checked = false;
  state.endo.position = state.frame.centre.slice();
  fillPresets(info);
  resetView();
  renderTissues();
  if (state.grid.on) grid.enter();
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
  if (state.grid.on && state.grid.linkCut && state.cross) {
    // The active MPR view's plane at the crosshair, its MPR face in the
    // views' window; the normal points to the eye, so the half towards the
    // viewer is removed and the face looks at the camera.
    let n = gridGeometry(state.grid.active).plane.normal;
    if (dot(n, cameraBasis(cam).forward) > 0) n = scale(n, -1);
    const w = state.window;
    return [{ point: state.cross.slice(), normal: n, face: 'mpr', window: [w.center - w.width / 2, w.center + w.width / 2] }];
  }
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
  state.sent = { kind, path, body };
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
  // The URL on still frames only (Chromium throttles history.replaceState
  // past 100 calls in 10 s; a drag's interactive frames end in a still one).
  if (quality === 'still') writeView(viewForUrl());
  drawOverlays();
  if (state.grid.on) { grid.refresh(quality); refresh3d(quality); return; }
  if (state.mode === '3d') requestRender(quality);
  else requestProjection(quality);
}

// What a render casts: camera, iso-values, size (a change needs a new render;
// anything else is a re-composite).
function geometryKey(cam) {
  return JSON.stringify({ cam, iso: state.tissues.map((t) => t.iso), size: SIZE, volume: state.volume });
}

// The 2x2 layout's 3D view: a render when the geometry changed (or the image
// shown is an interactive one), else a re-composite when the look did (the
// crosshair's cut plane, the window of its face).
function refresh3d(quality) {
  const cam = camera();
  if (!state.renderId || geometryKey(cam) !== state.renderedGeometry || (quality === 'still' && state.shownInteractive))
    requestRender(quality);
  else {
    const key = JSON.stringify(look(state.renderedCamera));
    if (key !== state.lookSent || (quality === 'still' && key !== state.renderedLook)) lookChanged(quality);
  }
}

async function requestRender(quality) {
  const cam = camera();
  const body = scene(quality, cam);
  const lookKey = JSON.stringify(look(cam));
  state.lookSent = lookKey;
  if (quality === 'still') state.lookDirty = false;  // this render carries the current look
  else state.interactiveAsked++;
  const answered = await imageRequest('render', volumePath() + '/renders', body, (r) => {
    const id = r.headers.get('X-Render-Id');
    if (quality === 'still') {
      state.stillRenders++;
      state.renderId = id;
      state.renderedCamera = cam;
      state.renderedLook = lookKey;
      state.renderedGeometry = geometryKey(cam);
    } else {
      state.interactiveRenders++;
    }
    state.shownInteractive = quality === 'interactive';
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
  state.lookSent = lookKey;
  const id = state.renderId;
  await imageRequest('composite', `${volumePath()}/renders/${id}/composite`, changes, (r) => {
    state.composites++;
    state.shownInteractive = false;
    if (quality === 'still') state.renderedLook = lookKey;
    state.last = { kind: 'composite', quality, renderId: id,
                   raysCast: Number(r.headers.get('X-Rays-Cast')),
                   ms: Number(r.headers.get('X-Composite-Ms')) };
    status(`re-composited in ${state.last.ms.toFixed(1)} ms, ${state.last.raysCast} rays re-cast`);
  });
}

// The MPR plane shown: the chosen view's slice along the volume's own index
// axis, centred on the slice (plus the pan, mm along right and up), pixels
// fitting the box's larger in-plane side (5 % margin) at zoom 1.
function planeOf(view, index) {
  if (view === 'oblique' && state.mpr.oblique)
    return obliquePlane(state.frame, state.mpr.oblique, state.frame.spacing, index);
  return slicePlane(state.info, view === 'oblique' ? 'axial' : view, index);
}

function geometryOf(view, zoom, pan) {
  const plane = planeOf(view, state.mpr.slices[view]);
  const side = 2 * Math.max(plane.halfWidth, plane.halfHeight, 1e-3);
  const pixelMm = 1.05 * side / SIZE / zoom;
  const point = add(plane.centre, add(scale(plane.right, pan[0]), scale(plane.up, pan[1])));
  return { plane, point, pixelMm, size: SIZE };
}

function mprGeometry() { return geometryOf(state.mpr.plane, state.mpr.zoom, state.mpr.pan); }

// A view of the 2x2 layout: its own zoom and pan.
function gridGeometry(view) { return geometryOf(view, state.grid.zoom[view], state.grid.pan[view]); }

// The MPR projection JSON (render/projection_json.h) of geometry g.
function mprBody(g, quality) {
  return { volume: state.volume, quality, mode: 'mpr', width: SIZE, height: SIZE,
           window: { center: state.window.center, width: state.window.width },
           plane: { orientation: 'oblique', normal: g.plane.normal, up: g.plane.up, point: g.point,
                    pixel_mm: Math.max(g.pixelMm, 1e-4) } };
}

// The projection JSON (render/projection_json.h) for the current mode.
function projectionBody(quality) {
  if (state.mode === 'mpr') return mprBody(mprGeometry(), quality);
  const body = { volume: state.volume, quality, mode: state.mode, width: SIZE, height: SIZE,
                 window: { center: state.window.center, width: state.window.width } };
  body.camera = camera();
  if (state.mode === 'cvp') body.threshold = state.threshold;
  if (state.slab > 0) {
    // A slab of that thickness around the box's centre, in mm along the rays.
    const d = dot(add(state.frame.centre, scale(body.camera.position, -1)), cameraBasis(body.camera).forward);
    const t = state.slab * state.frame.extent;
    body.slab = { near: Math.max(0, d - t / 2), far: d + t / 2 };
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
  if (!$('dev').checked) return;  // the developer counters, behind their toggle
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

// CT window presets (width / level in HU), as radiology viewers offer them.
const CT_WINDOWS = [
  ['brain', 80, 40], ['subdural', 200, 75], ['soft tissue', 400, 40], ['lung', 1500, -600],
  ['liver', 150, 90], ['bone', 2500, 480],
];

function fillPresets(info) {
  const select = $('wl-preset');
  select.innerHTML = '';
  const add = (value, text) => { const o = document.createElement('option'); o.value = value; o.textContent = text; select.appendChild(o); };
  add('', 'custom');
  if (info.window) add('dicom', `DICOM default (W ${info.window.width} L ${info.window.center})`);
  add('range', 'data range');
  for (const [name, w, l] of CT_WINDOWS) add(name, `${name} (W ${w} L ${l})`);
  select.value = info.window ? 'dicom' : 'range';
}

function windowPreset(name) {
  const h = state.info.histogram;
  if (name === 'dicom' && state.info.window) return { center: state.info.window.center, width: state.info.window.width };
  if (name === 'range') return { center: (h.min + h.max) / 2, width: Math.max(h.max - h.min, 1e-6) };
  const p = CT_WINDOWS.find((x) => x[0] === name);
  return p ? { center: p[2], width: p[1] } : null;
}

// Tissue presets for the 3D view (iso, colour, opacity; editable after) and
// MRA vessels as a closest vessel projection (Bosma 2000, ch. 3.3.2).
const TISSUE_PRESETS = {
  skin: { tissues: [{ iso: -500, color: '#e8c0a0', opacity: 1 }] },
  bone: { tissues: [{ iso: 300, color: '#f0ead8', opacity: 1 }] },
  'skin + bone': { tissues: [{ iso: -500, color: '#e8c0a0', opacity: 0.3 }, { iso: 300, color: '#f0ead8', opacity: 1 }] },
  'CTA vessels': { tissues: [{ iso: 150, color: '#d02020', opacity: 1 }, { iso: 500, color: '#f0ead8', opacity: 0.4 }] },
  'MRA vessels': { cvp: 0.9 },  // the 90th value percentile as the CVP threshold
};

function percentile(h, q) {
  const total = h.bins.reduce((a, b) => a + b, 0);
  let run = 0;
  for (let i = 0; i < h.bins.length; ++i) {
    run += h.bins[i];
    if (run >= q * total) return h.min + (i + 1) / h.bins.length * (h.max - h.min);
  }
  return h.max;
}

function applyTissuePreset(name) {
  const p = TISSUE_PRESETS[name];
  if (!p || !state.info) return;
  const h = state.info.histogram;
  if (p.cvp) {
    state.threshold = percentile(h, p.cvp);
    setMode('cvp');
    return;
  }
  state.tissues = p.tissues.filter((t) => t.iso > h.min && t.iso < h.max).map((t) => Object.assign({ visible: true }, t));
  if (!state.tissues.length) state.tissues = [{ iso: state.info.default_iso, color: '#e8dcc8', opacity: 1, visible: true }];
  renderTissues();
  if (state.mode !== '3d') setMode('3d'); else refresh('still');
}

function syncControls() {
  const h = state.info ? state.info.histogram : { min: 0, max: 1 };
  $('threshold').min = h.min; $('threshold').max = h.max; $('threshold').value = state.threshold;
  $('threshold-text').textContent = ' ' + Number(state.threshold).toFixed(1);
  $('win-center').value = +state.window.center.toFixed(2);
  $('win-width').value = +state.window.width.toFixed(2);
  $('wl-text').textContent = `W ${state.window.width.toFixed(0)} L ${state.window.center.toFixed(0)}`;
  $('image').classList.toggle('inverted', state.invert && state.mode !== '3d');
  $('invert').checked = state.invert;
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
  if (state.info) {
    const g = mprGeometry();
    $('slice').max = g.plane.count - 1;
    $('slice').value = g.plane.index;
    $('plane').value = state.mpr.plane;
    $('slice-text').textContent = ` ${g.plane.index + 1} / ${g.plane.count}`;
  }
  for (const p of document.querySelectorAll('.panel[data-modes]')) {
    const modes = p.dataset.modes.split(' ');
    p.hidden = !(modes.includes(state.mode) || (state.grid.on && modes.includes('grid')));
  }
  for (const b of document.querySelectorAll('#modes button[data-mode]'))
    b.classList.toggle('active', b.dataset.mode === state.mode && !state.grid.on);
  $('layout-grid').classList.toggle('active', state.grid.on);
  $('link-cut').checked = state.grid.linkCut;
  // The crosshair's plane replaces the cut plane panel's while linked.
  const linked = state.grid.on && state.grid.linkCut;
  for (const id of ['cut-on', 'cut-face', 'cut-offset']) $(id).disabled = linked;
  $('metrics-panel').hidden = !$('dev').checked;
  $('slab').value = state.slab;
  $('slab-text').textContent = state.slab > 0 && state.frame ? ` ${(state.slab * state.frame.extent).toFixed(0)} mm` : ' whole';
  if (grid && state.grid.on && state.info) grid.draw();
}

function setMode(mode) {
  if (state.grid.on) setLayout(false, false);
  state.mode = mode;
  $('readout').textContent = mode === '3d' ? 'depth: –' : mode === 'mpr' ? 'value: –' : '';
  syncControls();
  refresh('still');
}

// The 2x2 layout on or off (G): the 3D view beside the three MPR views,
// linked by the crosshair; `again`: refresh at once.
function setLayout(on, again = true) {
  if (on) state.mode = '3d';
  grid.show(on);
  fitImage();
  syncControls();
  if (again) refresh('still');
}

function setWindow(w, preset = '') {
  state.window = { center: w.center, width: Math.max(w.width, 1) };
  $('wl-preset').value = preset;
  syncControls();
}

// One slice along the view's index axis (wheel notch, Page Up/Down).
function moveSlice(steps, quality = 'still') {
  const g = mprGeometry();
  const next = Math.max(0, Math.min(g.plane.count - 1, g.plane.index + steps));
  if (next === g.plane.index) return;
  state.mpr.slices[state.mpr.plane] = next;
  state.measurements = [];
  syncControls();
  if (quality === 'still') refresh('still'); else interactive();
}

// A view chosen: with a crosshair point, the slice through it (the views
// are linked by that point).
function chooseView(view) {
  state.mpr.plane = view;
  state.mpr.pan = [0, 0];
  state.measurements = [];
  if (state.cross) {
    const p0 = planeOf(view, 0), p1 = planeOf(view, 1);
    const along = p1.position - p0.position;
    if (Math.abs(along) > 1e-9) state.mpr.slices[view] = Math.round((dot(state.cross, p0.normal) - p0.position) / along);
  }
  syncControls();
  refresh('still');
}

// Oblique MPR from the 3D view's cut plane (or, without a cut, the plane
// through the centre facing the camera): the grey values the cut face
// shows, looked at as in 3D, with the same up.
function mprOfCut() {
  const cam = state.renderedCamera || camera();
  const b = cameraBasis(cam);
  const cut = cutPlanes(cam)[0];
  state.mpr.oblique = { normal: b.forward, up: b.up, point: cut ? cut.point : state.frame.centre.slice() };
  state.mpr.slices.oblique = obliquePlane(state.frame, state.mpr.oblique, state.frame.spacing, NaN).start;
  state.mpr.pan = [0, 0];
  state.mpr.plane = 'oblique';
  state.measurements = [];
  setMode('mpr');
}

function zoomMpr(factor) {
  state.mpr.zoom = Math.max(0.25, Math.min(32, state.mpr.zoom * factor));
  interactive();
}

function setupPanels() {
  $('add-tissue').addEventListener('click', addTissue);
  for (const b of document.querySelectorAll('#modes button[data-mode]'))
    b.addEventListener('click', () => setMode(b.dataset.mode));
  $('layout-grid').addEventListener('click', () => setLayout(!state.grid.on));
  $('link-cut').addEventListener('change', (e) => { state.grid.linkCut = e.target.checked; syncControls(); refresh('still'); });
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
  $('reset-view').addEventListener('click', () => { resetView(); state.mpr.zoom = 1; state.mpr.pan = [0, 0]; refresh('still'); });
  $('endoscopy').addEventListener('change', (e) => setEndoscopy(e.target.checked));
  $('fov').addEventListener('input', (e) => { state.endo.fov = Number(e.target.value); syncControls(); if (state.endo.on) interactive(); });
  // Projections.
  $('plane').addEventListener('change', (e) => (e.target.value === 'oblique' ? mprOfCut() : chooseView(e.target.value)));
  $('cut-mpr').addEventListener('click', mprOfCut);
  $('slab').addEventListener('change', (e) => { state.slab = Number(e.target.value); syncControls(); refresh('still'); });
  $('slab').addEventListener('input', (e) => { state.slab = Number(e.target.value); syncControls(); interactive(); });
  $('slice').addEventListener('input', (e) => { moveSlice(Number(e.target.value) - mprGeometry().plane.index, 'interactive'); });
  $('slice').addEventListener('change', (e) => {
    state.mpr.slices[state.mpr.plane] = Number(e.target.value); state.measurements = []; syncControls(); refresh('still');
  });
  const windowInput = () => {
    const c = Number($('win-center').value), w = Number($('win-width').value);
    if (!Number.isFinite(c) || !(w > 0)) { fail(new Error('window: centre must be a number and width > 0')); return; }
    setWindow({ center: c, width: w });
    refresh('still');
  };
  $('win-center').addEventListener('change', windowInput);
  $('win-width').addEventListener('change', windowInput);
  $('wl-preset').addEventListener('change', (e) => {
    const w = windowPreset(e.target.value);
    if (!w) return;
    setWindow(w, e.target.value);
    refresh('still');
  });
  $('invert').addEventListener('change', (e) => { state.invert = e.target.checked; syncControls(); writeView(viewForUrl()); });
  $('threshold').addEventListener('input', (e) => { state.threshold = Number(e.target.value); syncControls(); interactive(); });
  $('tissue-preset').addEventListener('change', (e) => { applyTissuePreset(e.target.value); e.target.value = ''; });
  $('dev').addEventListener('change', () => { syncControls(); if ($('dev').checked) refreshMetrics(); });
  $('help-button').addEventListener('click', () => toggleHelp());
  $('help-close').addEventListener('click', () => toggleHelp(false));
  $('clear-measurements').addEventListener('click', () => { state.measurements = []; drawOverlays(); });
}

function toggleHelp(on) {
  $('help').hidden = on === undefined ? !$('help').hidden : !on;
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
    const a = document.activeElement;  // typing into a field or moving a slider is not a shortcut
    if (a && (a.tagName === 'SELECT' || a.tagName === 'TEXTAREA' || (a.tagName === 'INPUT' && a.type !== 'checkbox'))) return;
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key === '?') { toggleHelp(); e.preventDefault(); return; }
    if (e.key === 'Escape') {
      toggleHelp(false);
      $('browser').hidden = true;
      state.measurements = [];
      for (const v of GRID_VIEWS) state.grid.lengths[v] = [];
      drawOverlays();
      return;
    }
    if (!state.info) return;
    if (grid.handleKey(e)) return;
    if (e.key === 'g') { setLayout(!state.grid.on); return; }
    if (e.key === 'i' && (state.mode !== '3d' || state.grid.on)) { state.invert = !state.invert; syncControls(); writeView(viewForUrl()); return; }
    if (state.mode === 'mpr') {
      const steps = { PageDown: 1, PageUp: -1, ArrowDown: 1, ArrowUp: -1 }[e.key];
      if (steps) { e.preventDefault(); moveSlice(steps); return; }
      if (e.key === '+' || e.key === '=') { zoomMpr(1.25); return; }
      if (e.key === '-') { zoomMpr(0.8); return; }
      const view = { a: 'axial', c: 'coronal', s: 'sagittal' }[e.key];
      if (view) chooseView(view);
      return;
    }
    if (!state.endo.on) return;
    const move = FLY_KEYS[e.key.toLowerCase()];
    if (!move) return;
    e.preventDefault();
    fly(...move);
    interactive();
  });
}

// ---------------------------------------------------------------------------
// The image. 3D: drag to rotate (shift: move the light), wheel to zoom,
// hover for the depth. MPR (and the other projections): right button or
// Ctrl + left drags the window (horizontal: width, vertical: level, as
// Cornerstone's WindowLevelTool, by range/1024 per pixel); MPR: left drag
// measures a length, middle drag pans, wheel moves one slice a notch
// (Shift + wheel zooms), hover reads the value.

// The pointer in image pixels (continuous: 0 .. SIZE across the image).
function imagePoint(e) {
  const rect = $('image').getBoundingClientRect();
  return [(e.clientX - rect.left) / rect.width * SIZE, (e.clientY - rect.top) / rect.height * SIZE];
}

// The LPS point of an image position in the shown MPR plane.
function mprWorld(g, u, v) {
  return pixelToWorld(g.plane, g.point, g.pixelMm, g.size, g.size, u - 0.5, v - 0.5);
}

function setupImage() {
  const img = $('image');
  let drag = null;
  img.addEventListener('contextmenu', (e) => e.preventDefault());
  img.addEventListener('load', () => drawOverlays());
  // Touch: one finger drags as the left button, two pinch to zoom (the
  // distance's ratio), 3D and MPR alike.
  const touches = new Map();
  let pinch = null;
  const spread = () => { const [a, b] = [...touches.values()]; return Math.hypot(a[0] - b[0], a[1] - b[1]); };
  img.addEventListener('pointerdown', (e) => {
    if (!state.info) return;
    img.focus();
    e.preventDefault();
    if (e.pointerType === 'touch') {
      touches.set(e.pointerId, [e.clientX, e.clientY]);
      if (touches.size === 2) {
        drag = null;  // the first finger's drag becomes the pinch
        pinch = { d: Math.max(spread(), 1), zoom: state.mode === 'mpr' ? state.mpr.zoom : state.view.zoom, moved: false };
        img.setPointerCapture(e.pointerId);
        return;
      }
      if (touches.size > 2) return;
    }
    const grey = state.mode !== '3d';
    let kind = 'rotate';
    if (grey && (e.button === 2 || (e.button === 0 && e.ctrlKey))) kind = 'window';
    else if (state.mode === 'mpr' && e.button === 1) kind = 'pan';
    else if (state.mode === 'mpr' && e.button === 0) kind = 'length';
    else if (state.mode === '3d' && e.shiftKey && !state.endo.on) kind = 'light';
    else if (e.button !== 0) return;
    const angles = state.endo.on ? state.endo : state.view;
    drag = { kind, x: e.clientX, y: e.clientY, yaw: angles.yaw, pitch: angles.pitch,
             az: state.light.az, el: state.light.el, window: Object.assign({}, state.window),
             pan: state.mpr.pan.slice(), start: imagePoint(e), g: state.mode === 'mpr' ? mprGeometry() : null };
    if (kind === 'light') { state.light.head = false; $('head-light').checked = false; }
    img.setPointerCapture(e.pointerId);
    img.classList.add('dragging');
  });
  img.addEventListener('pointermove', (e) => {
    if (touches.has(e.pointerId)) touches.set(e.pointerId, [e.clientX, e.clientY]);
    if (pinch && touches.size === 2) {
      const z = pinch.zoom * spread() / pinch.d;
      if (state.mode === 'mpr') state.mpr.zoom = Math.max(0.25, Math.min(32, z));
      else state.view.zoom = Math.max(0.2, Math.min(20, z));
      pinch.moved = true;
      refresh('interactive');
      return;
    }
    if (!drag) { readDepth(e); readValue(e); return; }
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (dx === 0 && dy === 0) return;
    drag.moved = true;
    const rect = img.getBoundingClientRect();
    const perCss = SIZE / rect.width;  // image pixels per CSS pixel
    switch (drag.kind) {
      case 'light':
        state.light.az = Math.round(Math.max(-85, Math.min(85, drag.az + dx * 0.5)));
        state.light.el = Math.round(Math.max(-85, Math.min(85, drag.el - dy * 0.5)));
        $('light-az').value = state.light.az; $('light-el').value = state.light.el;
        syncControls();
        lookChanged('interactive');
        return;
      case 'window': {
        const h = state.info.histogram;
        const k = Math.max((h.max - h.min) / 1024, 0.01);
        setWindow({ center: drag.window.center + dy * k, width: drag.window.width + dx * k });
        refresh('interactive');
        return;
      }
      case 'pan':
        state.mpr.pan = [drag.pan[0] - dx * perCss * drag.g.pixelMm, drag.pan[1] + dy * perCss * drag.g.pixelMm];
        refresh('interactive');
        return;
      case 'length': {
        const end = imagePoint(e);
        const a = mprWorld(drag.g, ...drag.start), b = mprWorld(drag.g, ...end);
        drag.line = { from: drag.start, to: end, mm: Math.hypot(...add(b, scale(a, -1))) };
        state.measuring = drag.line;
        drawOverlays();
        return;
      }
      default:
        if (state.mode === 'mpr') return;
        if (state.endo.on) {
          state.endo.yaw = drag.yaw + dx * 0.005;
          state.endo.pitch = Math.max(-1.45, Math.min(1.45, drag.pitch - dy * 0.005));
        } else {
          state.view.yaw = drag.yaw + dx * 0.01;
          state.view.pitch = Math.max(-1.45, Math.min(1.45, drag.pitch + dy * 0.01));
        }
        refresh('interactive');
    }
  });
  const release = (e) => {
    touches.delete(e.pointerId);
    if (pinch) {
      if (touches.size < 2) {
        if (pinch.moved) refresh('still');
        pinch = null;
      }
      return;
    }
    if (!drag) return;
    const { kind, moved, line, start, g } = drag;
    drag = null;
    state.measuring = null;
    img.classList.remove('dragging');
    if (!moved) {  // a click, not a drag: in MPR it places the crosshair
      if (kind === 'length' && g) { state.cross = mprWorld(g, ...start); drawOverlays(); writeView(viewForUrl()); }
      return;
    }
    if (kind === 'light') lookChanged('still');
    else if (kind === 'length') {
      if (line) state.measurements.push(line);
      drawOverlays();
      $('measure-text').textContent = line ? `length ${line.mm.toFixed(1)} mm` : '';
    } else if (kind !== 'rotate' || state.mode !== 'mpr') refresh('still');
  };
  img.addEventListener('pointerup', release);
  img.addEventListener('pointercancel', release);
  img.addEventListener('dblclick', placeEndoscope);
  let wheelRest = 0;
  img.addEventListener('wheel', (e) => {
    e.preventDefault();
    if (!state.info) return;
    if (state.mode === 'mpr') {
      const dy = e.deltaMode === 1 ? e.deltaY * 33 : e.deltaMode === 2 ? e.deltaY * 800 : e.deltaY;
      if (e.shiftKey) { zoomMpr(Math.exp(-dy * 0.002)); return; }
      // One notch (100 pixels in Chromium, 3 lines elsewhere) is one slice;
      // small trackpad deltas add up to one.
      wheelRest += dy;
      const steps = Math.abs(wheelRest) >= 50 ? Math.sign(wheelRest) * Math.max(1, Math.floor(Math.abs(wheelRest) / 100)) : 0;
      if (!steps) return;
      wheelRest = 0;
      moveSlice(steps, 'interactive');
      return;
    }
    if (state.endo.on) {
      fly(-Math.sign(e.deltaY), 0, 0);
    } else {
      state.view.zoom = Math.max(0.2, Math.min(20, state.view.zoom * Math.exp(-e.deltaY * 0.001)));
    }
    interactive();
  }, { passive: false });
}

// The value under the cursor in MPR (GET /v1/volumes/{id}/value: the
// nearest sample, HU for CT); one request at a time, the latest next.
let valueBusy = false, valueNext = null;
function readValue(e) {
  if (state.mode !== 'mpr' || !state.info) return;
  probeAt(mprGeometry(), ...imagePoint(e));
}

// The value at image position (u, v) of MPR geometry g, shown in the read-out.
function probeAt(g, u, v) {
  if (!state.info || u < 0 || v < 0 || u >= SIZE || v >= SIZE) return;
  valueNext = { px: [Math.floor(u), Math.floor(v)], point: pixelToWorld(g.plane, g.point, g.pixelMm, SIZE, SIZE, Math.floor(u), Math.floor(v)) };
  pumpValue();
}

async function pumpValue() {
  if (valueBusy || !valueNext) return;
  const { px, point } = valueNext;
  valueNext = null;
  valueBusy = true;
  try {
    const q = point.map((c, i) => `${'xyz'[i]}=${c.toFixed(3)}`).join('&');
    const d = await apiJson(`${volumePath()}/value?${q}`);
    const unit = state.info.modality === 'CT' ? ' HU' : '';
    state.probe = { px, point: d.point, value: d.value, index: d.index };
    $('readout').textContent = d.value === null ? `value at (${px.join(', ')}): outside the volume`
      : `value at (${px.join(', ')}): ${Number(d.value.toFixed(1))}${unit}, voxel [${d.index.join(', ')}], ` +
        `LPS (${d.point.map((c) => c.toFixed(1)).join(', ')})`;
  } catch (err) {
    fail(err);
  } finally {
    valueBusy = false;
  }
  pumpValue();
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
      : `depth at (${x}, ${y}): ${d.depth_mm.toFixed(2)} mm, tissue ${d.tissue + 1}` +
        (state.tissues[d.tissue] ? ` (iso ${Number(state.tissues[d.tissue].iso.toFixed(1))})` : '') + ', ' +
        `LPS (${d.point.map((v) => v.toFixed(1)).join(', ')})`;
  } catch (err) {
    if (renderUnknown(err)) renderAgain(); else fail(err);
  } finally {
    depthBusy = false;
  }
  pumpDepth();
}

// ---------------------------------------------------------------------------
// Overlays: orientation labels, slice, window, scale bar and lengths (MPR);
// the orientation marker and scale bar (3D).

function drawOverlays() {
  const canvas = $('overlay'), img = $('image');
  const rect = img.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const cw = Math.max(1, Math.round(rect.width * dpr)), ch = Math.max(1, Math.round(rect.height * dpr));
  if (canvas.width !== cw || canvas.height !== ch) { canvas.width = cw; canvas.height = ch; }
  canvas.style.width = rect.width + 'px';
  canvas.style.height = rect.height + 'px';
  const labels = $('labels');
  labels.hidden = state.mode !== 'mpr' || !state.info;
  const o = { mode: state.mode, scale: cw / SIZE, size: SIZE, lines: [] };
  if (state.info && state.mode === 'mpr') {
    const g = mprGeometry();
    state.labels = sideLabels(g.plane);
    for (const side of ['left', 'right', 'top', 'bottom']) $('label-' + side).textContent = state.labels[side];
    const coord = { axial: 'z', coronal: 'y', sagittal: 'x', oblique: 'along the normal' }[state.mpr.plane];
    $('slice-info').textContent = `${g.plane.index + 1}/${g.plane.count} · ${coord} ${g.plane.location.toFixed(1)} mm`;
    $('slice-info').title = `${state.mpr.plane} slice ${g.plane.index + 1} of ${g.plane.count}, ` +
      `${g.plane.position.toFixed(1)} mm along the normal, ${g.plane.step.toFixed(3)} mm apart`;
    $('wl-info').textContent = `W ${state.window.width.toFixed(0)} L ${state.window.center.toFixed(0)}`;
    const mm = niceLength(0.25 * SIZE * g.pixelMm);
    state.scaleBar = { mm, px: mm / g.pixelMm, pixelMm: g.pixelMm };
    o.lines = state.measurements.concat(state.measuring ? [state.measuring] : []);
    // The crosshair where its point lies on this slice (within half a step).
    state.crossAt = null;
    if (state.cross) {
      const d = add(state.cross, scale(g.point, -1));
      if (Math.abs(dot(d, g.plane.normal)) <= g.plane.step / 2 + 1e-6)
        state.crossAt = [SIZE / 2 + dot(d, g.plane.right) / g.pixelMm, SIZE / 2 - dot(d, g.plane.up) / g.pixelMm];
    }
    o.cross = state.crossAt;
  } else if (state.info && state.mode === '3d') {
    const cam = camera();
    const b = cameraBasis(cam);
    state.marker = {};
    for (const [name, axis] of [['L', [1, 0, 0]], ['P', [0, 1, 0]], ['S', [0, 0, 1]]])
      state.marker[name] = [dot(axis, b.right), -dot(axis, b.up)];
    if (cam.projection === 'orthographic') {
      const pixelMm = cam.height_mm / SIZE;
      const mm = niceLength(0.25 * SIZE * pixelMm);
      state.scaleBar = { mm, px: mm / pixelMm, pixelMm };
    } else {
      state.scaleBar = null;  // no single scale in perspective
    }
    o.marker = state.marker;
  } else {
    state.scaleBar = null;
  }
  o.scaleBar = state.mode === 'mpr' || state.mode === '3d' ? state.scaleBar : null;
  drawOverlay(canvas, o);
  if (state.grid.on) grid.draw();
}

// ---------------------------------------------------------------------------
// The view in the URL (volume, its source, mode, camera, tissues, window,
// plane and slice): a reload or a shared link shows the same view.

let restore = readView();

function viewForUrl() {
  return {
    volume: state.volume, source: state.source, mode: state.mode,
    view: state.view, endo: state.endo.on ? state.endo : null,
    tissues: state.tissues, window: state.window, invert: state.invert,
    mpr: state.mpr, threshold: state.threshold, cross: state.cross, slab: state.slab,
    layout: state.grid.on ? '2x2' : '1x1',
    grid: { active: state.grid.active, linkCut: state.grid.linkCut, zoom: state.grid.zoom, pan: state.grid.pan },
  };
}

function applyView(v) {
  if (v.mode) state.mode = v.mode;
  if (v.view) Object.assign(state.view, v.view);
  if (v.tissues && v.tissues.length) { state.tissues = v.tissues; renderTissues(); }
  if (v.window && v.window.width > 0) state.window = v.window;
  if (typeof v.invert === 'boolean') state.invert = v.invert;
  if (v.mpr && v.mpr.slices) Object.assign(state.mpr, v.mpr);
  if (Number.isFinite(v.threshold)) state.threshold = v.threshold;
  if (Array.isArray(v.cross) && v.cross.length === 3) state.cross = v.cross;
  if (Number.isFinite(v.slab)) state.slab = v.slab;
  if (v.endo) { Object.assign(state.endo, v.endo); $('endoscopy').checked = state.endo.on; }
  if (v.window) $('wl-preset').value = '';
  if (v.grid) {
    if (GRID_VIEWS.includes(v.grid.active)) state.grid.active = v.grid.active;
    if (typeof v.grid.linkCut === 'boolean') state.grid.linkCut = v.grid.linkCut;
    for (const view of GRID_VIEWS) {
      if (v.grid.zoom && Number.isFinite(v.grid.zoom[view])) state.grid.zoom[view] = v.grid.zoom[view];
      if (v.grid.pan && Array.isArray(v.grid.pan[view]) && v.grid.pan[view].length === 2) state.grid.pan[view] = v.grid.pan[view];
    }
  }
  // The layout last: entering it puts every view's slice through the crosshair.
  if ((v.layout === '2x2') !== state.grid.on) setLayout(v.layout === '2x2', false);
}

// ---------------------------------------------------------------------------
// Size: the image fills its place in the window, rendered at
// devicePixelRatio (unless #size= fixes it).

function fitImage() {
  const img = $('image');
  let css;
  if (FIXED_SIZE) {
    SIZE = FIXED_SIZE;
    css = FIXED_SIZE;
  } else {
    const aside = document.querySelector('aside').getBoundingClientRect().width;
    const top = $(state.grid.on ? 'grid' : 'stage').getBoundingClientRect().top;
    css = Math.floor(Math.max(128, Math.min(window.innerWidth - aside - 48, window.innerHeight - top - 48)));
    if (state.grid.on) css = Math.max(96, Math.floor((css - 2) / 2));  // four views in that square
    SIZE = Math.max(64, Math.min(2048, Math.round(css * (window.devicePixelRatio || 1))));
  }
  img.style.width = img.style.height = css + 'px';
  img.width = img.height = css;
  grid.fit(css);
  drawOverlays();
}

let resizeTimer = null;
function setupResize() {
  window.addEventListener('resize', () => {
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => {
      const before = SIZE;
      fitImage();
      if (SIZE !== before) refresh('still');
    }, 200);
  });
}

// ---------------------------------------------------------------------------

let browser = null, grid = null;

function setup() {
  grid = setupGrid({
    state, planeOf, geometry: gridGeometry, body: mprBody, refresh, stillSoon, probeAt, volumePath, fail,
    setWindow: (w) => setWindow(w), size: () => SIZE,
  });
  $('volume').addEventListener('change', (e) => { state.source = null; chooseVolume(e.target.value).catch(fail); });
  browser = setupBrowser({ open: openVolume, fail });
  setupPanels();
  setupImage();
  setupKeys();
  setupResize();
  fitImage();
  syncControls();
  // For the browser test and the console.
  state.chooseVolume = (id) => chooseVolume(id).catch(fail);
  state.browser = browser.state;
  state.mprGeometry = () => mprGeometry();
  state.gridGeometry = (view) => gridGeometry(view);
  state.idle = () => state.busy === 0 && state.timers === 0 && !state.lookDirty;
  loadVolumes().catch(fail);
}

setup();
