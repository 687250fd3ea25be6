// The normalized ergodic metric over time since the last target change.

export class MetricPlot {
  constructor(canvas) {
    this.canvas = canvas;
    this.points = []; // [t seconds since the target change, normalized]
    this.version = null;
    this.t0 = null;
  }

  reset(version, points = []) {
    this.version = version;
    this.points = points;
    this.t0 = performance.now() / 1000 - (points.length ? points[points.length - 1][0] : 0);
  }

  add(version, normalized) {
    if (version !== this.version) this.reset(version);
    if (!Number.isFinite(normalized)) return;
    const t = performance.now() / 1000 - this.t0;
    const last = this.points[this.points.length - 1];
    if (last && t - last[0] < 0.5) return;
    this.points.push([t, normalized]);
    if (this.points.length > 3600) this.points.shift();
  }

  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth;
    const h = c.clientHeight;
    if (!w || !h) return;
    if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
    const ctx = c.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const pad = { l: 30, r: 8, t: 8, b: 18 };
    const pw = w - pad.l - pad.r;
    const ph = h - pad.t - pad.b;
    ctx.strokeStyle = '#d0d4d8';
    ctx.fillStyle = '#66707a';
    ctx.font = '11px system-ui, sans-serif';
    ctx.lineWidth = 1;
    for (const v of [0, 0.5, 1]) {
      const y = pad.t + ph * (1 - v);
      ctx.beginPath();
      ctx.moveTo(pad.l, y);
      ctx.lineTo(w - pad.r, y);
      ctx.stroke();
      ctx.fillText(v.toFixed(1), 4, y + 4);
    }
    const pts = this.points;
    const tmax = Math.max(30, pts.length ? pts[pts.length - 1][0] : 0);
    ctx.fillText(`${Math.round(tmax)} s`, w - pad.r - 34, h - 4);
    if (!pts.length) {
      ctx.fillText('no metric yet', pad.l + 8, pad.t + ph / 2);
      return;
    }
    ctx.strokeStyle = '#1f6fe0';
    ctx.lineWidth = 2;
    ctx.beginPath();
    pts.forEach(([t, v], i) => {
      const x = pad.l + (t / tmax) * pw;
      const y = pad.t + ph * (1 - Math.min(1, Math.max(0, v)));
      i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
    });
    ctx.stroke();
  }
}
