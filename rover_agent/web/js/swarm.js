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

// Names are drawn only where they can be read. A swarm gathered on a small drawing puts rovers
// a few metres apart, and every name drawn beside every dot ran into one unreadable line; so
// each name takes the first of four places around its dot (below right, below left, above
// right, above left) that stays on the canvas and covers no name already placed and no other
// rover's dot, and a name with no such place is left out (the rover table lists every rover).
// Names are placed in a fixed order, the serving rover first, then the operator's team, then
// the others, each by id, so the same rovers keep their names from one frame to the next.
export const LABEL_HEIGHT = 14; // px a name takes, 13 px type with its halo
const LABEL_GAP = 4; // px between a dot's edge and its name

// Boxes {x0, y0, x1, y1} in buckets of BUCKET px, so a name is tested only against what is
// near it: a swarm of hundreds stays a few tests a name rather than one per rover.
const BUCKET = 64;

class Boxes {
  constructor() { this.cells = new Map(); }

  *keys(b) {
    for (let i = Math.floor(b.x0 / BUCKET); i <= Math.floor(b.x1 / BUCKET); i++) {
      for (let j = Math.floor(b.y0 / BUCKET); j <= Math.floor(b.y1 / BUCKET); j++) yield `${i},${j}`;
    }
  }

  add(b) {
    for (const k of this.keys(b)) {
      if (!this.cells.has(k)) this.cells.set(k, []);
      this.cells.get(k).push(b);
    }
  }

  // Whether b overlaps a box other than one of owner ``except``.
  hits(b, except = null) {
    for (const k of this.keys(b)) {
      for (const o of this.cells.get(k) || []) {
        if (o.owner !== except && b.x0 < o.x1 && o.x0 < b.x1 && b.y0 < o.y1 && o.y0 < b.y1) return true;
      }
    }
    return false;
  }
}

// items: {id, x, y (the dot's centre, CSS px), radius, width (the name's, px), rank (lower first)};
// w, h the canvas in CSS px -> Map id -> {x, y (the text's baseline start), align}.
export function placeLabels(items, w, h) {
  const order = [...items].sort((a, b) => (a.rank - b.rank) || a.id.localeCompare(b.id, undefined, { numeric: true }));
  const taken = new Boxes();
  for (const r of items) {
    taken.add({ owner: r.id, x0: r.x - r.radius, y0: r.y - r.radius, x1: r.x + r.radius, y1: r.y + r.radius });
  }
  const out = new Map();
  for (const r of order) {
    const off = r.radius + LABEL_GAP;
    for (const [right, below] of [[true, true], [false, true], [true, false], [false, false]]) {
      const x0 = right ? r.x + off : r.x - off - r.width;
      const y0 = below ? r.y + r.radius - 2 : r.y - off - LABEL_HEIGHT;
      const box = { owner: null, x0, y0, x1: x0 + r.width, y1: y0 + LABEL_HEIGHT };
      if (box.x0 < 0 || box.y0 < 0 || box.x1 > w || box.y1 > h || taken.hits(box, r.id)) continue;
      taken.add(box);
      out.set(r.id, { x: right ? box.x0 : box.x1, y: box.y1 - 3, align: right ? 'left' : 'right' });
      break;
    }
  }
  return out;
}

const NAME_FONT = '600 13px system-ui, sans-serif';

function nameRank(r, team) {
  if (r.self) return 0;
  return (team && r.team === team ? 1 : 2) + (r.lost ? 2 : 0);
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
  const shown = [...swarm.rovers.values()].filter((r) => Number.isFinite(r.x));
  ctx.font = NAME_FONT;
  const scale = ctx.getTransform().a || 1; // device pixels per CSS pixel
  const items = shown.map((r) => {
    const [x, y] = px(r.x, r.y);
    return { id: r.id, x, y, radius: team && r.team !== team ? 7 : 10, width: ctx.measureText(r.id).width,
             rank: nameRank(r, team) };
  });
  const names = placeLabels(items, ctx.canvas.width / scale, ctx.canvas.height / scale);
  shown.forEach((r, i) => {
    const { x, y, radius } = items[i];
    const color = r.lost ? LOST : teamColor(r.team);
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
    ctx.restore();
  });
  // Names last, over every dot and heading.
  ctx.font = NAME_FONT;
  ctx.lineWidth = 3;
  for (const r of shown) {
    const at = names.get(r.id);
    if (!at) continue;
    ctx.textAlign = at.align;
    ctx.strokeStyle = 'rgba(255,255,255,0.9)';
    ctx.strokeText(r.id, at.x, at.y);
    ctx.fillStyle = r.lost ? LOST : '#1d232a';
    ctx.fillText(r.id, at.x, at.y);
  }
  ctx.textAlign = 'left';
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
