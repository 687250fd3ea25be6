// Easter eggs (EE, attract) and disabling devices (DD, repel) on the map.

export const MARKER_STYLE = { ee: { fill: '#6a3fb5', label: 'EE' }, dd: { fill: '#333', label: 'DD' } };
const HIT_PX = 26;

export function drawMarkers(ctx, markers, view, dragging = null) {
  for (const m of markers) {
    const pos = dragging && dragging.id === m.id ? dragging : m;
    const [x, y] = view.toPx(pos.x, pos.y);
    const st = MARKER_STYLE[m.kind] || MARKER_STYLE.ee;
    ctx.save();
    ctx.fillStyle = st.fill;
    ctx.strokeStyle = '#fff';
    ctx.lineWidth = 2;
    ctx.beginPath();
    if (m.kind === 'dd') {
      ctx.rect(x - 13, y - 13, 26, 26);
    } else {
      ctx.moveTo(x, y - 16);
      ctx.lineTo(x + 15, y);
      ctx.lineTo(x, y + 16);
      ctx.lineTo(x - 15, y);
      ctx.closePath();
    }
    ctx.fill();
    ctx.stroke();
    ctx.fillStyle = '#fff';
    ctx.font = 'bold 11px system-ui, sans-serif';
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    ctx.fillText(st.label, x, y);
    ctx.restore();
  }
}

// The marker drawn under (px, py) canvas pixels, or null.
export function markerAt(markers, view, px, py) {
  let best = null;
  let bestD = HIT_PX;
  for (const m of markers) {
    const [x, y] = view.toPx(m.x, m.y);
    const d = Math.hypot(x - px, y - py);
    if (d < bestD) { best = m; bestD = d; }
  }
  return best;
}
