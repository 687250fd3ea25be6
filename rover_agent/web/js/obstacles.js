// Buildings on the map: the outline being drawn, and which building lies under a finger.
// The buildings themselves are drawn on the base canvas (field.js drawBase, from field.obstacles).

import { insidePolygon } from './feedback.js';

export const CLOSE_PX = 22; // a tap this near the first corner closes the outline

// The outline the operator is tapping in, on the live canvas: corners, edges, closing edge.
export function drawDraft(ctx, draft, view) {
  if (!draft.length) return;
  const pts = draft.map(([x, y]) => view.toPx(x, y));
  ctx.save();
  ctx.lineWidth = 2;
  ctx.strokeStyle = '#6b4e16';
  ctx.fillStyle = 'rgba(185,169,138,0.45)';
  ctx.beginPath();
  pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  if (pts.length >= 3) ctx.fill();
  ctx.stroke();
  if (pts.length >= 2) {
    ctx.setLineDash([6, 6]);
    ctx.beginPath();
    ctx.moveTo(...pts[pts.length - 1]);
    ctx.lineTo(...pts[0]);
    ctx.stroke();
    ctx.setLineDash([]);
  }
  pts.forEach(([x, y], i) => {
    ctx.beginPath();
    ctx.arc(x, y, i === 0 ? 8 : 5, 0, Math.PI * 2);
    ctx.fillStyle = i === 0 ? '#fff' : '#6b4e16';
    ctx.fill();
    ctx.stroke();
  });
  ctx.restore();
}

// Whether a tap at (px, py) canvas pixels lands on the draft's first corner.
export function closesDraft(draft, view, px, py) {
  if (draft.length < 3) return false;
  const [x, y] = view.toPx(...draft[0]);
  return Math.hypot(x - px, y - py) < CLOSE_PX;
}

// The building (one of {id, polygon}) containing the point xy in field metres, or null.
export function obstacleAt(items, xy) {
  for (const o of items) if (o.polygon && o.polygon.length >= 3 && insidePolygon(xy, o.polygon)) return o;
  return null;
}
