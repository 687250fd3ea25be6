// The field: its size in metres, its corners, the deploy grid, and the plain map drawn
// under everything (grid lines, scale bar, north arrow, or a configured map image).
//
// Normalized field coordinates are used everywhere in the app: u in [0, 1] from the WEST
// edge, v in [0, 1] from the NORTH edge, as rows and columns of a grid are.

import { getJSON } from './api.js';

const GRID_LONG_SIDE = 100; // deploy cells along the field's longer side
const FALLBACK = { L1: 200, L2: 120 }; // the daemon's embedded demonstration field

export class Field {
  constructor({ L1, L2, known, corners = null, map = null, obstacles = [], grid = null }) {
    this.L1 = L1;
    this.L2 = L2;
    this.known = known;
    this.corners = corners;
    this.map = map;
    this.obstacles = obstacles; // polygons in metres [[x, y], ...]
    this.grid = grid || gridSize(L1, L2);
    this.mapImage = null;
  }

  get aspect() { return this.L1 / this.L2; }

  // metres east/north of the SW corner -> normalized (u, v)
  toUV(x, y) { return [x / this.L1, 1 - y / this.L2]; }
  fromUV(u, v) { return [u * this.L1, (1 - v) * this.L2]; }

  // GPS -> metres (equirectangular about the SW corner: good to centimetres over a field)
  geoToXY(lat, lon) {
    if (!this.corners) return null;
    const { sw_lat: lat0, sw_lon: lon0 } = this.corners;
    const R = 6378137;
    const rad = Math.PI / 180;
    return [(lon - lon0) * rad * R * Math.cos(lat0 * rad), (lat - lat0) * rad * R];
  }
}

function gridSize(L1, L2) {
  return L1 >= L2
    ? { width: GRID_LONG_SIDE, height: Math.max(1, Math.round((GRID_LONG_SIDE * L2) / L1)) }
    : { width: Math.max(1, Math.round((GRID_LONG_SIDE * L1) / L2)), height: GRID_LONG_SIDE };
}

// What the rover tells about its field. `status.field` (sizes, corners, optional map image
// and obstacles) is used when the API gives it; otherwise the aspect ratio comes from the
// reconstruction grid and the size in metres is assumed to be the embedded default.
export async function loadField(status) {
  const f = status && status.field;
  if (f) {
    const lengths = f.lengths || [f.width_m, f.height_m];
    if (lengths.every((v) => Number.isFinite(v) && v > 0)) {
      const corners = 'sw_lat' in f ? f : f.corners || null;
      const map = f.map || status.map || null;
      const field = new Field({ L1: lengths[0], L2: lengths[1], known: true, corners, map,
                                obstacles: f.obstacles || status.obstacles || [], grid: f.grid || null });
      await loadMapImage(field);
      return field;
    }
  }
  let aspect = FALLBACK.L1 / FALLBACK.L2;
  try {
    const rec = await getJSON('/api/reconstruction?resolution=512');
    if (rec.width > 0 && rec.height > 0) aspect = rec.width / rec.height;
  } catch { /* keep the default aspect */ }
  const L1 = Math.abs(aspect - FALLBACK.L1 / FALLBACK.L2) < 0.01 ? FALLBACK.L1 : FALLBACK.L2 * aspect;
  return new Field({ L1, L2: L1 / aspect, known: false, obstacles: status?.obstacles || [] });
}

function loadMapImage(field) {
  const url = field.map && (field.map.url || field.map.image);
  if (!url) return Promise.resolve();
  return new Promise((resolve) => {
    const img = new Image();
    img.onload = () => { field.mapImage = img; resolve(); };
    img.onerror = () => resolve();
    img.src = url;
  });
}

function niceStep(metres) {
  const target = metres / 12;
  const p = 10 ** Math.floor(Math.log10(target));
  for (const m of [1, 2, 5, 10]) if (m * p >= target) return m * p;
  return 10 * p;
}

// The map under the drawing, on a canvas of w x h CSS pixels (already scaled for DPR).
export function drawBase(ctx, field, w, h) {
  ctx.fillStyle = '#eef0e8';
  ctx.fillRect(0, 0, w, h);
  if (field.mapImage) {
    ctx.drawImage(field.mapImage, 0, 0, w, h);
  }
  const step = niceStep(Math.max(field.L1, field.L2));
  const sx = w / field.L1;
  const sy = h / field.L2;
  ctx.lineWidth = 1;
  ctx.strokeStyle = field.mapImage ? 'rgba(255,255,255,0.35)' : 'rgba(40,50,60,0.14)';
  ctx.beginPath();
  for (let x = step; x < field.L1; x += step) {
    ctx.moveTo(Math.round(x * sx) + 0.5, 0);
    ctx.lineTo(Math.round(x * sx) + 0.5, h);
  }
  for (let y = step; y < field.L2; y += step) {
    const py = Math.round(h - y * sy) + 0.5;
    ctx.moveTo(0, py);
    ctx.lineTo(w, py);
  }
  ctx.stroke();
  ctx.fillStyle = '#b9a98a';
  ctx.strokeStyle = '#8a7a5a';
  for (const poly of field.obstacles) {
    if (!poly || poly.length < 3) continue;
    ctx.beginPath();
    poly.forEach(([x, y], i) => (i ? ctx.lineTo(x * sx, h - y * sy) : ctx.moveTo(x * sx, h - y * sy)));
    ctx.closePath();
    ctx.fill();
    ctx.stroke();
  }
  ctx.strokeStyle = '#5a646e';
  ctx.lineWidth = 2;
  ctx.strokeRect(1, 1, w - 2, h - 2);
}

// Scale bar and north arrow, drawn above the operator's ink so strokes never hide them.
export function drawChrome(ctx, field, w, h) {
  drawScaleBar(ctx, field, w, h, niceStep(Math.max(field.L1, field.L2)));
  drawNorthArrow(ctx, w);
}

function drawScaleBar(ctx, field, w, h, step) {
  const px = (step * w) / field.L1;
  const x0 = 16;
  const y0 = h - 18;
  ctx.fillStyle = 'rgba(255,255,255,0.8)';
  ctx.fillRect(x0 - 8, y0 - 26, px + 96, 38);
  ctx.fillStyle = '#1d232a';
  ctx.fillRect(x0, y0 - 4, px / 2, 6);
  ctx.strokeStyle = '#1d232a';
  ctx.lineWidth = 1.5;
  ctx.strokeRect(x0, y0 - 4, px, 6);
  ctx.font = '13px system-ui, sans-serif';
  ctx.textBaseline = 'alphabetic';
  ctx.fillText(`${step} m${field.known ? '' : ' (assumed)'}`, x0, y0 - 10);
  ctx.fillText(`${Math.round(field.L1)} × ${Math.round(field.L2)} m`, x0 + px + 8, y0 + 3);
}

function drawNorthArrow(ctx, w) {
  const x = w - 30;
  const y = 18;
  ctx.fillStyle = 'rgba(255,255,255,0.8)';
  ctx.beginPath();
  ctx.arc(x, y + 18, 20, 0, Math.PI * 2);
  ctx.fill();
  ctx.fillStyle = '#1d232a';
  ctx.beginPath();
  ctx.moveTo(x, y + 2);
  ctx.lineTo(x + 9, y + 28);
  ctx.lineTo(x, y + 22);
  ctx.lineTo(x - 9, y + 28);
  ctx.closePath();
  ctx.fill();
  ctx.font = 'bold 12px system-ui, sans-serif';
  ctx.textAlign = 'center';
  ctx.fillText('N', x, y + 52);
  ctx.textAlign = 'start';
}
