// isocast viewer: the overlay canvas over the image (device pixels):
// lengths measured in MPR, the scale bar, the 3D orientation marker.

const COLOURS = { L: '#f55', P: '#5d5', S: '#59f' };

// The crosshair colours of the 2x2 layout, per plane, as OHIF's MPR
// viewports (Cornerstone3D CrosshairsTool): axial red, coronal green,
// sagittal yellow. A view draws each other plane's line in that plane's colour.
export const PLANE_COLOURS = { axial: '#c80000', coronal: '#00c800', sagittal: '#c8c800' };
// Crosshair lines leave this many canvas pixels (x devicePixelRatio) free
// around their centre, as Cornerstone's do, so the point itself stays visible.
export const CROSS_GAP = 8;

// o: {mode, scale (canvas pixels per image pixel), size, cross: [u, v] (the
// linked crosshair), crossLines: [{at: [u, v], dir: [du, dv] (unit, image
// pixels), color}] (2x2: the other planes through the crosshair), frame: a
// colour for the view's border, lines: [{from, to, mm}]
// in image pixels, scaleBar: {mm, px} in image pixels, marker: {L, P, S}: the
// screen direction (x right, y down) of each LPS axis}.
export function drawOverlay(canvas, o) {
  const ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const k = o.scale, dpr = window.devicePixelRatio || 1;
  ctx.font = `${Math.round(12 * dpr)}px system-ui, sans-serif`;
  ctx.lineWidth = Math.max(1, dpr);
  for (const l of o.lines || []) {
    ctx.strokeStyle = '#ff0';
    ctx.fillStyle = '#ff0';
    ctx.beginPath();
    ctx.moveTo(l.from[0] * k, l.from[1] * k);
    ctx.lineTo(l.to[0] * k, l.to[1] * k);
    ctx.stroke();
    for (const p of [l.from, l.to]) ctx.fillRect(p[0] * k - 2 * dpr, p[1] * k - 2 * dpr, 4 * dpr, 4 * dpr);
    ctx.fillText(`${l.mm.toFixed(1)} mm`, l.to[0] * k + 6 * dpr, l.to[1] * k - 6 * dpr);
  }
  if (o.cross) {
    ctx.strokeStyle = '#0ff';
    ctx.beginPath();
    ctx.moveTo(o.cross[0] * k, 0); ctx.lineTo(o.cross[0] * k, canvas.height);
    ctx.moveTo(0, o.cross[1] * k); ctx.lineTo(canvas.width, o.cross[1] * k);
    ctx.stroke();
  }
  if (o.crossLines) {
    // Each line across the whole canvas through `at`, with a gap around it.
    const far = 2 * Math.hypot(canvas.width, canvas.height), gap = CROSS_GAP * dpr;
    for (const c of o.crossLines) {
      const x = c.at[0] * k, y = c.at[1] * k, [dx, dy] = c.dir;
      ctx.strokeStyle = c.color;
      ctx.beginPath();
      ctx.moveTo(x - dx * far, y - dy * far); ctx.lineTo(x - dx * gap, y - dy * gap);
      ctx.moveTo(x + dx * gap, y + dy * gap); ctx.lineTo(x + dx * far, y + dy * far);
      ctx.stroke();
    }
  }
  if (o.frame) {
    ctx.strokeStyle = o.frame;
    ctx.strokeRect(ctx.lineWidth / 2, ctx.lineWidth / 2, canvas.width - ctx.lineWidth, canvas.height - ctx.lineWidth);
  }
  if (o.scaleBar) {
    const len = o.scaleBar.px * k, x1 = canvas.width - 12 * dpr, y = canvas.height - 14 * dpr;
    ctx.strokeStyle = '#fff';
    ctx.fillStyle = '#fff';
    ctx.beginPath();
    ctx.moveTo(x1 - len, y - 4 * dpr); ctx.lineTo(x1 - len, y); ctx.lineTo(x1, y); ctx.lineTo(x1, y - 4 * dpr);
    ctx.stroke();
    const text = `${o.scaleBar.mm} mm`;
    ctx.fillText(text, x1 - len / 2 - ctx.measureText(text).width / 2, y - 6 * dpr);
  }
  if (o.marker) {
    // Axes from a centre near the lower left corner, each LPS axis's end labelled.
    const r = 28 * dpr, cx = 14 * dpr + r, cy = canvas.height - 14 * dpr - r;
    for (const name of ['L', 'P', 'S']) {
      const [dx, dy] = o.marker[name];
      ctx.strokeStyle = COLOURS[name];
      ctx.fillStyle = COLOURS[name];
      ctx.beginPath();
      ctx.moveTo(cx, cy);
      ctx.lineTo(cx + dx * r, cy + dy * r);
      ctx.stroke();
      ctx.fillText(name, cx + dx * (r + 8 * dpr) - 4 * dpr, cy + dy * (r + 8 * dpr) + 4 * dpr);
    }
  }
}
