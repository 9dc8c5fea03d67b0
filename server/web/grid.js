// isocast viewer: the 2x2 layout (as OHIF's MPR layout): axial, coronal and
// sagittal MPR views beside the 3D view, linked by one crosshair point (LPS).
// A click or left drag in a view moves the point within that view's plane;
// the other two show the slices through it. The wheel (Page Up/Down) moves a
// view's slice and the point along its normal. Each view draws the other
// two planes through the point in their colours (Cornerstone3D's
// CrosshairsTool) and asks for a new image only when its own plane (slice,
// pan, zoom) or the window changed.
import { Channel, api, check, isAbort } from './api.js';
import { add, cross, dot, normalize, scale } from './camera.js';
import { niceLength, pixelToWorld, sideLabels } from './mpr.js';
import { PLANE_COLOURS, drawOverlay } from './overlay.js';

export const GRID_VIEWS = ['axial', 'coronal', 'sagittal'];

// The slice of `view` whose plane lies nearest `point` (planeOf(view, i):
// mpr.js slicePlane, positions along the normal, evenly spaced).
export function sliceThrough(planeOf, view, point) {
  const p0 = planeOf(view, 0), p1 = planeOf(view, 1);
  const along = p1.position - p0.position;
  if (Math.abs(along) < 1e-12) return 0;
  return Math.max(0, Math.min(p0.count - 1, Math.round((dot(point, p0.normal) - p0.position) / along)));
}

// Where LPS point x shows in the image of geometry g ({plane, point, pixelMm, size}).
export function imagePosition(g, x) {
  const d = add(x, scale(g.point, -1));
  return [g.size / 2 + dot(d, g.plane.right) / g.pixelMm, g.size / 2 - dot(d, g.plane.up) / g.pixelMm];
}

// The other planes' lines through the crosshair in view g: each along the
// intersection of the two planes, in the other plane's colour.
export function crossLines(g, point, others) {
  const at = imagePosition(g, point);
  const lines = [];
  for (const [view, plane] of others) {
    const d = cross(g.plane.normal, plane.normal);
    if (Math.hypot(...d) < 1e-9) continue;  // parallel planes: no line
    const u = dot(d, g.plane.right), v = -dot(d, g.plane.up), n = Math.hypot(u, v);
    lines.push({ view, at, dir: [u / n, v / n], color: PLANE_COLOURS[view] });
  }
  return lines;
}

// hooks: state (the viewer's; state.grid is this layout's), geometry(view),
// body(g, quality) (the projection JSON), refresh(quality) (every view),
// stillSoon(), setWindow(w), probe(g, u, v), volumePath(), fail(err).
export function setupGrid(hooks) {
  const state = hooks.state, gs = state.grid;
  const $ = (id) => document.getElementById(id);
  const cells = {}, channels = {}, seqs = {};
  for (const view of GRID_VIEWS) {
    const cell = document.querySelector(`#grid .cell[data-view="${view}"]`);
    cell.appendChild($('cell-template').content.firstElementChild.cloneNode(true));
    const img = cell.querySelector('.cell-image');
    img.dataset.view = view;
    img.alt = view + ' MPR';
    cells[view] = { cell, img, canvas: cell.querySelector('.cell-overlay'), labels: cell.querySelector('.cell-labels') };
    channels[view] = new Channel();
    seqs[view] = { asked: 0, shown: 0 };
    img.addEventListener('load', () => draw());
    setupPointer(view, img);
  }

  // Each view's slice through the crosshair (but `keep`, the view moved in).
  function follow(keep) {
    for (const view of GRID_VIEWS)
      if (view !== keep) state.mpr.slices[view] = sliceThrough(hooks.planeOf, view, state.cross);
  }

  function enter() {
    if (!state.cross) state.cross = state.frame.centre.slice();
    follow(null);
  }

  // One view's image, unless its plane and window are those it shows (or
  // asked for) already: at that quality, or still (a still one is not asked
  // for again as an interactive frame).
  async function request(view, quality) {
    const g = hooks.geometry(view);
    const body = hooks.body(g, quality);
    const key = JSON.stringify(Object.assign({}, body, { quality: null }));
    const last = gs.keys[view];
    if (last && last.key === key && (last.quality === 'still' || quality === last.quality)) return;
    gs.keys[view] = { key, quality };
    const signal = channels[view].start();
    const seq = ++seqs[view].asked;
    gs.sent[view] = body;
    gs.requests[view]++;
    state.busy++;
    try {
      const accept = quality === 'interactive' ? 'image/jpeg, image/png;q=0.5' : 'image/png';
      const r = await check(await api(hooks.volumePath() + '/projections', { method: 'POST', json: body, signal, accept }));
      const blob = await r.blob();
      if (seq < seqs[view].shown) return;
      seqs[view].shown = seq;
      const img = cells[view].img, old = img.src;
      img.src = URL.createObjectURL(blob);
      if (old.startsWith('blob:')) URL.revokeObjectURL(old);
      gs.answered[view]++;
    } catch (err) {
      if (!isAbort(err)) { gs.keys[view] = null; hooks.fail(err); }
    } finally {
      channels[view].done(signal);
      state.busy--;
    }
  }

  function refresh(quality) {
    if (!gs.on || !state.info) return;
    for (const view of GRID_VIEWS) request(view, quality);
  }

  // Labels, slice, window, scale bar, lengths and the crosshair's lines of every view.
  function draw() {
    if (!gs.on || !state.info) return;
    const dpr = window.devicePixelRatio || 1;
    const geos = Object.fromEntries(GRID_VIEWS.map((v) => [v, hooks.geometry(v)]));
    for (const view of GRID_VIEWS) {
      const { img, canvas, labels } = cells[view], g = geos[view];
      const rect = img.getBoundingClientRect();
      const cw = Math.max(1, Math.round(rect.width * dpr)), ch = Math.max(1, Math.round(rect.height * dpr));
      if (canvas.width !== cw || canvas.height !== ch) { canvas.width = cw; canvas.height = ch; }
      canvas.style.width = rect.width + 'px';
      canvas.style.height = rect.height + 'px';
      const side = sideLabels(g.plane);
      for (const s of ['left', 'right', 'top', 'bottom']) labels.querySelector('.label.' + s).textContent = side[s];
      const coord = { axial: 'z', coronal: 'y', sagittal: 'x' }[view];
      labels.querySelector('.corner.bl').textContent = `${g.plane.index + 1}/${g.plane.count} · ${coord} ${g.plane.location.toFixed(1)}`;
      labels.querySelector('.corner.tr').textContent = `W ${state.window.width.toFixed(0)} L ${state.window.center.toFixed(0)}`;
      const mm = niceLength(0.25 * g.size * g.pixelMm);
      const lines = crossLines(g, state.cross, GRID_VIEWS.filter((v) => v !== view).map((v) => [v, geos[v].plane]));
      gs.crossAt[view] = imagePosition(g, state.cross);
      gs.lines[view] = lines;
      gs.scaleBars[view] = { mm, px: mm / g.pixelMm, pixelMm: g.pixelMm };
      gs.labels[view] = side;
      img.classList.toggle('inverted', state.invert);
      drawOverlay(canvas, { scale: cw / g.size, size: g.size, crossLines: lines, frame: PLANE_COLOURS[view],
                            lines: gs.lengths[view].concat(gs.measuring && gs.measuring.view === view ? [gs.measuring.line] : []),
                            scaleBar: gs.scaleBars[view] });
    }
    $('cross-text').textContent = `LPS (${state.cross.map((c) => c.toFixed(1)).join(', ')}) · 3D cut: ${gs.active}`;
  }

  // The crosshair moved to `point` in `view`'s plane (a click or a drag).
  function moveCross(view, point, quality) {
    state.cross = point;
    gs.active = view;
    follow(view);
    hooks.refresh(quality);
  }

  // `steps` slices along `view`'s axis: the crosshair moves with the plane.
  function moveSlice(view, steps, quality) {
    const g = hooks.geometry(view);
    const next = Math.max(0, Math.min(g.plane.count - 1, g.plane.index + steps));
    gs.active = view;
    if (next === g.plane.index) { hooks.refresh(quality); return; }
    const to = hooks.planeOf(view, next);
    state.cross = add(state.cross, scale(g.plane.normal, to.position - g.plane.position));
    state.mpr.slices[view] = next;
    follow(view);
    gs.lengths[view] = [];
    if (quality === 'interactive') { hooks.refresh('interactive'); hooks.stillSoon(); } else hooks.refresh(quality);
  }

  function zoom(view, factor) {
    gs.zoom[view] = Math.max(0.25, Math.min(32, gs.zoom[view] * factor));
    hooks.refresh('interactive');
    hooks.stillSoon();
  }

  function pointOf(e, img) {
    const rect = img.getBoundingClientRect(), n = hooks.size();
    return [(e.clientX - rect.left) / rect.width * n, (e.clientY - rect.top) / rect.height * n];
  }
  const worldAt = (g, p) => pixelToWorld(g.plane, g.point, g.pixelMm, g.size, g.size, p[0] - 0.5, p[1] - 0.5);

  function setupPointer(view, img) {
    let drag = null, wheelRest = 0;
    img.addEventListener('contextmenu', (e) => e.preventDefault());
    img.addEventListener('pointerdown', (e) => {
      if (!state.info) return;
      img.focus();
      e.preventDefault();
      let kind = null;
      if (e.button === 2 || (e.button === 0 && e.ctrlKey)) kind = 'window';
      else if (e.button === 1) kind = 'pan';
      else if (e.button === 0) kind = e.shiftKey ? 'length' : 'cross';
      if (!kind) return;
      drag = { kind, x: e.clientX, y: e.clientY, g: hooks.geometry(view), start: pointOf(e, img),
               window: Object.assign({}, state.window), pan: gs.pan[view].slice() };
      img.setPointerCapture(e.pointerId);
    });
    img.addEventListener('pointermove', (e) => {
      if (!drag) { hooks.probe(hooks.geometry(view), ...pointOf(e, img)); return; }
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      if (dx === 0 && dy === 0) return;
      drag.moved = true;
      const perCss = hooks.size() / img.getBoundingClientRect().width;
      if (drag.kind === 'cross') moveCross(view, worldAt(drag.g, pointOf(e, img)), 'interactive');
      else if (drag.kind === 'window') {
        const h = state.info.histogram, k = Math.max((h.max - h.min) / 1024, 0.01);
        hooks.setWindow({ center: drag.window.center + dy * k, width: drag.window.width + dx * k });
        hooks.refresh('interactive');
      } else if (drag.kind === 'pan') {
        gs.pan[view] = [drag.pan[0] - dx * perCss * drag.g.pixelMm, drag.pan[1] + dy * perCss * drag.g.pixelMm];
        hooks.refresh('interactive');
      } else {
        const end = pointOf(e, img), a = worldAt(drag.g, drag.start), b = worldAt(drag.g, end);
        gs.measuring = { view, line: { from: drag.start, to: end, mm: Math.hypot(...add(b, scale(a, -1))) } };
        draw();
      }
    });
    const release = (e) => {
      if (!drag) return;
      const d = drag;
      drag = null;
      if (d.kind === 'cross') moveCross(view, worldAt(d.g, d.moved ? pointOf(e, img) : d.start), 'still');
      else if (d.kind === 'length') {
        const line = gs.measuring && gs.measuring.line;
        gs.measuring = null;
        if (line) gs.lengths[view].push(line);
        $('measure-text').textContent = line ? `length ${line.mm.toFixed(1)} mm (${view})` : '';
        draw();
      } else if (d.moved) hooks.refresh('still');
    };
    img.addEventListener('pointerup', release);
    img.addEventListener('pointercancel', release);
    img.addEventListener('wheel', (e) => {
      e.preventDefault();
      if (!state.info) return;
      const dy = e.deltaMode === 1 ? e.deltaY * 33 : e.deltaMode === 2 ? e.deltaY * 800 : e.deltaY;
      if (e.shiftKey) { zoom(view, Math.exp(-dy * 0.002)); return; }
      // One notch (100 pixels in Chromium) is one slice, as in the single MPR view.
      wheelRest += dy;
      const steps = Math.abs(wheelRest) >= 50 ? Math.sign(wheelRest) * Math.max(1, Math.floor(Math.abs(wheelRest) / 100)) : 0;
      if (!steps) return;
      wheelRest = 0;
      moveSlice(view, steps, 'interactive');
    }, { passive: false });
  }

  // Keys in a focused MPR view: Page Up/Down and arrows a slice, + − zoom. True when taken.
  function handleKey(e) {
    const a = document.activeElement;
    if (!gs.on || !a || !a.classList.contains('cell-image')) return false;
    const view = a.dataset.view;
    const steps = { PageDown: 1, PageUp: -1, ArrowDown: 1, ArrowUp: -1 }[e.key];
    if (steps) { e.preventDefault(); moveSlice(view, steps, 'still'); return true; }
    if (e.key === '+' || e.key === '=') { zoom(view, 1.25); return true; }
    if (e.key === '-') { zoom(view, 0.8); return true; }
    return false;
  }

  // The cells' size in CSS pixels; the stage of the 3D view moves into the
  // fourth cell while the layout is on, and back after.
  function fit(css) {
    for (const view of GRID_VIEWS) {
      const img = cells[view].img;
      img.style.width = img.style.height = css + 'px';
      img.width = img.height = css;
    }
  }

  function show(on) {
    gs.on = on;
    $('grid').hidden = !on;
    const stage = $('stage');
    if (on) $('cell-3d').appendChild(stage);
    else $('grid').after(stage);
    for (const view of GRID_VIEWS) {
      if (on) continue;
      gs.keys[view] = null;  // shown again later: asked again
      if (channels[view].controller) channels[view].controller.abort();
      channels[view].controller = null;
    }
    if (on && state.info) enter();
  }

  return { show, refresh, draw, enter, handleKey, fit };
}
