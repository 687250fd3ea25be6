// Every rover the serving rover knows: places, headings, fading trails, the rover panel.

const TRAIL_S = 60;
const PALETTE = ['#e0533d', '#7b3fe4', '#e69f00', '#0098a6', '#c2185b', '#5d8c1f', '#3f51b5', '#8d6e63'];
const LOST = '#9aa0a6';

// A team named after a colour gets a shade of it (dark enough to show over the ink).
const NAMED = { red: '#d32f2f', blue: '#1a237e', green: '#1b5e20', orange: '#ef6c00', purple: '#6a1b9a',
                yellow: '#f9a825', black: '#212121' };

export function teamColor(team) {
  if (NAMED[team]) return NAMED[team];
  let h = 0;
  for (const ch of String(team)) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
  return PALETTE[h % PALETTE.length];
}

export class Swarm {
  constructor() {
    this.rovers = new Map();
    this.selfId = null;
  }

  // One websocket snapshot (or /api/status document: the same fields, peers beside them).
  update(doc, now = performance.now() / 1000) {
    const me = doc.rover || doc;
    this.selfId = me.id;
    const seen = new Set();
    const entries = [[me, true], ...(doc.peers || []).map((p) => [p, false])];
    for (const [r, self] of entries) {
      seen.add(r.id);
      const prev = this.rovers.get(r.id) || { trail: [] };
      const pos = r.position;
      const rover = {
        ...prev,
        id: r.id,
        self,
        team: r.team,
        role: r.role,
        battery: r.battery,
        mode: r.mode,
        ip: self ? doc.ip ?? me.ip ?? prev.ip : r.ip,
        lost: self ? false : Boolean(r.lost),
        link: self ? me.link : null,
        age: self ? 0 : r.age_s,
        command: self ? doc.command : null,
      };
      if (pos && Number.isFinite(pos.x) && Number.isFinite(pos.y)) {
        const last = prev.trail[prev.trail.length - 1];
        if (!last || Math.hypot(pos.x - last.x, pos.y - last.y) > 0.05) {
          rover.trail = [...prev.trail, { x: pos.x, y: pos.y, t: now }].filter((p) => now - p.t < TRAIL_S);
        }
        rover.x = pos.x;
        rover.y = pos.y;
      }
      rover.heading = Number.isFinite(r.heading_deg) ? r.heading_deg : headingFromTrail(rover.trail, prev.heading);
      this.rovers.set(r.id, rover);
    }
    for (const id of this.rovers.keys()) if (!seen.has(id)) this.rovers.get(id).lost = true;
  }

  teams() {
    return [...new Set([...this.rovers.values()].map((r) => r.team).filter(Boolean))].sort();
  }
}

function headingFromTrail(trail, fallback) {
  if (trail.length < 2) return fallback ?? null;
  const a = trail[trail.length - 2];
  const b = trail[trail.length - 1];
  return (Math.atan2(b.x - a.x, b.y - a.y) * 180) / Math.PI;
}

// Where a rover's name goes, in its own frame (the context translated to the rover): below
// and right of the dot, turned to the left or above where it would leave the canvas, as it
// would for every rover working along the east or south wall of a field that fills the screen.
function labelPlace(ctx, radius, width) {
  const m = ctx.getTransform();
  ctx.textAlign = m.a * (radius + 4 + width) + m.e > ctx.canvas.width ? 'right' : 'left';
  const lx = ctx.textAlign === 'right' ? -(radius + 4) : radius + 4;
  const ly = m.d * (radius + 14) + m.f > ctx.canvas.height ? -(radius + 4) : radius + 10;
  return [lx, ly];
}

export function drawSwarm(ctx, swarm, view, team, now = performance.now() / 1000) {
  const px = (x, y) => view.toPx(x, y);
  for (const r of swarm.rovers.values()) {
    const color = r.lost ? LOST : teamColor(r.team);
    ctx.lineWidth = 2.5;
    ctx.lineCap = 'round';
    for (let i = 1; i < r.trail.length; i++) {
      const a = r.trail[i - 1];
      const b = r.trail[i];
      ctx.globalAlpha = Math.max(0, 1 - (now - b.t) / TRAIL_S) * 0.8;
      ctx.strokeStyle = color;
      ctx.beginPath();
      ctx.moveTo(...px(a.x, a.y));
      ctx.lineTo(...px(b.x, b.y));
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
  }
  for (const r of swarm.rovers.values()) {
    if (!Number.isFinite(r.x)) continue;
    const [x, y] = px(r.x, r.y);
    const color = r.lost ? LOST : teamColor(r.team);
    const radius = team && r.team !== team ? 7 : 10;
    ctx.save();
    ctx.translate(x, y);
    if (Number.isFinite(r.heading)) {
      ctx.save();
      ctx.rotate((r.heading * Math.PI) / 180);
      ctx.fillStyle = color;
      ctx.beginPath();
      ctx.moveTo(0, -radius - 9);
      ctx.lineTo(6, -radius + 2);
      ctx.lineTo(-6, -radius + 2);
      ctx.closePath();
      ctx.fill();
      ctx.restore();
    }
    ctx.fillStyle = color;
    ctx.strokeStyle = r.self ? '#000' : '#fff';
    ctx.lineWidth = r.self ? 3 : 2;
    ctx.beginPath();
    ctx.arc(0, 0, radius, 0, Math.PI * 2);
    ctx.fill();
    ctx.stroke();
    ctx.font = '600 13px system-ui, sans-serif';
    const [lx, ly] = labelPlace(ctx, radius, ctx.measureText(r.id).width);
    ctx.lineWidth = 3;
    ctx.strokeStyle = 'rgba(255,255,255,0.9)';
    ctx.strokeText(r.id, lx, ly);
    ctx.fillStyle = r.lost ? LOST : '#1d232a';
    ctx.fillText(r.id, lx, ly);
    ctx.restore();
  }
}

function cell(text) {
  const td = document.createElement('td');
  td.textContent = text;
  return td;
}

export function renderRoverTable(tbody, swarm) {
  const rows = [...swarm.rovers.values()].sort((a, b) => (b.self - a.self) || a.id.localeCompare(b.id));
  tbody.replaceChildren(...rows.map((r) => {
    const tr = document.createElement('tr');
    tr.dataset.rover = r.id;
    tr.className = `${r.lost ? 'lost' : ''} ${r.self ? 'self' : ''}`;
    const id = cell(r.id);
    const dot = document.createElement('span');
    dot.className = 'swatch';
    dot.style.background = r.lost ? LOST : teamColor(r.team);
    id.prepend(dot);
    const link = r.self ? (r.link === 'up' ? 'up' : 'down') : r.lost ? `lost ${fmtAge(r.age)}` : fmtAge(r.age);
    tr.append(id, cell(r.team ?? '–'), cell(r.ip ?? '–'),
      cell(Number.isFinite(r.battery) ? `${Math.round(r.battery <= 1 ? r.battery * 100 : r.battery)}%` : '–'),
      cell(r.mode ?? '–'), cell(link), cell(r.role ?? '–'));
    return tr;
  }));
}

function fmtAge(s) {
  if (!Number.isFinite(s)) return '–';
  return s < 10 ? `${s.toFixed(1)} s` : `${Math.round(s)} s`;
}
