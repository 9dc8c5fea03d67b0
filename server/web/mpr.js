// isocast viewer: MPR planes along the volume's own index axes (so one
// slice is one voxel layer, also for a gantry-tilted, sheared affine), the
// pixel <-> LPS mapping of render/projection.h, and orientation labels.
import { add, cross, dot, normalize, scale } from './camera.js';

const column = (a, c) => [a[0][c], a[1][c], a[2][c]];
const world = (a, ijk) => [0, 1, 2].map((r) => a[r][0] * ijk[0] + a[r][1] * ijk[1] + a[r][2] * ijk[2] + a[r][3]);

// The standard views as render/projection.h shows them (radiological):
// axial seen from the feet (normal +S, up anterior), coronal from the front
// (normal +P, up +S), sagittal from the patient's left (normal -L, up +S).
const VIEWS = {
  axial: { axis: [0, 0, 1], normal: [0, 0, 1], up: [0, -1, 0] },
  coronal: { axis: [0, 1, 0], normal: [0, 1, 0], up: [0, 0, 1] },
  sagittal: { axis: [1, 0, 0], normal: [-1, 0, 0], up: [0, 0, 1] },
};

// For each view the index axis held constant: the one whose slice plane
// (spanned by the other two columns) faces that world axis most; axial
// first, then sagittal, coronal takes the rest.
export function viewAxes(info) {
  const a = info.affine;
  const cols = [0, 1, 2].map((c) => column(a, c));
  const planeNormal = (k) => normalize(cross(cols[(k + 1) % 3], cols[(k + 2) % 3]));
  const left = [0, 1, 2];
  const pick = (target) => {
    let best = left[0];
    for (const k of left) if (Math.abs(dot(planeNormal(k), target)) > Math.abs(dot(planeNormal(best), target))) best = k;
    left.splice(left.indexOf(best), 1);
    return best;
  };
  const axial = pick(VIEWS.axial.axis), sagittal = pick(VIEWS.sagittal.axis), coronal = left[0];
  return { axial, coronal, sagittal };
}

// The plane of `view` at slice `index` (0 .. count-1 along its index axis):
// normal (viewing direction), up (an in-plane index column, so image rows
// follow voxel rows), right = normal x up, the slice's centre and step.
export function slicePlane(info, view, index) {
  const a = info.affine, d = info.dims;
  const k = viewAxes(info)[view];
  const cols = [0, 1, 2].map((c) => column(a, c));
  const v = VIEWS[view];
  let normal = normalize(cross(cols[(k + 1) % 3], cols[(k + 2) % 3]));
  if (dot(normal, v.normal) < 0) normal = scale(normal, -1);
  const inPlane = [(k + 1) % 3, (k + 2) % 3].map((c) => normalize(cols[c]));
  let up = Math.abs(dot(inPlane[0], v.up)) >= Math.abs(dot(inPlane[1], v.up)) ? inPlane[0] : inPlane[1];
  if (dot(up, v.up) < 0) up = scale(up, -1);
  const right = normalize(cross(normal, up));
  const count = d[k];
  const i = Number.isFinite(index) ? Math.max(0, Math.min(count - 1, Math.round(index))) : Math.floor(count / 2);
  const ijk = [(d[0] - 1) / 2, (d[1] - 1) / 2, (d[2] - 1) / 2];
  ijk[k] = i;
  // On the slice, in line with the box's centre along the normal (a sheared
  // grid's slice centres drift sideways; the image should not).
  const mid = world(a, [(d[0] - 1) / 2, (d[1] - 1) / 2, (d[2] - 1) / 2]);
  const centre = add(mid, scale(normal, dot(add(world(a, ijk), scale(mid, -1)), normal)));
  // The box's extent on the image axes (for the fit) from its corners.
  let rw = 0, uh = 0;
  for (let c = 0; c < 8; ++c) {
    const p = add(world(a, [c & 1 ? d[0] - 1 : 0, c & 2 ? d[1] - 1 : 0, c & 4 ? d[2] - 1 : 0]), scale(centre, -1));
    rw = Math.max(rw, Math.abs(dot(p, right)));
    uh = Math.max(uh, Math.abs(dot(p, up)));
  }
  // location: the LPS coordinate of the view's axis (x sagittal, y coronal, z axial), as scanners label slices.
  return { axis: k, index: i, count, normal, up, right, centre, step: Math.abs(dot(cols[k], normal)),
           position: dot(centre, normal), location: dot(centre, v.axis), halfWidth: rw, halfHeight: uh };
}

// Pixel (px, py) of a width x height image of the plane centred at `point`
// with `pixelMm`: its LPS point (render/projection.h: pixel centres).
export function pixelToWorld(plane, point, pixelMm, width, height, px, py) {
  return add(point, add(scale(plane.right, (px + 0.5 - width / 2) * pixelMm),
                        scale(plane.up, -(py + 0.5 - height / 2) * pixelMm)));
}

// The letters of an LPS direction, largest component first, as
// Cornerstone's getOrientationString: (1, 0, 0) "L", (0, -0.95, 0.32) "AS".
export function orientationLetters(v) {
  const names = [['L', 'R'], ['P', 'A'], ['S', 'I']];
  const order = [0, 1, 2].sort((x, y) => Math.abs(v[y]) - Math.abs(v[x]));
  let s = '';
  for (const c of order) if (Math.abs(v[c]) > 0.05) s += names[c][v[c] > 0 ? 0 : 1];
  return s;
}

// The labels on the four sides of the image: what lies that way.
export function sideLabels(plane) {
  return { right: orientationLetters(plane.right), left: orientationLetters(scale(plane.right, -1)),
           top: orientationLetters(plane.up), bottom: orientationLetters(scale(plane.up, -1)) };
}

// A round length (1, 2, 5 x 10^n mm) at most `maxMm`.
export function niceLength(maxMm) {
  const p = 10 ** Math.floor(Math.log10(Math.max(maxMm, 1e-6)));
  for (const m of [5, 2, 1]) if (m * p <= maxMm) return m * p;
  return p;
}

// An oblique plane (the 3D view's cut: o = {normal, up, point}): slices
// `step` mm apart along the normal across the box (frame: camera.js
// volumeFrame), slice `index` counted from the box's near side.
export function obliquePlane(frame, o, step, index) {
  const normal = normalize(o.normal);
  const right = normalize(cross(normal, o.up));
  const up = cross(right, normal);
  const along = frame.corners.map((c) => dot(add(c, scale(frame.centre, -1)), normal));
  const lo = Math.min(...along), hi = Math.max(...along);
  const count = Math.max(1, Math.floor((hi - lo) / step) + 1);
  const start = Math.round((dot(add(o.point, scale(frame.centre, -1)), normal) - lo) / step);
  const i = Number.isFinite(index) ? Math.max(0, Math.min(count - 1, Math.round(index))) : Math.max(0, Math.min(count - 1, start));
  const centre = add(frame.centre, scale(normal, lo + i * step));
  let rw = 0, uh = 0;
  for (const c of frame.corners) {
    const p = add(c, scale(centre, -1));
    rw = Math.max(rw, Math.abs(dot(p, right)));
    uh = Math.max(uh, Math.abs(dot(p, up)));
  }
  return { axis: -1, index: i, count, normal, up, right, centre, step, position: dot(centre, normal),
           location: dot(centre, normal), halfWidth: rw, halfHeight: uh, start };
}
