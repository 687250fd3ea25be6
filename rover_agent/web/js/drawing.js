// The operator's drawing: strokes in normalized field coordinates, undo, rendering, and
// rasterizing into the attract/repel masks of a deploy.
//
// A stroke is {mode: 'attract'|'repel'|'erase', width, points: [[u, v], ...]} with width
// a fraction of the field's width, so a drawing does not depend on the screen it was made on.

export const COLORS = { attract: '#1f6fe0', repel: '#1f9d4c' };

export class Drawing {
  constructor() {
    this.strokes = [];
    this.history = []; // undo actions: {kind: 'stroke'} or {kind: 'clear', strokes}
    this.onchange = () => {};
  }

  get empty() { return !this.strokes.some((s) => s.mode !== 'erase'); }

  add(stroke) {
    this.strokes.push(stroke);
    this.history.push({ kind: 'stroke', stroke });
    this.onchange();
  }

  remove(stroke) {
    const i = this.strokes.indexOf(stroke);
    if (i >= 0) this.strokes.splice(i, 1);
    const j = this.history.findIndex((a) => a.stroke === stroke);
    if (j >= 0) this.history.splice(j, 1);
    this.onchange();
  }

  clear() {
    if (!this.strokes.length) return;
    this.history.push({ kind: 'clear', strokes: this.strokes });
    this.strokes = [];
    this.onchange();
  }

  undo() {
    const a = this.history.pop();
    if (!a) return;
    if (a.kind === 'stroke') this.strokes.splice(this.strokes.lastIndexOf(a.stroke), 1);
    else this.strokes = a.strokes;
    this.onchange();
  }

  toJSON() {
    return { strokes: this.strokes };
  }

  load(doc) {
    const strokes = (doc.strokes || []).filter(
      (s) => ['attract', 'repel', 'erase'].includes(s.mode) && Array.isArray(s.points) && s.width > 0,
    );
    this.history.push({ kind: 'clear', strokes: this.strokes });
    this.strokes = strokes;
    this.onchange();
  }

  // Draw every stroke onto a canvas of cw x ch pixels, the field where `view` puts it. A
  // later stroke of one kind takes its cells from the other kind, and erase from both.
  render(ctx, view, cw, ch, strokes = this.strokes) {
    ctx.clearRect(0, 0, cw, ch);
    ctx.save();
    ctx.translate(view.x, view.y);
    for (const s of strokes) paintStroke(ctx, s, view.w, view.h, s.mode === 'erase' ? null : COLORS[s.mode]);
    ctx.restore();
  }

  // {width, height, attract: [0/1...], repel: [0/1...]} with row 0 north, column 0 west.
  rasterize(width, height) {
    const layers = { attract: layer(width, height), repel: layer(width, height) };
    const minWidth = 1 / width; // a stroke never vanishes between cell centres
    for (const s of this.strokes) {
      const stroke = { ...s, width: Math.max(s.width, minWidth) };
      for (const [kind, ctx] of Object.entries(layers)) {
        paintStroke(ctx, stroke, width, height, s.mode === kind ? '#000' : null);
      }
    }
    const out = { width, height };
    for (const [kind, ctx] of Object.entries(layers)) {
      const px = ctx.getImageData(0, 0, width, height).data;
      const mask = new Array(width * height);
      let any = false;
      for (let i = 0; i < mask.length; i++) {
        mask[i] = px[i * 4 + 3] >= 128 ? 1 : 0;
        any = any || mask[i] === 1;
      }
      if (any) out[kind] = mask;
    }
    return out;
  }
}

function layer(width, height) {
  const c = document.createElement('canvas');
  c.width = width;
  c.height = height;
  return c.getContext('2d', { willReadFrequently: true });
}

// color null: cut the stroke out of what is there (erase, or the other kind's layer).
export function paintStroke(ctx, s, w, h, color) {
  const pts = s.points;
  if (!pts.length) return;
  ctx.save();
  ctx.globalCompositeOperation = color ? 'source-over' : 'destination-out';
  ctx.strokeStyle = ctx.fillStyle = color || '#000';
  ctx.lineWidth = s.width * w;
  ctx.lineCap = ctx.lineJoin = 'round';
  if (pts.length === 1) {
    ctx.beginPath();
    ctx.arc(pts[0][0] * w, pts[0][1] * h, (s.width * w) / 2, 0, Math.PI * 2);
    ctx.fill();
  } else {
    ctx.beginPath();
    ctx.moveTo(pts[0][0] * w, pts[0][1] * h);
    for (let i = 1; i < pts.length; i++) ctx.lineTo(pts[i][0] * w, pts[i][1] * h);
    ctx.stroke();
  }
  ctx.restore();
}

// Save to a file the operator downloads; load back what such a file holds.
export function saveFile(doc, name) {
  const blob = new Blob([JSON.stringify(doc, null, 1)], { type: 'application/json' });
  downloadBlob(blob, name);
}

export function downloadBlob(blob, name) {
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}
