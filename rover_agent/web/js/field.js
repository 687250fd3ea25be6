// The field: its size in metres, its corners, the deploy grid, and what is drawn of it on
// the map's base canvas (the plain grid, the buildings) and on an exported picture (scale
// bar and north arrow). Positions on a canvas always come from a View (view.js).

import { getJSON } from './api.js';

const GRID_LONG_SIDE = 100; // deploy cells along the field's longer side
const FALLBACK = { L1: 200, L2: 120 }; // the daemon's embedded demonstration field
const M_PER_DEG = (6371000 * Math.PI) / 180; // the sphere Leaflet measures distances on

export class Field {
  constructor({ L1, L2, known, corners = null, obstacles = [], grid = null }) {
    this.L1 = L1;
    this.L2 = L2;
    this.known = known;
    // A field told without its corners is put on the equator, so the map still has
    // places to show it at (and no map of its own: none would line up).
    this.corners = corners || { sw_lat: 0, sw_lon: 0, ne_lat: L2 / M_PER_DEG, ne_lon: L1 / M_PER_DEG };
    this.located = Boolean(corners);
    this.obstacles = obstacles; // polygons in metres [[x, y], ...]
    this.grid = grid || gridSize(L1, L2);
    this.map = null; // GET /api/map, once read
  }

  get aspect() { return this.L1 / this.L2; }

  // GPS -> metres (equirectangular about the SW corner: good to centimetres over a field)
  geoToXY(lat, lon) {
    if (!this.located) return null;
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

// What the rover tells about its field. `status.field` (sizes, corners, obstacles) is used when the API gives it; otherwise the aspect ratio comes from the
// reconstruction grid and the size in metres is assumed to be the embedded default.
export async function loadField(status) {
  const f = status && status.field;
  if (f) {
    const lengths = f.lengths || [f.width_m, f.height_m];
    if (lengths.every((v) => Number.isFinite(v) && v > 0)) {
      const corners = 'sw_lat' in f ? f : f.corners || null;
      return new Field({ L1: lengths[0], L2: lengths[1], known: true, corners,
                         obstacles: f.obstacles || status.obstacles || [], grid: f.grid || null });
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

function niceStep(metres) {
  const target = metres / 12;
  const p = 10 ** Math.floor(Math.log10(target));
  for (const m of [1, 2, 5, 10]) if (m * p >= target) return m * p;
  return 10 * p;
}

// The field on the base canvas: a plain ground colour and a grid when the rover serves no
// map of its own (translucent lines over one), then the buildings. `image` (optional) is
// the map image, for an exported picture.
export function drawBase(ctx, view, { plain = true, image = null } = {}) {
  const { field } = view;
  const { x, y, w, h } = view;
  if (plain) {
    ctx.fillStyle = '#eef0e8';
    ctx.fillRect(x, y, w, h);
  }
  if (image) ctx.drawImage(image, x, y, w, h);
  // Grid lines only where the canvas shows them: zoomed in, the field is much larger.
  const step = gridStep(view);
  const cw = ctx.canvas.clientWidth || ctx.canvas.width;
  const ch = ctx.canvas.clientHeight || ctx.canvas.height;
  const [west, north] = view.fromPx(0, 0);
  const [east, south] = view.fromPx(cw, ch);
  ctx.lineWidth = 1;
  ctx.strokeStyle = plain && !image ? 'rgba(40,50,60,0.14)' : 'rgba(255,255,255,0.35)';
  ctx.beginPath();
  for (let m = Math.max(1, Math.ceil(west / step)) * step; m < Math.min(field.L1, east); m += step) {
    const px = Math.round(view.toPx(m, 0)[0]) + 0.5;
    ctx.moveTo(px, y);
    ctx.lineTo(px, y + h);
  }
  for (let m = Math.max(1, Math.ceil(south / step)) * step; m < Math.min(field.L2, north); m += step) {
    const py = Math.round(view.toPx(0, m)[1]) + 0.5;
    ctx.moveTo(x, py);
    ctx.lineTo(x + w, py);
  }
  ctx.stroke();
  ctx.fillStyle = '#b9a98a';
  ctx.strokeStyle = '#8a7a5a';
  for (const poly of field.obstacles) {
    if (!poly || poly.length < 3) continue;
    ctx.beginPath();
    poly.forEach(([mx, my], i) => (i ? ctx.lineTo(...view.toPx(mx, my)) : ctx.moveTo(...view.toPx(mx, my))));
    ctx.closePath();
    ctx.fill();
    ctx.stroke();
  }
  ctx.strokeStyle = '#5a646e';
  ctx.lineWidth = 2;
  ctx.strokeRect(x + 1, y + 1, w - 2, h - 2);
}

// Grid lines some 40-100 px apart whatever the zoom, at a round number of metres.
function gridStep(view) {
  return niceStep((80 / view.pxPerMetre) * 12);
}

// Scale bar and north arrow on an exported picture of the whole field (on screen the map's
// own scale control and the north mark do this).
export function drawChrome(ctx, view) {
  const { field, w, h } = view;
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
