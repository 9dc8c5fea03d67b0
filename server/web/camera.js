// isocast viewer: cameras and directions in world space (DICOM LPS, mm),
// following CONVENTIONS.md: forward = normalize(look_at - position),
// right = normalize(forward x up), up' = right x forward.

export const add = (a, b) => a.map((v, i) => v + b[i]);
export const scale = (a, s) => a.map((v) => v * s);
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
export const normalize = (a) => scale(a, 1 / Math.hypot(...a));

// The grid's box in world space: centre, diagonal length, and the 8 corners
// (world = M * (i, j, k, 1) over the index box [0, n-1]^3).
export function volumeFrame(info) {
  const a = info.affine, d = info.dims;
  const world = (ijk) => [0, 1, 2].map((r) => a[r][0] * ijk[0] + a[r][1] * ijk[1] + a[r][2] * ijk[2] + a[r][3]);
  const corners = [];
  for (let c = 0; c < 8; ++c)
    corners.push(world([c & 1 ? d[0] - 1 : 0, c & 2 ? d[1] - 1 : 0, c & 4 ? d[2] - 1 : 0]));
  const centre = world([(d[0] - 1) / 2, (d[1] - 1) / 2, (d[2] - 1) / 2]);
  let ext2 = 0;
  for (let c = 0; c < 3; ++c)
    for (let r = 0; r < 3; ++r) ext2 += (a[r][c] * (d[c] - 1)) ** 2;
  const spacing = Math.min(...(info.spacing || [1, 1, 1]));
  return { centre, extent: Math.max(Math.sqrt(ext2), 1e-3), corners, spacing };
}

// [min, max] of dot(corner - centre, n) over the box: how far a plane
// through the centre with normal n can slide each way and still cut it.
export function boxRange(frame, n) {
  const s = frame.corners.map((c) => dot(add(c, scale(frame.centre, -1)), n));
  return [Math.min(...s), Math.max(...s)];
}

// Forward and up of a yaw/pitch direction: yaw 0, pitch 0 looks along +P
// (anterior view) with superior up; yaw turns about S, pitch tilts up.
export function orientation(yaw, pitch) {
  const cp = Math.cos(pitch), sp = Math.sin(pitch);
  const forward = [cp * Math.sin(yaw), cp * Math.cos(yaw), sp];
  const up = [-sp * Math.sin(yaw), -sp * Math.cos(yaw), cp];
  return { forward, up, right: normalize(cross(forward, up)) };
}

// The orbit camera around the volume's centre (view = {yaw, pitch, zoom,
// perspective}); orthographic fits the box with 5 % margin at zoom 1.
export function orbitCamera(frame, view) {
  const { forward, up } = orientation(view.yaw, view.pitch);
  const dist = 1.5 * frame.extent;
  const position = add(frame.centre, scale(forward, -dist));
  if (view.perspective) {
    const fov = 2 * Math.atan(0.55 * frame.extent / dist / view.zoom) * 180 / Math.PI;
    return { projection: 'perspective', position, look_at: frame.centre, up, fov_deg: fov };
  }
  return { projection: 'orthographic', position, look_at: frame.centre, up,
           height_mm: 1.05 * frame.extent / view.zoom };
}

// The endoscope (endo = {position, yaw, pitch, fov}): a perspective camera
// at `position`, possibly inside the volume (rays start at t = 0 there).
export function endoscopeCamera(frame, endo) {
  const { forward, up } = orientation(endo.yaw, endo.pitch);
  return { projection: 'perspective', position: endo.position.slice(),
           look_at: add(endo.position, scale(forward, frame.extent * 0.1)), up, fov_deg: endo.fov };
}

// The basis of a camera as CONVENTIONS.md builds it.
export function cameraBasis(camera) {
  const forward = normalize(add(camera.look_at, scale(camera.position, -1)));
  const right = normalize(cross(forward, camera.up));
  return { forward, right, up: cross(right, forward) };
}

// A light from azimuth/elevation relative to the view (degrees; 0, 0 is
// from the eye): the world direction the light travels along, as the
// scene's {"type": "directional", "direction"} wants it.
export function lightDirection(camera, azimuthDeg, elevationDeg) {
  const az = azimuthDeg * Math.PI / 180, el = elevationDeg * Math.PI / 180;
  const { forward, right, up } = cameraBasis(camera);
  // Towards the light, in camera space (right, up, towards the viewer).
  const l = [Math.sin(az) * Math.cos(el), Math.sin(el), Math.cos(az) * Math.cos(el)];
  const towards = add(add(scale(right, l[0]), scale(up, l[1])), scale(forward, -l[2]));
  return normalize(scale(towards, -1));
}
